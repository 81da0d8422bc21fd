"""The falsifier's search (:mod:`cotransport.studies.falsify`): one CMA-ES per
family, generations given to the families in turn and then mostly to the one
whose best is lowest, each generation's evaluations run on the engine and
appended to ``evaluations.csv`` as they finish; a resumed search replays the
asks from the seed.
"""

from __future__ import annotations

import json
import math
import time
from pathlib import Path

import numpy as np
from tqdm import tqdm

from cotransport.studies.engine import Executor, append_row, executor_for
from cotransport.studies.falsify.evaluation import COLUMNS, Evaluation
from cotransport.studies.falsify.families import FAMILIES
from cotransport.studies.falsify.report import (EVALUATIONS_FILE, SPEC_FILE, make_report, parse_float,
                                                plot_convergence, read_evaluations, write_worst)
from cotransport.studies.falsify.spec import SearchSpec, base_scenario, check_spec, search_space

_MAX_POPSIZE = 12  # per generation and family: CMA-ES's default above 80 genes is larger than small budgets bear
_SIGMA0 = 0.3  # of the unit cube every gene lives in
_MATCH = 1e-9  # a resumed evaluation's genes must equal the replayed ask's


class _Optimiser:
    """One family's CMA-ES, with its own random state (cma draws from numpy's
    global generator; each family's draws must not depend on the others')."""

    def __init__(self, family: str, dimension: int, seed: int, popsize: int):
        # Imported here, not at the top: cma loads pyplot and scipy.stats (about
        # 2 s), and the worker processes that import this package never optimise.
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
