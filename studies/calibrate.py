"""Calibrate a human population on one column of the paper's Table II (the
literal ``mpc_only`` by default), then predict the other on fresh seeds.

``run_calibration(...)`` (``cotransport calibrate``) varies the hyper-parameters
a population file marks with ``fit:`` (within their search bounds) with
Optuna's TPE sampler so that, on the paper's scenes and the calibration
seeds, the fitted configuration gives the paper's column (``mpc_only``: 0.51
collision-free success, 63.3 N mean peak human force and 5.93 s mean time
above 30 N). No more hyper-parameters are fitted than the column has
targets (three): a population with more ``fit:`` entries is refused. The loss of a
candidate is, averaged over the seeds, the sum of each metric's squared
miss in units of the issue's tolerance (0.06, 10 %, 25 %): below 1 a metric
is within its tolerance.

Affordable: every candidate is first measured on ``rungs[0]`` trials per
seed, and only one no worse than the median of earlier candidates at that
rung goes on to the next (Optuna's median pruner); all candidates see the
same scenes and the same uniform numbers behind each person (common random
numbers), so that their differences are not noise. Resumable: the Optuna
study lives in ``DIR/calibration.db`` and every candidate's trials in
``DIR/evaluations/<key>/seed_S/results.csv``, appended as they finish; a
resumed calibration reruns an interrupted candidate with the same numbers
and finds its finished trials.

Writes ``calibration.json`` (seeds, targets, every candidate, the best with
intervals per seed, whether each fitted value stays inside its source's
range), ``population.yaml`` (the fitted population), and
``calibration_progress.png/pdf``. With ``predict_seeds`` (disjoint from the
calibration seeds) it then runs ``mpc_only``, ``trust_safe_stop`` and the
default configuration with the fitted population on those seeds and writes
``prediction/<the fitted population's digest>/prediction.json`` and ``.md``:
each paper column's three numbers as they come out, with intervals, the miss
and whether the paper's value lies inside each; the paired differences and
the failures by kind (:mod:`cotransport.studies.table`).
"""

from __future__ import annotations

import copy
import csv
import dataclasses as dc
import hashlib
import json
import math
import time
from pathlib import Path

import numpy as np
import optuna

from cotransport.diagrams.scenario import apply_overrides, save_scenario
from cotransport.studies.engine import Executor, executor_for, read_rows
from cotransport.studies.plots import pyplot, save_figure
from cotransport.studies.population import (Population, apply_human, draw_human, load_population, population_path,
                                            save_population, split_for_draws)
from cotransport.studies.random_scenarios import DrawnScenes
from cotransport.studies.study import RESULT_COLUMNS, StudyTrial, run_study_trials
from cotransport.studies.table import (PAPER_TABLE_II, against_paper, against_paper_markdown, make_table,
                                       table_markdown)

METRICS = ("collision_free_rate", "peak_human_force_N_mean", "intervening_force_s_mean")
# The tolerances: +-0.06 in success, +-10 % in peak force, +-25 % in time above 30 N.
TOLERANCES = {"collision_free_rate": 0.06, "peak_human_force_N_mean": 0.10 * 63.276,
              "intervening_force_s_mean": 0.25 * 5.934}
CALIBRATED = "mpc_only"
PREDICTED = ("mpc_only", "trust_safe_stop", "trust_safe_stop+barrier")


@dc.dataclass
class CalibrationSpec:
    """What a calibration is (``DIR/calibration_spec.json``)."""

    population: str  # the population file whose fit: entries are varied
    seeds: tuple = (1000, 1001)
    rungs: tuple = (25, 50, 100)  # trials per seed at each rung; the last is the full measurement
    evaluations: int = 24  # candidates in all (finished or pruned)
    scenes: str = "paper"
    configuration: str = CALIBRATED
    duration_s: float | None = None
    sampler_seed: int = 0
    name: str = "paper_calibrated"  # of the fitted population
    overrides: tuple = ()  # (field, value) pairs every trial runs with, in order: the set-up (cotransport paper's)

    def problems(self):
        if self.configuration not in PAPER_TABLE_II:
            yield "configuration", f"must be a column of the paper's Table II ({', '.join(PAPER_TABLE_II)}), " \
                                   f"got {self.configuration!r}"
        if len(set(self.seeds)) < 1:
            yield "seeds", "give at least one calibration seed"
        if not self.rungs or any(r < 1 for r in self.rungs) or list(self.rungs) != sorted(set(self.rungs)):
            yield "rungs", f"must be increasing trial counts >= 1, got {list(self.rungs)}"
        if self.evaluations < 1:
            yield "evaluations", f"must be >= 1, got {self.evaluations}"


def fit_space(population: Population, filename=None) -> list:
    """The (field, hyper-parameter, low, high) a calibration varies; ValueError
    naming the file (``filename``, else the population's path) and the entries
    if there are none, or more than the targets (METRICS)."""
    space = [(p.field, key, low, high) for p in population.parameters for key, (low, high) in p.fit.items()]
    name = filename or population.path
    if not space:
        raise ValueError(f"{name}: no parameter has a fit: entry, so there is nothing to calibrate")
    if len(space) > len(METRICS):
        raise ValueError(f"{name}: {len(space)} fit: entries ({', '.join(f'{f}.{h}' for f, h, _, _ in space)}) "
                         f"for {len(METRICS)} targets ({', '.join(METRICS)}): a calibration fits no more free "
                         f"parameters than it has targets; remove fit: from {len(space) - len(METRICS)} of them")
    return space


def candidate(population: Population, params: dict) -> Population:
    """The population with the hyper-parameters ``params`` ("field:hyper" -> value)."""
    out = population
    for name, value in params.items():
        field, hyper = name.rsplit(":", 1)
        out = out.replaced(field, **{hyper: float(value)})
    return out


def loss(metrics: dict, target: dict) -> float:
    """Sum of squared misses in units of the tolerances (see the module doc)."""
    total = 0.0
    for key in METRICS:
        value = metrics.get(key)
        if value is None or not math.isfinite(value):
            return math.inf
        total += ((value - target[key]) / TOLERANCES[key]) ** 2
    return total


def _key(params: dict) -> str:
    text = json.dumps({k: round(float(v), 9) for k, v in sorted(params.items())})
    return hashlib.sha256(text.encode()).hexdigest()[:10]


@dc.dataclass
class Measuring:
    """Where a calibration's trials run, the scenes it has drawn, and whether it shows progress."""

    executor: Executor
    drawn: DrawnScenes = dc.field(default_factory=DrawnScenes)
    progress: bool = False


def measure(population: Population, seeds, trials: int, configurations, out_dir, measuring: Measuring,
            scenes: str = "paper", duration_s=None, label="measure", at_least: int = 0, overrides=()) -> dict:
    """Each configuration's table on the first ``trials`` scenes of each seed,
    with the population's people, every trial with ``overrides`` ((field,
    value) pairs, split around the draws as a study does):
    {seed: make_table(...)}. The scenes are the seed's whatever the
    population (each person is drawn with the trial's seed); trials already
    in a seed's results.csv are not rerun."""
    out = Path(out_dir)
    before, after = split_for_draws(dict(overrides), population, "the set-up's")
    jobs, names = [], {}
    columns = RESULT_COLUMNS + tuple(population.fields)
    for seed in seeds:
        folder = out / f"seed_{seed}"
        (folder / "scenarios").mkdir(parents=True, exist_ok=True)
        results = folder / "results.csv"
        done = {(r["trial"], r["policy"]) for r in read_rows(results)}
        names[seed] = set()
        for scene in measuring.drawn.first(max(trials, at_least), seed, scenes)[:trials]:
            path = folder / "scenarios" / f"{scene.name}.yaml"
            names[seed].add(scene.name)
            todo = [c for c in configurations if (scene.name, c) not in done]
            if not todo:
                continue
            person = copy.deepcopy(scene)
            apply_overrides(person, before)
            apply_human(person, draw_human(population, person.simulation.seed))
            save_scenario(person, path)
            jobs += [(results, StudyTrial(str(path), c, duration_s, overrides=after,
                                          record_fields=tuple(population.fields), loaded=person))
                     for c in todo]
    run_study_trials(measuring.executor, jobs, measuring.progress, label)
    tables = {}
    for seed in seeds:
        folder = out / f"seed_{seed}"
        rows = [r for r in read_rows(folder / "results.csv") if r["trial"] in names[seed]]
        subset = folder / f"results_first_{trials}.csv"
        with subset.open("w", newline="") as f:
            writer = csv.DictWriter(f, fieldnames=list(columns), extrasaction="ignore")
            writer.writeheader()
            writer.writerows(rows)
        tables[seed] = make_table(subset, list(configurations))
        subset.unlink()
    return tables


def _mean_loss(tables: dict, configuration: str, target: dict) -> float:
    return float(np.mean([loss(t["policies"][configuration], target) for t in tables.values()]))


def _summary(tables: dict, configuration: str) -> dict:
    out = {}
    for seed, table in tables.items():
        row = table["policies"][configuration]
        out[str(seed)] = {k: row[k] for k in ("trials", "failed", "collision_free_rate", "collision_free_ci95",
                                              "peak_human_force_N_mean", "peak_human_force_N_ci95",
                                              "intervening_force_s_mean", "intervening_force_s_ci95",
                                              "reached_target_rate", "stalls_by_cause")}
    return out


def _within(metrics: dict, target: dict) -> dict:
    return {k: abs(metrics[k] - target[k]) <= TOLERANCES[k] if metrics.get(k) is not None else False
            for k in METRICS}


def range_checks(population: Population, params: dict, space: list) -> list:
    """For each fitted hyper-parameter: its value, its search bounds, the
    parameter's source range, and whether it lies outside that range or at
    the edge of its search bounds (the fit may want a value beyond them)."""
    checks = []
    for field, hyper, low, high in space:
        value = float(params[f"{field}:{hyper}"])
        p = population.parameter(field)
        source = list(p.range) if p.range is not None else None
        location = hyper in ("low", "high", "mean", "median", "value")
        outside = bool(location and source is not None and not source[0] <= value <= source[1])
        edge = bool(min(value - low, high - value) <= 0.02 * (high - low))
        checks.append({"parameter": field, "hyper": hyper, "value": value, "search_bounds": [low, high],
                       "source_range": source, "outside_source_range": outside, "at_search_edge": edge,
                       "basis": "source" if p.source else "choice"})
    return checks


def run_calibration(spec: CalibrationSpec, out_dir, resume: bool = False, workers=None,
                    executor: str | Executor = "local", scheduler=None, client=None, progress: bool = True,
                    predict_seeds=()) -> dict:
    """A calibration (see the module doc); returns calibration.json's content."""
    for key, problem in spec.problems():
        raise ValueError(f"--{key}: {problem}")
    population = load_population(spec.population)
    space = fit_space(population, population_path(spec.population))
    overlap = set(predict_seeds) & set(spec.seeds)
    if overlap:
        raise ValueError(f"--predict-seeds: {sorted(overlap)} are calibration seeds too; predict on fresh seeds only")
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    spec_path = out / "calibration_spec.json"
    spec_json = {**dc.asdict(spec), "seeds": list(spec.seeds), "rungs": list(spec.rungs),
                 "overrides": json.loads(json.dumps([[k, v] for k, v in spec.overrides])),
                 "population_digest": population.digest(), "space": [list(s) for s in space]}
    if spec_path.exists():
        if not resume:
            raise ValueError(f"{spec_path} exists: pass --resume to finish that calibration, or choose another --out")
        old = json.loads(spec_path.read_text())
        changed = [k for k in spec_json if k != "evaluations" and old.get(k) != spec_json[k]]
        if changed:
            raise ValueError(f"{spec_path}: this folder holds a calibration with other {', '.join(changed)}; "
                             f"use another --out or the same options")
    spec_path.write_text(json.dumps(spec_json, indent=2, default=str) + "\n")
    target = PAPER_TABLE_II[spec.configuration]
    with executor_for(executor, workers, scheduler, client) as pool:
        measuring = Measuring(pool, progress=progress)
        study = _optuna_study(spec, out)
        start = time.perf_counter()
        _search(study, spec, population, space, target, out, measuring)
        report = _report(study, spec, population, space, target, out)
        report["wall_time_s_this_run"] = time.perf_counter() - start
        (out / "calibration.json").write_text(json.dumps(report, indent=2, default=float) + "\n")
        plot_calibration(report, out)
        if predict_seeds:
            fitted = load_population(out / "population.yaml")
            folder = out / "prediction" / fitted.digest()  # a later, better fit is predicted afresh
            report["prediction"] = predict(fitted, predict_seeds, spec, folder, measuring)
            report["prediction"]["folder"] = str(folder.relative_to(out))
            report["wall_time_s_this_run"] = time.perf_counter() - start
            (out / "calibration.json").write_text(json.dumps(report, indent=2, default=float) + "\n")
    return report


def _optuna_study(spec: CalibrationSpec, out: Path):
    """The Optuna study in ``out/calibration.db``, its interrupted candidates asked again."""
    optuna.logging.set_verbosity(optuna.logging.WARNING)
    study = optuna.create_study(
        study_name="calibration", storage=f"sqlite:///{out / 'calibration.db'}", load_if_exists=True,
        direction="minimize", pruner=optuna.pruners.MedianPruner(n_startup_trials=3, n_warmup_steps=0))
    # Seeded by what the study holds already: a resumed calibration does not
    # draw its first random candidates again (the same seed would).
    study.sampler = optuna.samplers.TPESampler(seed=spec.sampler_seed + len(study.trials), multivariate=True,
                                               n_startup_trials=min(6, spec.evaluations))
    for stale in study.get_trials(deepcopy=False, states=(optuna.trial.TrialState.RUNNING,)):
        study.tell(stale.number, state=optuna.trial.TrialState.FAIL)  # interrupted: asked again below
        study.enqueue_trial(stale.params, skip_if_exists=False)
    return study


def _search(study, spec: CalibrationSpec, population: Population, space: list, target: dict, out: Path,
            measuring: Measuring) -> None:
    """Ask and measure candidates, rung by rung, until ``spec.evaluations`` are finished or pruned."""
    finished = (optuna.trial.TrialState.COMPLETE, optuna.trial.TrialState.PRUNED)
    while len(study.get_trials(deepcopy=False, states=finished)) < spec.evaluations:
        trial = study.ask()
        params = {f"{f}:{h}": trial.suggest_float(f"{f}:{h}", low, high) for f, h, low, high in space}
        folder = out / "evaluations" / _key(params)
        folder.mkdir(parents=True, exist_ok=True)
        (folder / "params.json").write_text(json.dumps(params, indent=2) + "\n")
        fitted = candidate(population, params)
        pruned = False
        for rung in spec.rungs:
            tables = measure(fitted, spec.seeds, rung, [spec.configuration], folder, measuring, spec.scenes,
                             spec.duration_s, label=f"candidate {trial.number}, {rung} trials a seed",
                             at_least=spec.rungs[-1], overrides=spec.overrides)
            value = _mean_loss(tables, spec.configuration, target)
            trial.set_user_attr(f"rung_{rung}", {"loss": value, "seeds": _summary(tables, spec.configuration)})
            trial.report(value, step=rung)
            if rung != spec.rungs[-1] and trial.should_prune():
                pruned = True
                break
        if pruned:
            study.tell(trial, state=optuna.trial.TrialState.PRUNED)
        else:
            study.tell(trial, value)


def _report(study, spec: CalibrationSpec, population: Population, space: list, target: dict, out: Path) -> dict:
    evaluations = []
    for t in study.get_trials(deepcopy=False):
        if t.state not in (optuna.trial.TrialState.COMPLETE, optuna.trial.TrialState.PRUNED):
            continue
        rungs = {int(k.split("_")[1]): v for k, v in t.user_attrs.items() if k.startswith("rung_")}
        last = max(rungs) if rungs else None
        evaluations.append({"number": t.number, "state": t.state.name.lower(), "params": t.params,
                            "loss": t.value if t.value is not None else (rungs[last]["loss"] if last else None),
                            "trials_per_seed": last, "rungs": rungs})
    complete = [e for e in evaluations if e["state"] == "complete"]
    if not complete:
        raise RuntimeError("no candidate was measured at the full trial count; raise --evaluations")
    best = min(complete, key=lambda e: e["loss"])
    full = best["rungs"][spec.rungs[-1]]["seeds"]
    fitted = candidate(population, best["params"])
    fitted.name = spec.name
    checks = range_checks(population, best["params"], space)
    fitted.description = (f"The people of the {population.name} population, with "
                          + ", ".join(f"the {h} of {f.rsplit('.', 1)[-1]}" for f, h, _, _ in space)
                          + f" fitted by cotransport calibrate to the paper's literal {spec.configuration} column "
                          f"on the {spec.scenes} scenes (see calibration: below).")
    fitted.parameters = [dc.replace(p, fit={}) for p in fitted.parameters]
    fitted.calibration = {
        "fitted_to": {"configuration": spec.configuration, **{k: target[k] for k in METRICS}},
        "scenes": spec.scenes, "calibration_seeds": list(spec.seeds), "trials_per_seed": spec.rungs[-1],
        "setup": [[k, v] for k, v in spec.overrides],  # every trial ran with these fields (cotransport paper's)
        "from_population": str(population.path.name if population.path else population.name),
        "fitted": {c["parameter"] + ":" + c["hyper"]: c["value"] for c in checks},
        "outside_source_range": [c["parameter"] + ":" + c["hyper"] for c in checks if c["outside_source_range"]],
        "at_search_edge": [c["parameter"] + ":" + c["hyper"] for c in checks if c["at_search_edge"]],
        "achieved": {seed: {k: m[k] for k in METRICS} for seed, m in full.items()}}
    save_population(fitted, out / "population.yaml")
    return {"target": {"configuration": spec.configuration, **{k: target[k] for k in METRICS}},
            "tolerances": TOLERANCES, "scenes": spec.scenes, "calibration_seeds": list(spec.seeds),
            "setup": [[k, v] for k, v in spec.overrides],
            "rungs": list(spec.rungs), "space": [list(s) for s in space], "evaluations": evaluations,
            "best": {"number": best["number"], "params": best["params"], "loss": best["loss"], "seeds": full,
                     "within_tolerance": {seed: _within(m, target) for seed, m in full.items()},
                     "range_checks": checks},
            "trials_run": sum(len(read_rows(p)) for p in (out / "evaluations").glob("*/seed_*/results.csv"))}


def robot_known_collisions(results_csv, configuration: str) -> int:
    """Trials of a configuration whose object entered an obstacle the robot
    knows (its smallest clearance to them, on the surface grid, below 0)."""
    count = 0
    for r in read_rows(results_csv):
        value = r.get("min_clearance_robot_known_m")
        if r["policy"] == configuration and value not in ("", None) and float(value) < 0.0:
            count += 1
    return count


def predict(population: Population, seeds, spec: CalibrationSpec, out_dir, measuring: Measuring) -> dict:
    """The fitted population on fresh seeds: each configuration's table and,
    for each of the paper's columns (the fitted one and the predicted), every
    row as it comes out beside the paper's value (:func:`against_paper`)."""
    tables = measure(population, seeds, spec.rungs[-1], PREDICTED, out_dir, measuring, spec.scenes, spec.duration_s,
                     label="prediction", overrides=spec.overrides)
    Path(out_dir).mkdir(parents=True, exist_ok=True)
    result = {"prediction_seeds": list(seeds), "calibration_seeds": list(spec.seeds), "trials_per_seed": spec.rungs[-1],
              "fitted_configuration": spec.configuration,
              "predicted_configurations": [c for c in PAPER_TABLE_II if c != spec.configuration], "seeds": {}}
    for seed, table in tables.items():
        compared = against_paper(table)
        result["seeds"][str(seed)] = {
            "table": table,
            "robot_known_collisions": {c: robot_known_collisions(Path(out_dir, f"seed_{seed}", "results.csv"), c)
                                       for c in PREDICTED},
            "against_paper": compared,
            "trust_safe_stop_paper_inside": {k: r["inside"] for k, r in compared["trust_safe_stop"].items()}}
    Path(out_dir, "prediction.json").write_text(json.dumps(result, indent=2, default=float) + "\n")
    Path(out_dir, "prediction.md").write_text(prediction_markdown(result))
    return result


def prediction_markdown(result: dict) -> str:
    fitted = result.get("fitted_configuration", CALIBRATED)
    roles = {c: "predicted" for c in result.get("predicted_configurations", ())}
    roles[fitted] = "fitted, on the calibration seeds"
    lines = [f"Prediction seeds {result['prediction_seeds']} (calibration seeds {result['calibration_seeds']}, "
             f"never used here), {result['trials_per_seed']} trials each. Every number as it came out, misses "
             f"included.", ""]
    for seed, entry in result["seeds"].items():
        lines += [f"## Seed {seed}", ""]
        if "against_paper" in entry:
            lines += against_paper_markdown(entry["table"], roles) + [""]
        lines += ["Trials into an obstacle the robot knows: "
                  + ", ".join(f"{c} {n}" for c, n in entry.get("robot_known_collisions", {}).items()), "",
                  table_markdown(entry["table"]), ""]
    return "\n".join(lines)


def plot_calibration(report: dict, out_dir) -> list:
    """``calibration_progress.png/pdf``: the loss of every candidate (pruned
    ones at the rung they stopped at) and the best so far, and each metric of
    every candidate against the paper's value and its tolerance."""
    plt = pyplot()
    evaluations = sorted(report["evaluations"], key=lambda e: e["number"])
    fig, axes = plt.subplots(1, 4, figsize=(15, 3.6))
    x = [e["number"] for e in evaluations]
    losses = [e["loss"] if e["loss"] is not None and math.isfinite(e["loss"]) else np.nan for e in evaluations]
    done = [e["state"] == "complete" for e in evaluations]
    axes[0].scatter([a for a, d in zip(x, done) if d], [v for v, d in zip(losses, done) if d], color="#1f4e9c",
                    label="measured at full trials")
    axes[0].scatter([a for a, d in zip(x, done) if not d], [v for v, d in zip(losses, done) if not d],
                    marker="x", color="grey", label="stopped early (pruned)")
    best, curve = np.inf, []
    for v, d in zip(losses, done):
        best = min(best, v) if d and np.isfinite(v) else best
        curve.append(best if np.isfinite(best) else np.nan)
    axes[0].plot(x, curve, color="k", lw=1, label="best so far")
    axes[0].axhline(1.0, color="green", ls=":", lw=1)
    axes[0].set_yscale("log")
    axes[0].set_xlabel("candidate")
    axes[0].set_title("loss (1: one metric at its tolerance)")
    axes[0].legend(fontsize=7)
    names = {"collision_free_rate": "collision-free success", "peak_human_force_N_mean": "mean peak force, N",
             "intervening_force_s_mean": "mean time above 30 N, s"}
    for ax, key in zip(axes[1:], METRICS):
        target, tol = report["target"][key], report["tolerances"][key]
        ax.axhspan(target - tol, target + tol, color="green", alpha=0.15, label="paper ± tolerance")
        ax.axhline(target, color="green", lw=1)
        for e in evaluations:
            rung = e["rungs"].get(e["trials_per_seed"]) if e["trials_per_seed"] else None
            if rung is None:
                continue
            values = [s[key] for s in rung["seeds"].values() if s[key] is not None]
            ax.scatter([e["number"]] * len(values), values, s=12,
                       color="#1f4e9c" if e["state"] == "complete" else "grey")
        ax.set_title(names[key])
        ax.set_xlabel("candidate")
    axes[1].legend(fontsize=7)
    fig.tight_layout()
    return save_figure(fig, Path(out_dir), "calibration_progress")
