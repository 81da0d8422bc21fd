"""``cotransport falsify``: search the human's wrench within U^h for the run that breaks the safety property.

The property (signal temporal logic, computed offline by ``rtamt`` on the
run's one measure of clearance, :mod:`cotransport.diagrams.clearance`)::

    always( (d_robot + 0.001 >= 0) and (ws_margin + 0.0005 >= 0) and (Ts * (1.02 - speed) >= 0) )

d_robot the signed distance to the nearest robot-known obstacle (m), ws_margin
the margin to the workspace (m), speed (m/s), Ts the controller period: the
object never more than 1 mm into what the robot knows, never 0.5 mm out of
the workspace, never faster than 1.02 m/s. Its robustness (m) is < 0 exactly
when a run violates it. CMA-ES (``cma``) minimises it over families of human
wrench (:data:`FAMILIES`): piecewise-constant force and torque profiles, and
the closed-loop strategies of :class:`~cotransport.systems.humans.AdversaryHumanConfig`,
one optimiser per family, generations given to the families in turn and then
mostly to the one whose best is lowest.

Files in ``OUT``: ``falsify_spec.json`` (what the search is), ``evaluations.csv``
(a row per evaluation, appended as each finishes), ``worst/scenario.yaml``
with ``worst/human_wrench.csv`` (the worst run found, its human's wrench
replayed at its own period: ``cotransport run --scenario OUT/worst/scenario.yaml``
reruns it), ``convergence.png``/``.pdf`` and ``falsify.json``. ``--resume``
replays each optimiser's ask/tell sequence from the seed with the finished
evaluations' results and runs only the missing ones. ``docs/falsification.md``
says more.
"""

from __future__ import annotations

import dataclasses as dc
import json
import math
import time
import warnings
from pathlib import Path

import cma
import numpy as np
from tqdm import tqdm

from cotransport.diagrams.clearance import (PENETRATION_TOLERANCE_M, SPEED_BOUND_M_PER_S, WORKSPACE_TOLERANCE_M,
                                            property_signals, robustness, violated_terms)
from cotransport.diagrams.metrics import run_geometry
from cotransport.diagrams.run import RunResult
from cotransport.diagrams.scenario import Scenario, load_scenario
from cotransport.diagrams.settings import human_wrench_limits
from cotransport.studies.campaign_judge import judge
from cotransport.studies.engine import Executor, append_row, executor_for
from cotransport.studies.falsify_families import FAMILIES, Space, StepProfile
from cotransport.studies.falsify_report import (EVALUATIONS_FILE, SPEC_FILE, make_report, parse_float,
                                                plot_convergence, read_evaluations, write_worst)

with warnings.catch_warnings():  # rtamt's parser imports typing.io, deprecated
    warnings.simplefilter("ignore", DeprecationWarning)
    import rtamt

COLUMNS = ("index", "generation", "family", "robustness_m", "violated", "unsafe", "preventable", "reason",
           "min_distance_robot_known_m", "min_workspace_margin_m", "max_speed_m_per_s", "end_reason", "error",
           "wall_time_s", "params", "x")
_MAX_POPSIZE = 12  # per generation and family: CMA-ES's default above 80 genes is larger than small budgets bear
_SIGMA0 = 0.3  # of the unit cube every gene lives in
_MATCH = 1e-9  # a resumed evaluation's genes must equal the replayed ask's


# ---------------------------------------------------------------------------
# The search's options and one evaluation
# ---------------------------------------------------------------------------

@dc.dataclass(frozen=True)
class SearchSpec:
    """What a search is (``falsify_spec.json``); a resumed search must match it."""

    scenario: str  # the scenario file
    overrides: dict  # --set KEY=VALUE
    seed: int  # the search's seed (each family's CMA-ES seed derives from it)
    duration_s: float  # each run's length
    segment_s: float  # a profile's segment (0: the filter's period)
    families: tuple  # of FAMILIES, in the order of the first round
    popsize: int  # per generation (0: CMA-ES's default, at most _MAX_POPSIZE)

    def as_json(self) -> dict:
        return {**dc.asdict(self), "families": list(self.families)}


def filter_period(scenario) -> float:
    """The safety filter's period (Ts without a filter)."""
    Ts = scenario.controller.time_step
    return scenario.controller.safety_filter.period_s(Ts)


def base_scenario(spec: SearchSpec):
    """The scene every evaluation runs: the file with its overrides, for
    ``duration_s``, to the end (no stop at the target, no stall), without the
    kinematic arm's report (unless --set asks for it)."""
    scenario = load_scenario(spec.scenario, check_reach=False, **spec.overrides)
    scenario.simulation.duration_s = spec.duration_s
    scenario.simulation.stall_timeout_s = 0.0
    scenario.simulation.stop_at_target = False
    if "robot.simulate_arm" not in spec.overrides:
        scenario.robot.simulate_arm = False
    return scenario


def search_space(spec: SearchSpec, scenario) -> Space:
    Ts, period = scenario.controller.time_step, filter_period(scenario)
    humans = period if period < Ts - 1e-12 else Ts / 4  # faster than the sensor's Ts: torques flip between its samples
    return Space(u_max=tuple(human_wrench_limits(scenario)), duration_s=spec.duration_s,
                 segment_s=spec.segment_s or period, period_s=humans)


def check_spec(spec: SearchSpec) -> None:
    """ValueError naming the option and the problem."""
    if spec.duration_s <= 0:
        raise ValueError(f"--duration: must be > 0 s, got {spec.duration_s}")
    bad = [f for f in spec.families if f not in FAMILIES]
    if bad or not spec.families:
        raise ValueError(f"--families: each must be one of {', '.join(FAMILIES)}, got {','.join(spec.families)!r}")
    if spec.popsize < 0 or spec.popsize == 1:
        raise ValueError(f"--popsize: must be >= 2 (0: CMA-ES's default), got {spec.popsize}")
    period = filter_period(base_scenario(spec))
    ratio = spec.segment_s / period
    if spec.segment_s < 0 or (spec.segment_s and abs(ratio - round(ratio)) > 1e-9):
        raise ValueError(f"--segment: must be a whole number of the safety filter's periods ({period} s), "
                         f"got {spec.segment_s}")


def stl_robustness(geometry, time_step: float) -> float:
    """The property's robustness (m), computed by rtamt (dense time, offline)
    from the run's signals: d_robot, ws_margin, speed (the module doc)."""
    signals = {"ws_margin": geometry.workspace, "speed": geometry.speed}
    terms = [f"(ws_margin + {WORKSPACE_TOLERANCE_M!r} >= 0)",
             f"({time_step!r} * ({SPEED_BOUND_M_PER_S!r} - speed) >= 0)"]
    if geometry.known_to("robot").any():
        signals["d_robot"] = geometry.nearest("robot")
        terms.insert(0, f"(d_robot + {PENETRATION_TOLERANCE_M!r} >= 0)")
    spec = rtamt.StlDenseTimeOfflineSpecification()
    for name in signals:
        spec.declare_var(name, "float")
    spec.spec = "always(" + " and ".join(terms) + ")"
    spec.parse()
    t = [float(v) for v in geometry.times]
    result = spec.evaluate(*[[name, [[a, float(b)] for a, b in zip(t, values)]] for name, values in signals.items()])
    return float(result[0][1])


@dc.dataclass(frozen=True)
class Evaluation:
    """One human of the search, run and judged: a :class:`~cotransport.studies.engine.Trial`.
    Its row carries the human's recorded wrench (``_recorded``: rows of time
    and wrench at its own period, ``_period_s``) for the worst case's replay."""

    spec: SearchSpec
    family: str
    index: int
    generation: int
    x: np.ndarray  # the genes, each in [0, 1]
    duration_s = None  # base_scenario's: spec.duration_s

    def row(self) -> dict:
        return {"index": self.index, "generation": self.generation, "family": self.family,
                "x": json.dumps([float(v) for v in self.x])}

    def scenario(self, row: dict, scratch: Path) -> Scenario:
        scenario = base_scenario(self.spec)
        space, kind = search_space(self.spec, scenario), FAMILIES[self.family]
        human = kind.human(self.x, space)
        row["params"] = json.dumps(kind.params(self.x, space))
        scenario.human.model = human.config(scratch) if isinstance(human, StepProfile) else human
        return scenario

    def judge(self, row: dict, scenario: Scenario, result: RunResult) -> None:
        space, kind = search_space(self.spec, scenario), FAMILIES[self.family]
        geometry = run_geometry(scenario, result.log, result.fine_log)
        signals = property_signals(geometry, scenario.controller.time_step)
        value = stl_robustness(geometry, scenario.controller.time_step)
        if abs(value - robustness(signals)) > 1e-9 or abs(value - result.summary["safety_property"]["robustness_m"]) > 1e-9:
            raise RuntimeError(f"rtamt's robustness {value} differs from the summary's "
                               f"{result.summary['safety_property']['robustness_m']}")
        violated = violated_terms(signals) + (["error"] if result.summary["error"] else [])
        fine = result.fine_log
        recorded = np.column_stack([fine["time"]] + [fine[f"uh_{n}"] for n in ("Fx", "Fy", "Fz", "tx", "ty", "tz")])
        row.update(robustness_m=value, violated=";".join(violated), unsafe=bool(violated),
                   min_distance_robot_known_m=result.summary["min_clearance_robot_known_m"],
                   min_workspace_margin_m=-result.summary["workspace_violation_m"],
                   max_speed_m_per_s=result.summary["max_speed_m_per_s"],
                   end_reason=result.summary["end_reason"], error=result.summary["error"] or "",
                   _recorded=recorded, _period_s=space.period_s)
        if violated:
            row.update(_preventable(scenario, result, recorded, kind.start_s(self.x, space)))

    def failed(self) -> dict:
        return {"robustness_m": None, "unsafe": None}


def _preventable(scenario, result, recorded: np.ndarray, start_s: float) -> dict:
    """Whether a robot within U^r could have prevented the violation, and why
    (the campaign's judge, at the property's tolerances, from where the
    adversary starts)."""
    verdict = judge(scenario, result.fine_log, result.summary, recorded, start_s=start_s,
                    limits=(PENETRATION_TOLERANCE_M, WORKSPACE_TOLERANCE_M, SPEED_BOUND_M_PER_S))
    return {"preventable": verdict["preventable"], "reason": verdict["reason"]}


# ---------------------------------------------------------------------------
# The search
# ---------------------------------------------------------------------------

class _Optimiser:
    """One family's CMA-ES, with its own random state (cma draws from numpy's
    global generator; each family's draws must not depend on the others')."""

    def __init__(self, family: str, dimension: int, seed: int, popsize: int):
        saved = np.random.get_state()
        default = 4 + int(3 * math.log(dimension))
        options = {"bounds": [0.0, 1.0], "seed": seed, "verbose": -9,
                   "popsize": popsize or min(default, _MAX_POPSIZE), "CMA_diagonal": dimension > 100}
        self.family, self.seed = family, seed
        self.es = cma.CMAEvolutionStrategy(np.full(dimension, 0.5), _SIGMA0, options)
        self._state = np.random.get_state()
        np.random.set_state(saved)

    def _with_own_state(self, step):
        saved = np.random.get_state()
        np.random.set_state(self._state)
        try:
            return step()
        finally:
            self._state = np.random.get_state()
            np.random.set_state(saved)

    def ask(self) -> list:
        return [np.clip(np.asarray(x, float), 0.0, 1.0) for x in self._with_own_state(self.es.ask)]

    def tell(self, X, values) -> None:
        self._with_own_state(lambda: self.es.tell(X, values))


def choose_family(generation: int, families: tuple, best: dict) -> str:
    """The first round gives each family a generation in turn; then two in
    three go to the family with the lowest robustness so far, the third to
    the others in turn."""
    if generation < len(families):
        return families[generation]
    leader = min(families, key=lambda f: (best.get(f, math.inf), families.index(f)))
    others = [f for f in families if f != leader]
    k = generation - len(families)
    return others[(k // 3) % len(others)] if others and k % 3 == 2 else leader


def _prepare(spec: SearchSpec, out: Path, resume: bool) -> dict:
    """Check the folder against the spec; the finished evaluations by index."""
    spec_path, evaluations = out / SPEC_FILE, out / EVALUATIONS_FILE
    if evaluations.exists() and not resume:
        raise ValueError(f"{evaluations} exists: pass --resume to finish that search, or choose another --out")
    if resume and spec_path.exists():
        old = json.loads(spec_path.read_text())
        for key, value in spec.as_json().items():
            if old.get(key) != value:
                raise ValueError(f"{spec_path}: this folder holds a search with {key} = {old.get(key)!r}, not "
                                 f"{value!r}; use another --out or the same options")
    out.mkdir(parents=True, exist_ok=True)
    spec_path.write_text(json.dumps(spec.as_json(), indent=2) + "\n")
    return read_evaluations(evaluations)


def run_falsification(spec: SearchSpec, budget: int, out_dir, resume: bool = False,
                      executor: str | Executor = "local", scheduler: str | None = None, workers: int | None = None,
                      progress: bool = True) -> dict:
    """Search (see the module doc) on ``executor`` (``local``, ``dask`` or an
    :class:`~cotransport.studies.engine.Executor`); returns the report (``falsify.json``)."""
    if budget < 1:
        raise ValueError(f"--budget: must be >= 1 evaluation, got {budget}")
    check_spec(spec)
    out = Path(out_dir)
    done = _prepare(spec, out, resume)
    scenario = base_scenario(spec)
    space = search_space(spec, scenario)
    optimisers = {f: _Optimiser(f, FAMILIES[f].dimension(space), 1 + 1000 * spec.seed + i, spec.popsize)
                  for i, f in enumerate(spec.families)}
    best = {}  # family -> lowest robustness so far
    worst = _worst_so_far(done)
    already = len(done)
    start = time.perf_counter()

    def record(row):
        nonlocal worst
        recorded, period = row.pop("_recorded", None), row.pop("_period_s", None)
        append_row(out / EVALUATIONS_FILE, row, COLUMNS)
        done[int(row["index"])] = {k: ("" if row.get(k) is None else str(row.get(k))) for k in COLUMNS}
        value = parse_float(row.get("robustness_m"))
        if value is not None and (worst is None or value < worst[1]):
            worst = (int(row["index"]), value)
            write_worst(scenario, recorded, period, out / "worst")

    with executor_for(executor, workers, scheduler) as pool, \
            tqdm(total=budget, initial=min(len(done), budget), unit="run", desc="falsify", disable=not progress) as bar:
        index, generation = 0, 0
        while index < budget:
            family = choose_family(generation, spec.families, best)
            X = optimisers[family].ask()
            evaluations = [Evaluation(spec, family, index + i, generation, x) for i, x in enumerate(X[:budget - index])]
            for evaluation in evaluations:
                _check_replayed(out, done.get(evaluation.index), evaluation)
            for row in pool.run([e for e in evaluations if e.index not in done]):
                record(row)
                bar.update(1)
            values = [parse_float(done[e.index]["robustness_m"]) for e in evaluations]
            finite = [v for v in values if v is not None]
            if finite:
                best[family] = min(best.get(family, math.inf), min(finite))
            if len(evaluations) == len(X):
                fallback = max(finite, default=1.0) + 1.0  # a failed run ranks last
                optimisers[family].tell(X, [fallback if v is None else v for v in values])
            index, generation = index + len(evaluations), generation + 1
    report = make_report(spec, budget, out, time.perf_counter() - start, ran=len(done) - already)
    plot_convergence(out)
    return report


def _check_replayed(out: Path, row, evaluation: Evaluation) -> None:
    """A finished evaluation must be the one the replayed ask gives."""
    if row is None:
        return
    x = np.asarray(json.loads(row["x"]), float)
    if row["family"] != evaluation.family or x.shape != evaluation.x.shape \
            or np.max(np.abs(x - evaluation.x)) > _MATCH:
        raise ValueError(f"{out / EVALUATIONS_FILE}: evaluation {evaluation.index} is not the one this search "
                         f"asks for (another search's? use another --out)")


def _worst_so_far(done: dict):
    values = [(i, parse_float(r["robustness_m"])) for i, r in done.items()]
    values = [(i, v) for i, v in values if v is not None]
    return min(values, key=lambda iv: (iv[1], iv[0])) if values else None
