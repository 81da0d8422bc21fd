"""Randomized studies: every (scenario, policy) pair, in parallel, resumable.

``run_study(...)`` draws (or reuses) the trial scenarios in ``DIR/scenarios``,
runs every pair not yet in ``DIR/results.csv`` as a :class:`StudyTrial` on the
engine (:mod:`cotransport.studies.engine`: local processes or a Dask
cluster), appends each finished trial to ``results.csv`` at once (the
obstacles it entered to ``collisions.csv``) and writes its summary to
``DIR/trials/``, so an interrupted study loses nothing and ``resume=True``
runs only what is missing. Failed trials (an exception, a diverged
simulation) are recorded with their error, never dropped. At the end it
writes ``DIR/table.md`` and ``DIR/table.json`` (:mod:`cotransport.studies.table`:
Table II's rows, the paired differences, the failures by kind).

The scenes come from ``scenes`` (``default`` or ``paper``,
:mod:`cotransport.studies.random_scenarios`), drawn on a ``base`` scenario
file (None: the scenario's defaults); with a ``population``
(:mod:`cotransport.studies.population`) each trial's human is drawn with the
trial's seed and written into its scenario file, and ``results.csv`` gains a
column per drawn field.

Trials run, like every simulation that is not paced at real time, without the
MPC's wall-clock budget (so a trial rerun alone gives the same result) and,
unless asked, without the UR5e kinematics.

On a Dask cluster: start a scheduler and workers where the package is
installed (``dask scheduler`` on one host, ``dask worker tcp://HOST:8786`` on
each machine), then ``cotransport study --executor dask --scheduler
tcp://HOST:8786 ...``; the scenario files are read by the workers, so ``--out``
must be on a file system they share. Without ``--scheduler`` a local cluster
of processes is started.
"""

from __future__ import annotations

import copy
import dataclasses as dc
import hashlib
import json
import time
from pathlib import Path

from tqdm import tqdm

from cotransport.diagrams.run import RunResult
from cotransport.diagrams.scenario import Scenario, apply_overrides, load_scenario, validate
from cotransport.studies.configurations import configuration_overrides
from cotransport.studies.engine import Executor, append_row, executor_for, read_rows
from cotransport.studies.plots import plot_study
from cotransport.studies.population import Population, field_value, load_population, split_for_draws
from cotransport.studies.random_scenarios import draw_scenarios
from cotransport.studies.table import append_collisions, make_table, start_collisions, table_markdown

RESULT_COLUMNS = ("trial", "policy", "scenario_file", "collision_free", "reached_target", "success",
                  "time_to_target_s", "peak_human_force_N", "intervening_force_s", "safe_stop_s",
                  "mean_alpha", "min_clearance_robot_known_m", "min_clearance_human_known_m",
                  "end_reason", "stall_cause", "stall_free_way", "simulated_s", "wall_time_s", "error")


@dc.dataclass(frozen=True)
class StudyTrial:
    """One (scenario file, configuration) pair: a :class:`~cotransport.studies.engine.Trial`.

    ``configuration`` is a name of :mod:`cotransport.studies.configurations`
    (the row's ``policy``), ``overrides`` fields set on top of it (--set);
    ``record_fields`` (dotted scenario fields: the drawn human's) are read
    into the row from the scenario as run. ``loaded``: the Scenario that
    ``scenario_file`` holds, already in memory (it saves parsing the file,
    about half of a short trial's time; the file is what reruns the trial)."""

    scenario_file: str
    configuration: str
    duration_s: float | None = None  # None: the scenario's simulation.duration_s
    simulate_arm: bool = False
    overrides: dict = dc.field(default_factory=dict)
    record_fields: tuple = ()
    loaded: Scenario | None = None

    @property
    def columns(self) -> tuple:
        """Its row's columns in results.csv."""
        return RESULT_COLUMNS + tuple(self.record_fields)

    def row(self) -> dict:
        return {"trial": Path(self.scenario_file).stem, "policy": self.configuration,
                "scenario_file": str(self.scenario_file)}

    def scenario(self, row: dict, scratch: Path) -> Scenario:
        # The configuration first, so that a user's field of its variant
        # (controller.safety_filter.margin_m, say) applies on top of it.
        settings = {**configuration_overrides(self.configuration), **self.overrides}
        if self.loaded is None:
            scenario = load_scenario(self.scenario_file, check_reach=False, **settings)
        else:
            scenario = copy.deepcopy(self.loaded)
            apply_overrides(scenario, settings)
            validate(scenario, self.scenario_file, check_reach=False)
        scenario.robot.simulate_arm = self.simulate_arm
        row.update({field: field_value(scenario, field) for field in self.record_fields})
        return scenario

    def judge(self, row: dict, scenario: Scenario, result: RunResult) -> None:
        s = result.summary
        # "policy" stays the configuration's name (the summary's is the policy's alone).
        row.update({k: s.get(k) for k in RESULT_COLUMNS if k in s and k != "policy"})
        row["success"] = bool(s["collision_free"] and s["reached_target"] and not s["error"])
        row["error"] = s["error"] or ""
        row["summary"] = s

    def failed(self) -> dict:
        return {"collision_free": None, "reached_target": None, "success": None}


def run_study_trials(executor: Executor, jobs: list, progress: bool = False, label: str = "study",
                     summaries: Path | None = None, leave: bool = False) -> None:
    """Run ``(results_csv, StudyTrial)`` jobs, each row appended to its
    results.csv as it finishes, after the obstacles it entered to the
    collisions.csv beside it (and its summary written to ``summaries/`` as
    TRIAL_POLICY.json, if given)."""
    where = {(str(trial.scenario_file), trial.configuration): (results, trial.columns) for results, trial in jobs}
    for results in {results for results, _ in jobs}:
        start_collisions(results)
    with tqdm(total=len(jobs), unit="trial", desc=label, leave=leave, disable=not (progress and jobs)) as bar:
        for row in executor.run([trial for _, trial in jobs]):
            summary = row.pop("summary", None)
            if summaries is not None and summary is not None:
                (summaries / f"{row['trial']}_{row['policy']}.json").write_text(
                    json.dumps(summary, indent=2, default=str))
            results, columns = where[(row["scenario_file"], row["policy"])]
            if summary is not None:
                append_collisions(results, row, summary)
            append_row(results, row, columns)
            bar.update(1)


def run_study(trials: int, seed: int, policies, out_dir, resume: bool = False, executor: str | Executor = "local",
              scheduler: str | None = None, workers: int | None = None, duration_s: float | None = None,
              simulate_arm: bool = False, progress: bool = True, overrides: dict | None = None,
              scenes: str = "default", scene_options: dict | None = None, population=None,
              client=None, base: str | None = None) -> dict:
    """A study (see the module doc). ``scenes``: the scene distribution
    (``default`` or ``paper``, :mod:`cotransport.studies.random_scenarios`),
    with ``scene_options``; ``population``: a population file or
    :class:`~cotransport.studies.population.Population` from which each
    trial's human is drawn (None: every trial has the base scenario's human);
    ``executor``: ``local``, ``dask`` or an :class:`~cotransport.studies.engine.Executor`
    to use; ``client``: a running ``dask.distributed.Client`` to use."""
    out = Path(out_dir)
    scenario_dir = out / "scenarios"
    results_csv = out / "results.csv"
    (out / "trials").mkdir(parents=True, exist_ok=True)
    meta_path = out / "study.json"
    overrides = dict(overrides or {})
    if population is not None and not isinstance(population, Population):
        population = load_population(population)
    fields = population.fields if population is not None else []
    meta = {"trials": trials, "seed": seed, "policies": list(policies), "duration_s": duration_s,
            "overrides": overrides, "scenes": scenes, "scene_options": dict(scene_options or {}),
            "base": None if base is None else {"file": str(base), "digest": hashlib.sha256(
                Path(base).read_bytes()).hexdigest()[:12]},
            "population": None if population is None else {
                "name": population.name, "file": str(population.path) if population.path else None,
                "digest": population.digest(), "fields": fields}}
    same = ("trials", "seed", "overrides", "scenes", "scene_options", "base")
    if meta_path.exists() and resume:
        old = json.loads(meta_path.read_text())
        old_population = (old.get("population") or {}).get("digest")
        earlier = {"overrides": {}, "scenes": "default", "scene_options": {}, "base": None}  # keys studies once lacked
        if any(old.get(k, earlier.get(k)) != meta[k] for k in same) \
                or old_population != (meta["population"] or {}).get("digest"):
            raise ValueError(f"{meta_path}: this folder holds a study of {old['trials']} trials with seed "
                             f"{old['seed']}, scenes {old.get('scenes', 'default')}, overrides "
                             f"{old.get('overrides', {})} and population "
                             f"{(old.get('population') or {}).get('name')}"
                             + (f" on the base scenario {old['base']['file']}" if old.get("base") else "")
                             + "; use another --out or the same "
                             f"--trials, --seed, --scenes, --population and --set")
    elif results_csv.exists() and not resume:
        raise ValueError(f"{results_csv} exists: pass --resume to finish that study, or choose another --out")
    # An override at or above what the population draws goes on the scenes before the
    # people are drawn (on every trial after them it would replace each drawn person).
    before, after = split_for_draws(overrides, population)
    drawn_on = Scenario() if base is None else load_scenario(base, check_reach=False)
    apply_overrides(drawn_on, before)
    _, rejected, paths = draw_scenarios(trials, seed, scenario_dir, scenes=scenes, options=scene_options,
                                        population=population, base=drawn_on)
    meta["rejected_draws"] = rejected
    meta_path.write_text(json.dumps(meta, indent=2) + "\n")
    done = {(r["trial"], r["policy"]) for r in read_rows(results_csv)}
    jobs = [(results_csv, StudyTrial(str(p), policy, duration_s, simulate_arm, after, tuple(fields)))
            for p in paths for policy in policies if (p.stem, policy) not in done]
    start = time.perf_counter()
    with executor_for(executor, workers, scheduler, client) as pool:
        run_study_trials(pool, jobs, progress, "study", summaries=out / "trials", leave=True)
    table = make_table(results_csv, policies)
    table["wall_time_s"] = time.perf_counter() - start
    # The trials this invocation ran (a resumed study: only those), per wall second.
    table["trials_run"] = len(jobs)
    table["throughput_trials_per_s"] = len(jobs) / table["wall_time_s"] if jobs else None
    table["rejected_draws"] = rejected
    (out / "table.json").write_text(json.dumps(table, indent=2) + "\n")
    (out / "table.md").write_text(table_markdown(table))
    plot_study(table, results_csv, out)
    return table
