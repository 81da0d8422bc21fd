"""``cotransport bench run``: what a whole run costs, in CPU time per simulated second.

In this process, one after another: each shipped scene in two configurations
(``default``, the safety layer; ``literal``, the paper's controller:
``controller.safety_filter: none``, ``controller.arbiter: paper``), with the
kinematic and the dynamic arm, and a sample of study trials (drawn scenes,
Table II's two configurations, run by the studies' own worker). Each case
runs once to warm the compiled kernels' caches, then ``repeats`` times; a
case's numbers are the medians of those:

* ``cpu_per_sim_s``: CPU seconds of the whole run (build, loop, summary) per
  simulated second, and ``x_real_time`` its inverse;
* ``phases_cpu_s``: the build (diagram, simulator), the loop (the
  simulator's steps) and the summary (log, metrics, guarantee), and
  ``loop_cpu_per_sim_s``;
* ``breakdown_share``: the shares of the loop and the summary, from one more
  run under ``cProfile``: the time of every function goes to its part's
  module (``systems/mpc`` the MPC, ``systems/safety`` the filter, ...), the
  time of shared code (numpy, pydrake's Python, the object's model) to the
  part that called it, and what Drake's C++ does between callbacks (events,
  ports, loggers, the dynamic arm's plant) to ``framework``; the profiler
  slows Python more than C++, so the shares are indicative.

``against`` (a previous report) adds each case's ratio of CPU per simulated
second, this one over that one; ``docs/results.md`` keeps the reports of the
versions measured. The machine is shared: compare reports measured side by
side, in one session.
"""

from __future__ import annotations

import cProfile
import logging
import pstats
import resource
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from cotransport.diagrams.run import finish_run, prepare_run, write_run
from cotransport.diagrams.scenario import load_scenario, save_scenario, shipped_scenario
from cotransport.studies.engine import process_worker
from cotransport.studies.random_scenarios import draw_scenarios
from cotransport.studies.study import StudyTrial

SCENES = ("default", "fig3_box_known_to_human", "fig4_wall_unknown_to_human")
CONFIGURATIONS = {"default": {},
                  "literal": {"controller.safety_filter": "none", "controller.arbiter": "paper"}}
ARMS = ("kinematic", "dynamic")
STUDY_CONFIGURATIONS = ("mpc_only", "trust_safe_stop+barrier")

# Where a function's time goes: the first of these its module's path ends
# with (the object's model only from Drake's own calls: the planner's
# linearisation uses the same kernels).
PARTS = (("systems/mpc/", "mpc"), ("systems/safety/", "filter"), ("systems/arbiter/", "arbiter"),
         ("systems/humans/", "human"), ("systems/arm/", "arm"), ("diagrams/clearance.py", "summary"),
         ("diagrams/metrics.py", "summary"), ("diagrams/guarantee.py", "summary"), ("diagrams/run.py", "logging"))
# diagrams/run.py's judge of every tick (at the target, stalled, diverged).
_MONITOR = "_monitor"
_MODEL = "systems/model/"
BREAKDOWN = ("dynamics", "mpc", "filter", "arbiter", "human", "arm", "monitor", "logging", "summary", "framework")


def _part(key) -> str | None:
    path = key[0].replace("\\", "/")
    if path.endswith("diagrams/run.py") and key[2] == _MONITOR:
        return "monitor"
    for suffix, part in PARTS:
        if suffix in path:
            return part
    return None


def breakdown(stats: dict) -> dict:
    """Each part's share of a profile (``pstats.Stats(...).stats``): see the
    module doc. A function outside every part shares its own time among its
    callers' parts by the time each call took."""
    shares: dict = {}

    def distribution(key, visiting=()) -> dict:
        if key in shares:
            return shares[key]
        part = _part(key)
        callers = stats[key][4]
        if part is None and _MODEL in key[0].replace("\\", "/"):
            # The object's model: its own when Drake calls it (a callback), else its caller's.
            part = "dynamics" if any(caller[0] == "~" for caller in callers) else None
        if part is not None:
            result = {part: 1.0}
        elif not callers or key in visiting or key[0] == "~" and "AdvanceTo" in key[2]:
            result = {"framework": 1.0}
        else:
            total = sum(edge[3] for edge in callers.values()) or 1.0
            result = {}
            for caller, edge in callers.items():
                for name, weight in distribution(caller, visiting + (key,)).items():
                    result[name] = result.get(name, 0.0) + weight * (edge[3] or 0.0) / total
        shares[key] = result
        return result

    totals = dict.fromkeys(BREAKDOWN, 0.0)
    for key, entry in stats.items():
        for name, weight in distribution(key).items():
            totals[name] = totals.get(name, 0.0) + weight * entry[2]
    whole = sum(totals.values()) or 1.0
    return {name: round(value / whole, 4) for name, value in totals.items()}


def _timed_run(scenario, profile: cProfile.Profile | None = None) -> dict:
    """One run of ``scenario``: CPU seconds of each phase, and the simulated
    seconds (the loop's and the summary's calls profiled by ``profile``)."""
    clock = time.process_time
    start = clock()
    run = prepare_run(scenario)
    built = clock()
    if profile is not None:
        profile.enable()
    going = run.start()
    t, end = 0.0, scenario.simulation.duration_s
    while going and t < end - 1e-9:
        going = run.advance(min(end, t + 1.0))
        t = run.context.get_time()
    looped = clock()
    result = finish_run(run)
    if profile is not None:
        profile.disable()
    summarised = clock()
    with tempfile.TemporaryDirectory() as folder:
        write_run(result, folder)
    return {"sim_s": float(run.context.get_time()), "build": built - start, "loop": looped - built,
            "summary": summarised - looped, "files": clock() - summarised,
            "end_reason": result.summary["end_reason"]}


def benchmark_case(scenario, repeats: int = 3) -> dict:
    """The numbers of the module doc for one scenario."""
    _timed_run(scenario)  # the kernels' caches loaded, the first-use costs paid
    runs = [_timed_run(scenario) for _ in range(repeats)]
    profile = cProfile.Profile()
    _timed_run(scenario, profile)
    sim_s = runs[0]["sim_s"]
    phases = {phase: statistics.median(r[phase] for r in runs) for phase in ("build", "loop", "summary", "files")}
    whole = phases["build"] + phases["loop"] + phases["summary"]
    return {"sim_s": round(sim_s, 3), "end_reason": runs[0]["end_reason"],
            "cpu_per_sim_s": round(whole / sim_s, 4), "x_real_time": round(sim_s / whole, 2),
            "loop_cpu_per_sim_s": round(phases["loop"] / sim_s, 4),
            "phases_cpu_s": {k: round(v, 4) for k, v in phases.items()},
            "breakdown_share": breakdown(pstats.Stats(profile).stats)}


def benchmark_study(trials: int = 4, seed: int = 0, repeats: int = 1) -> dict:
    """Study trials as a study runs them (:class:`StudyTrial`, the studies'
    worker, the arm off): CPU seconds per simulated second over ``trials``
    drawn scenes in each of Table II's two configurations."""
    scenes, _, _ = draw_scenarios(trials, seed)
    worker = process_worker()
    cpu, sim = {}, {}
    with tempfile.TemporaryDirectory() as folder:
        jobs = []
        for scenario in scenes:
            path = Path(folder) / f"{scenario.name}.yaml"
            save_scenario(scenario, path)
            jobs += [StudyTrial(str(path), configuration, loaded=scenario) for configuration in STUDY_CONFIGURATIONS]
        worker.run(jobs[0])  # warm
        for _ in range(repeats):
            for trial in jobs:
                start = time.process_time()
                row = worker.run(trial)
                cpu.setdefault(trial.configuration, []).append(time.process_time() - start)
                sim.setdefault(trial.configuration, []).append(float(row.get("simulated_s") or 0.0))
    return {configuration: {"trials": len(cpu[configuration]), "sim_s": round(sum(sim[configuration]), 3),
                            "cpu_per_sim_s": round(sum(cpu[configuration]) / max(sum(sim[configuration]), 1e-9), 4)}
            for configuration in cpu}


def command_line(scene: str, repeats: int = 3) -> dict:
    """``cotransport run --scenario SCENE --no-html`` in a fresh process
    (startup included): the medians of its wall time and its CPU time, s."""
    walls, cpus = [], []
    with tempfile.TemporaryDirectory() as folder:
        for _ in range(repeats):
            before = resource.getrusage(resource.RUSAGE_CHILDREN)
            start = time.perf_counter()
            subprocess.run([sys.executable, "-m", "cotransport.cli", "run", "--scenario", scene, "--no-html",
                            "--out", folder], check=True, capture_output=True)
            walls.append(time.perf_counter() - start)
            after = resource.getrusage(resource.RUSAGE_CHILDREN)
            cpus.append(after.ru_utime + after.ru_stime - before.ru_utime - before.ru_stime)
    return {"wall_s": round(statistics.median(walls), 3), "cpu_s": round(statistics.median(cpus), 3)}


def benchmark_run(scenes=SCENES, configurations=tuple(CONFIGURATIONS), arms=ARMS, repeats: int = 3,
                  study_trials: int = 4, command_line_repeats: int = 3, duration_s: float | None = None,
                  against: dict | None = None, progress: bool = False) -> dict:
    """The report of the module doc. ``duration_s`` caps every run (else the
    scene's own end: at the target, stalled, or its duration);
    ``command_line_repeats`` fresh processes per scene (0: none)."""
    logging.getLogger("drake").setLevel(logging.WARNING)
    cases = {}
    for arm in arms:
        for configuration in configurations:
            for name in scenes:
                overrides = {**CONFIGURATIONS[configuration], "robot.arm": arm}
                scenario = load_scenario(shipped_scenario(name), check_reach=False, **overrides)
                if duration_s is not None:
                    scenario.simulation.duration_s = min(scenario.simulation.duration_s, duration_s)
                key = f"{name}:{configuration}:{arm}"
                cases[key] = benchmark_case(scenario, repeats)
                if progress:
                    c = cases[key]
                    print(f"{key}: {c['x_real_time']} x real time ({c['cpu_per_sim_s']} CPU s per simulated s, "
                          f"{c['sim_s']} s simulated)", file=sys.stderr, flush=True)
    report = {"cases": cases}
    if command_line_repeats > 0:
        report["command_line"] = {name: command_line(name, command_line_repeats) for name in scenes}
    if study_trials > 0:
        report["study"] = benchmark_study(study_trials)
    if against is not None:
        report["against"] = {key: round(case["cpu_per_sim_s"] / against["cases"][key]["cpu_per_sim_s"], 3)
                             for key, case in cases.items() if key in against.get("cases", {})}
        if "study" in report and "study" in against:
            report["against"].update({f"study:{c}": round(v["cpu_per_sim_s"] / against["study"][c]["cpu_per_sim_s"], 3)
                                      for c, v in report["study"].items() if c in against["study"]})
    return report
