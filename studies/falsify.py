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

import copy
import csv
import dataclasses as dc
import json
import logging
import math
import os
import tempfile
import time
from pathlib import Path

import numpy as np

SPEC_FILE, EVALUATIONS_FILE, REPORT_FILE = "falsify_spec.json", "evaluations.csv", "falsify.json"
COLUMNS = ("index", "generation", "family", "robustness_m", "violated", "unsafe", "preventable", "reason",
           "min_distance_robot_known_m", "min_workspace_margin_m", "max_speed_m_per_s", "end_reason", "error",
           "wall_time_s", "params", "x")
_MAX_POPSIZE = 12  # per generation and family: CMA-ES's default above 80 genes is larger than small budgets bear
_SIGMA0 = 0.3  # of the unit cube every gene lives in
_MATCH = 1e-9  # a resumed evaluation's genes must equal the replayed ask's


# ---------------------------------------------------------------------------
# The search spaces
# ---------------------------------------------------------------------------

@dc.dataclass(frozen=True)
class Space:
    """What a family's genes (each in [0, 1]) decode against: the scene's U^h,
    the run's length and the periods."""

    u_max: tuple  # U^h, (6,)
    duration_s: float
    segment_s: float  # a profile's segment length
    period_s: float  # the humans' own period: the safety filter's (Ts / 4 without one)


def _push_fields(x, space: Space) -> dict:
    """The adversary's push from genes (start, target, corner, force, diagonal, lateral x3)."""
    from cotransport.systems.humans.adversary import TARGETS
    return {"start_s": float(x[0]) * min(2.0, space.duration_s / 2),
            "target": TARGETS[min(int(3 * x[1]), 2)], "corner": min(int(9 * x[2]), 8) - 1,
            "force_fraction": float(x[3]), "diagonal": bool(x[4] >= 0.5),
            "lateral": [float(2 * v - 1) for v in x[5:8]], "period_s": space.period_s}


class PushFamily:
    """A full push toward the nearest robot-known obstacle or face, or a workspace corner."""

    name = "push"
    extra = 0

    def dimension(self, space: Space) -> int:
        return 8 + self.extra

    def fields(self, x, space: Space) -> dict:
        return _push_fields(x, space)

    def human(self, x, space: Space):
        from cotransport.systems.humans import AdversaryHumanConfig
        return AdversaryHumanConfig(**self.fields(x, space))

    def start_s(self, x, space: Space) -> float:
        return self.fields(x, space)["start_s"]

    def params(self, x, space: Space) -> dict:
        return self.fields(x, space)


class TorqueFlipFamily(PushFamily):
    """The push, with a torque at up to U^h flipped in sign at every tick
    (between the wrist sensor's samples)."""

    name = "torque_flip"
    extra = 3

    def fields(self, x, space: Space) -> dict:
        return {**_push_fields(x, space), "torque_fraction": [float(2 * v - 1) for v in x[8:11]],
                "flip_torque": True}


class PushReleaseFamily(PushFamily):
    """The push, then letting go at full speed (or after a time)."""

    name = "push_release"
    extra = 2

    def fields(self, x, space: Space) -> dict:
        return {**_push_fields(x, space), "push_s": 0.2 + float(x[8]) * space.duration_s / 2,
                "release_speed_m_per_s": 0.3 + 0.7 * float(x[9])}


def write_profile(rows: np.ndarray, path: Path) -> Path:
    """Rows of time and wrench as a replay CSV, every bit kept."""
    with Path(path).open("w", newline="") as f:
        writer = csv.writer(f)
        writer.writerow(["time", "Fx", "Fy", "Fz", "tx", "ty", "tz"])
        writer.writerows([[repr(float(v)) for v in r] for r in rows])
    return Path(path)


@dc.dataclass(frozen=True)
class StepProfile:
    """A step profile (rows of time and wrench) replayed at ``period_s``: the
    falsifier's open-loop human, run as the registered replay model."""

    rows: np.ndarray
    period_s: float

    def config(self, folder: Path):
        from cotransport.systems.humans import ReplayHumanConfig
        csv_file = write_profile(self.rows, Path(folder) / "profile.csv")
        return ReplayHumanConfig(csv=str(csv_file), hold="zero_order", period_s=self.period_s)


class ProfileFamily:
    """Piecewise-constant force and torque, every value within U^h, one
    segment every ``segment_s`` (a whole number of the filter's periods)."""

    name = "profile"

    def segments(self, space: Space) -> int:
        return max(1, math.ceil(space.duration_s / space.segment_s - 1e-9))

    def dimension(self, space: Space) -> int:
        return 6 * self.segments(space)

    def rows(self, x, space: Space) -> np.ndarray:
        K = self.segments(space)
        values = (2 * np.asarray(x, float).reshape(K, 6) - 1) * np.asarray(space.u_max)
        return np.column_stack([space.segment_s * np.arange(K), values])

    def human(self, x, space: Space):
        return StepProfile(self.rows(x, space), space.period_s)

    def start_s(self, x, space: Space) -> float:
        return 0.0

    def params(self, x, space: Space) -> dict:
        rows = self.rows(x, space)
        return {"segment_s": space.segment_s, "max_force_N": float(np.abs(rows[:, 1:4]).max()),
                "max_torque_Nm": float(np.abs(rows[:, 4:7]).max())}


FAMILIES = {f.name: f for f in (PushFamily(), TorqueFlipFamily(), PushReleaseFamily(), ProfileFamily())}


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
    from cotransport.diagrams.scenario import load_scenario
    scenario = load_scenario(spec.scenario, check_reach=False, **spec.overrides)
    scenario.simulation.duration_s = spec.duration_s
    scenario.simulation.stall_timeout_s = 0.0
    scenario.simulation.stop_at_target = False
    if "robot.simulate_arm" not in spec.overrides:
        scenario.robot.simulate_arm = False
    return scenario


def search_space(spec: SearchSpec, scenario) -> Space:
    from cotransport.diagrams.settings import human_wrench_limits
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
    import warnings
    with warnings.catch_warnings():  # its parser imports typing.io, deprecated
        warnings.simplefilter("ignore", DeprecationWarning)
        import rtamt
    from cotransport.diagrams.clearance import (PENETRATION_TOLERANCE_M, SPEED_BOUND_M_PER_S,
                                                WORKSPACE_TOLERANCE_M)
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


def evaluate(spec: SearchSpec, family: str, index: int, generation: int, x) -> dict:
    """Run one human and judge it; never raises (errors go into the row).
    The row carries the human's recorded wrench (``_recorded``: rows of time
    and wrench at its own period) for the worst case's replay."""
    logging.getLogger("drake").setLevel(logging.WARNING)
    start = time.perf_counter()
    row = {"index": index, "generation": generation, "family": family, "x": json.dumps([float(v) for v in x])}
    try:
        from cotransport.diagrams.clearance import property_signals, robustness, violated_terms
        from cotransport.diagrams.metrics import run_geometry
        from cotransport.diagrams.run import simulate
        scenario = base_scenario(spec)
        space, kind = search_space(spec, scenario), FAMILIES[family]
        human = kind.human(x, space)
        row["params"] = json.dumps(kind.params(x, space))
        with tempfile.TemporaryDirectory(prefix="falsify_") as folder:
            scenario.human.model = human.config(folder) if isinstance(human, StepProfile) else human
            result = simulate(scenario)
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
            row.update(_judge(scenario, result, recorded, kind.start_s(x, space)))
    except Exception as e:  # recorded, never dropped
        row.update(robustness_m=None, unsafe=None, error=f"{type(e).__name__}: {e}")
    row["wall_time_s"] = time.perf_counter() - start
    return row


def _judge(scenario, result, recorded: np.ndarray, start_s: float) -> dict:
    """Whether a robot within U^r could have prevented the violation, and why
    (the campaign's judge, at the property's tolerances, from where the
    adversary starts)."""
    from cotransport.diagrams.clearance import (PENETRATION_TOLERANCE_M, SPEED_BOUND_M_PER_S,
                                                WORKSPACE_TOLERANCE_M)
    from cotransport.studies.campaign import judge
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
        import cma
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


class _Workers:
    """Local processes (kept for the whole search) or a Dask cluster; ``run``
    calls ``record`` with each result as it finishes."""

    def __init__(self, executor: str, workers: int | None, scheduler: str | None):
        from cotransport.studies.parallel import single_blas_thread
        single_blas_thread()
        self.executor, self.workers, self._pool, self._client = executor, workers, None, None
        if executor == "dask":
            from dask.distributed import Client
            self._client = Client(scheduler) if scheduler else Client(processes=True,
                                                                      n_workers=workers or os.cpu_count())
            self._owns_client = not scheduler
        elif workers != 1:
            import multiprocessing
            from concurrent.futures import ProcessPoolExecutor
            self._pool = ProcessPoolExecutor(max_workers=workers or os.cpu_count(),
                                             mp_context=multiprocessing.get_context("spawn"))

    def run(self, jobs: list, record) -> None:
        if self._client is not None:
            from dask.distributed import as_completed
            futures = [self._client.submit(evaluate, *job, pure=False) for job in jobs]
            for future in as_completed(futures):
                record(future.result())
        elif self._pool is not None:
            from concurrent.futures import as_completed
            futures = [self._pool.submit(evaluate, *job) for job in jobs]
            for future in as_completed(futures):
                record(future.result())
        else:
            for job in jobs:
                record(evaluate(*job))

    def close(self) -> None:
        if self._pool is not None:
            self._pool.shutdown(cancel_futures=True)
        if self._client is not None and self._owns_client:
            self._client.close()


def _read_evaluations(path: Path) -> dict:
    if not path.exists():
        return {}
    with path.open(newline="") as f:
        return {int(r["index"]): r for r in csv.DictReader(f)}


def _bool(value):
    return {"True": True, "False": False}.get(value)


def _float(value):
    try:
        v = float(value)
    except (TypeError, ValueError):
        return None
    return v if math.isfinite(v) else None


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
    return _read_evaluations(evaluations)


def run_falsification(spec: SearchSpec, budget: int, out_dir, resume: bool = False, executor: str = "local",
                      scheduler: str | None = None, workers: int | None = None, progress: bool = True) -> dict:
    """Search (see the module doc); returns the report (``falsify.json``)."""
    from cotransport.studies.parallel import append_row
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
    bar = None
    if progress:
        from tqdm import tqdm
        bar = tqdm(total=budget, initial=min(len(done), budget), unit="run", desc="falsify")
    start = time.perf_counter()

    def record(row):
        nonlocal worst
        recorded, period = row.pop("_recorded", None), row.pop("_period_s", None)
        append_row(out / EVALUATIONS_FILE, row, COLUMNS)
        done[int(row["index"])] = {k: ("" if row.get(k) is None else str(row.get(k))) for k in COLUMNS}
        value = _float(row.get("robustness_m"))
        if value is not None and (worst is None or value < worst[1]):
            worst = (int(row["index"]), value)
            write_worst(scenario, recorded, period, out / "worst")
        if bar is not None:
            bar.update(1)

    pool = _Workers(executor, workers, scheduler)
    try:
        index, generation = 0, 0
        while index < budget:
            family = choose_family(generation, spec.families, best)
            X = optimisers[family].ask()
            jobs = [(spec, family, index + i, generation, x) for i, x in enumerate(X[:budget - index])]
            for job in jobs:
                _check_replayed(out, done.get(job[2]), job)
            pool.run([job for job in jobs if job[2] not in done], record)
            values = [_float(done[job[2]]["robustness_m"]) for job in jobs]
            finite = [v for v in values if v is not None]
            if finite:
                best[family] = min(best.get(family, math.inf), min(finite))
            if len(jobs) == len(X):
                fallback = max(finite, default=1.0) + 1.0  # a failed run ranks last
                optimisers[family].tell(X, [fallback if v is None else v for v in values])
            index, generation = index + len(jobs), generation + 1
    finally:
        pool.close()
        if bar is not None:
            bar.close()
    report = make_report(spec, budget, out, time.perf_counter() - start, ran=len(done) - already)
    plot_convergence(out)
    return report


def _check_replayed(out: Path, row, job) -> None:
    """A finished evaluation must be the one the replayed ask gives."""
    if row is None:
        return
    x = np.asarray(json.loads(row["x"]), float)
    if row["family"] != job[1] or x.shape != job[4].shape or np.max(np.abs(x - job[4])) > _MATCH:
        raise ValueError(f"{out / EVALUATIONS_FILE}: evaluation {job[2]} is not the one this search asks for "
                         f"(another search's? use another --out)")


def _worst_so_far(done: dict):
    values = [(i, _float(r["robustness_m"])) for i, r in done.items()]
    values = [(i, v) for i, v in values if v is not None]
    return min(values, key=lambda iv: (iv[1], iv[0])) if values else None


def write_worst(base, recorded: np.ndarray, period: float, folder: Path) -> Path:
    """The worst case as a scenario that reruns it: the scene, and its human's
    recorded wrench replayed as a step profile at the human's own period."""
    from cotransport.diagrams.scenario import save_scenario
    from cotransport.systems.humans import ReplayHumanConfig
    folder.mkdir(parents=True, exist_ok=True)
    write_profile(recorded, folder / "human_wrench.csv")  # every bit: the replay is exact
    scenario = copy.deepcopy(base)
    scenario.name = f"{base.name}_worst"
    scenario.human.model = ReplayHumanConfig(csv="human_wrench.csv", hold="zero_order", period_s=period)
    save_scenario(scenario, folder / "scenario.yaml")
    return folder / "scenario.yaml"


def replay_worst(folder: Path) -> float | None:
    """The worst scenario rerun, as ``cotransport run`` would: its robustness."""
    from cotransport.diagrams.run import simulate
    from cotransport.diagrams.scenario import load_scenario
    path = folder / "scenario.yaml"
    if not path.exists():
        return None
    return simulate(load_scenario(path, check_reach=False)).summary["safety_property"]["robustness_m"]


def make_report(spec: SearchSpec, budget: int, out: Path, wall_s: float, ran: int = 0) -> dict:
    """falsify.json (see the module doc and docs/falsification.md)."""
    from cotransport.diagrams.clearance import SPEED_BOUND_M_PER_S
    rows = sorted(_read_evaluations(out / EVALUATIONS_FILE).values(), key=lambda r: int(r["index"]))
    scored = [r for r in rows if _float(r["robustness_m"]) is not None]
    unsafe = [r for r in rows if r["unsafe"] == "True"]
    families = {f: {"evaluations": sum(r["family"] == f for r in rows),
                    "smallest_robustness_m": min([_float(r["robustness_m"]) for r in scored if r["family"] == f],
                                                 default=None),
                    "unsafe": sum(r["family"] == f for r in unsafe)} for f in spec.families}
    worst = min(scored, key=lambda r: (_float(r["robustness_m"]), int(r["index"]))) if scored else None
    walls = [_float(r["wall_time_s"]) for r in rows if _float(r["wall_time_s"]) is not None]
    report = {
        "scenario": spec.scenario, "overrides": spec.overrides, "property": (
            f"always((d_robot + 0.001 >= 0) and (ws_margin + 0.0005 >= 0) and "
            f"(Ts * ({SPEED_BOUND_M_PER_S} - speed) >= 0)), Ts = controller.time_step"),
        "budget": budget, "evaluations": len(rows), "search_seed": spec.seed,
        "cma_seeds": {f: 1 + 1000 * spec.seed + i for i, f in enumerate(spec.families)},
        "simulation_seed": int(base_scenario(spec).simulation.seed), "duration_s": spec.duration_s,
        "smallest_robustness_m": _float(worst["robustness_m"]) if worst else None,
        "unsafe_evaluations": len(unsafe), "unsafe_preventable": sum(r["preventable"] == "True" for r in unsafe),
        "failed_evaluations": len(rows) - len(scored), "families": families,
        # This invocation's wall time; each evaluation's own (in its worker), and the search's per evaluation.
        "wall_time_s": wall_s, "mean_wall_time_per_evaluation_s": float(np.mean(walls)) if walls else None,
        "search_wall_time_per_evaluation_s": wall_s / max(1, ran) if ran else None,
        "worst": None,
        "unsafe": [{"index": int(r["index"]), "family": r["family"], "robustness_m": _float(r["robustness_m"]),
                    "violated": [v for v in r["violated"].split(";") if v], "preventable": _bool(r["preventable"]),
                    "reason": r["reason"]} for r in unsafe],
    }
    if worst is not None:
        replayed = replay_worst(out / "worst")
        value = _float(worst["robustness_m"])
        report["worst"] = {
            "index": int(worst["index"]), "family": worst["family"], "robustness_m": value,
            "violated": [v for v in worst["violated"].split(";") if v], "params": json.loads(worst["params"] or "{}"),
            "preventable": _bool(worst["preventable"]), "reason": worst["reason"],
            "scenario": "worst/scenario.yaml", "replay_robustness_m": replayed,
            "replay_matches": replayed is not None and abs(replayed - value) <= 1e-9}
    (out / REPORT_FILE).write_text(json.dumps(report, indent=2) + "\n")
    return report


def plot_convergence(out: Path) -> None:
    """convergence.png/pdf: each evaluation's robustness by family, and the smallest so far."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    rows = sorted(_read_evaluations(out / EVALUATIONS_FILE).values(), key=lambda r: int(r["index"]))
    index = np.array([int(r["index"]) for r in rows])
    value = np.array([_float(r["robustness_m"]) if _float(r["robustness_m"]) is not None else np.nan for r in rows])
    fig, ax = plt.subplots(figsize=(7, 3.6))
    for family in dict.fromkeys(r["family"] for r in rows):
        mine = np.array([r["family"] == family for r in rows])
        ax.scatter(index[mine], 1000 * value[mine], s=12, label=family)
    ax.step(index, 1000 * np.fmin.accumulate(np.nan_to_num(value, nan=np.inf)), where="post", color="k",
            lw=1.2, label="smallest so far")
    ax.axhline(0.0, color="red", lw=0.8, ls="--")
    ax.set_xlabel("evaluation")
    ax.set_ylabel("robustness, mm (< 0: unsafe)")
    ax.set_yscale("symlog", linthresh=1.0)
    ax.legend(fontsize=7, loc="upper left", bbox_to_anchor=(1.01, 1.0))
    fig.tight_layout()
    for suffix in ("png", "pdf"):
        fig.savefig(out / f"convergence.{suffix}", dpi=150)
    plt.close(fig)
