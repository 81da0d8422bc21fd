"""The ``cotransport`` command line.

    cotransport run [--scenario FILE] [--out DIR] [--policy NAME] [--planner NAME]
                    [--duration S] [--seed N] [--no-arm] [--live] [--realtime] [--set KEY=VALUE ...]
                    [--population FILE --seed S]
    cotransport bench mpc [--states N] [--scaling] [--out FILE]
    cotransport bench sim [--out FILE]
    cotransport bench run [--scenes A,B] [--configurations default,literal] [--arms kinematic,dynamic]
                          [--repeats N] [--study-trials N] [--command-line N] [--duration S] [--against FILE]
                          [--out FILE]
    cotransport study [--trials N] [--seed S] [--policies A,B] [--out DIR] [--resume]
                      [--executor local|dask] [--scheduler ADDRESS] [--workers N] [--duration S]
                      [--set KEY=VALUE ...] [--scenes default|paper] [--population FILE]
    cotransport calibrate [--population FILE] [--configuration mpc_only] [--seeds 1000,1001] [--rungs 25,50,100]
                          [--evaluations N] [--predict-seeds 2000,2001|none] [--out DIR] [--resume] [--workers N]
                          [--executor local|dask]
    cotransport sweep --x NAME=v1,v2 --y NAME=v1,v2 [--configurations A,B] [--trials N] [--seed S]
                      [--scenes paper|default] [--population FILE] [--out DIR] [--resume] [--executor local|dask]
    cotransport campaign [--policies A,B] [--scenes S,T] [--adversaries ...] [--faults ...]
                         [--magnitudes 0.25,0.5,1] [--out DIR] [--resume] [--workers N]
                         [--falsify-budget N] [--arm kinematic|dynamic]
    cotransport falsify [--scenario FILE] [--set KEY=VALUE ...] [--budget N] [--seed S] [--out DIR]
                        [--resume] [--workers N] [--executor local|dask] [--scheduler ADDRESS]
                        [--duration S] [--segment S] [--families A,B] [--popsize N]

    cotransport check [SCENARIO | --scenario FILE] [--policy NAME] [--set KEY=VALUE ...]
    cotransport paper [--out DIR] [--trials N] [--seed S] [--workers N] [--population FILE]
                      [--set KEY=VALUE ...] [--resume]

Exit codes: 0 ok, 1 the run itself failed (check: U^h not covered), 2 bad input.
"""

from __future__ import annotations

import json
import os
import sys
import tempfile
from pathlib import Path

from cotransport.blas import single_blas_thread
from cotransport.cli_parser import build_parser

single_blas_thread()  # before numpy loads (every command imports it later)


class BadInput(Exception):
    """An error in what the user gave us; printed as one line, exit code 2."""


def output_folder(path, option: str = "--out") -> Path:
    """``path`` as a folder this process can write in (created if missing);
    BadInput, one line, if it cannot be."""
    folder = Path(path)
    if folder.exists() and not folder.is_dir():
        raise BadInput(f"{option} {path}: is a file, not a folder")
    try:
        folder.mkdir(parents=True, exist_ok=True)
        with tempfile.NamedTemporaryFile(dir=folder, prefix=".cotransport-write-check-"):
            pass
    except OSError as e:
        raise BadInput(f"{option} {path}: cannot write there ({e.strerror or e})") from None
    return folder


def output_file(path, option: str = "--out") -> Path:
    """``path`` as a file this process can write (its folder created if
    missing); BadInput, one line, if it cannot be."""
    file = Path(path)
    if file.is_dir():
        raise BadInput(f"{option} {path}: is a folder, not a file")
    try:
        output_folder(file.parent, option)
    except BadInput as e:
        raise BadInput(f"{option} {path}: cannot write its folder ({str(e).rsplit('(', 1)[-1]}") from None
    return file


def _load(args):
    from cotransport.diagrams.scenario import (PLANNER_NAMES, POLICY_NAMES, ScenarioError, load_scenario,
                                              shipped_scenario)
    path = Path(args.scenario) if args.scenario else shipped_scenario("default")
    if args.scenario and not path.exists() and shipped_scenario(args.scenario).exists():
        path = shipped_scenario(args.scenario)  # a shipped scenario by name, e.g. fig4_wall_unknown_to_human
    overrides = {}
    if getattr(args, "policy", None):
        if args.policy not in POLICY_NAMES:
            raise BadInput(f"--policy: must be one of {', '.join(POLICY_NAMES)}, got {args.policy!r}")
        overrides["controller.policy"] = args.policy
    if getattr(args, "planner", None):
        if args.planner not in PLANNER_NAMES:
            raise BadInput(f"--planner: must be one of {', '.join(PLANNER_NAMES)}, got {args.planner!r}")
        overrides["controller.planner"] = args.planner
    if getattr(args, "seed", None) is not None:
        overrides["simulation.seed"] = args.seed
    if getattr(args, "no_arm", False):
        overrides["robot.simulate_arm"] = False
    if getattr(args, "live", False):
        overrides["human.model"] = "live"
    overrides.update(_parse_set(getattr(args, "set", None)))
    try:
        return load_scenario(path, **overrides)
    except ScenarioError as e:
        raise BadInput(str(e)) from None


def _parse_set(items) -> dict:
    """--set KEY=VALUE pairs (dotted scenario fields, YAML values)."""
    overrides = {}
    for item in items or []:
        key, sep, value = item.partition("=")
        if not sep or not key.strip():
            raise BadInput(f"--set: expected KEY=VALUE (e.g. human.model.obstacle_reaction=khatib), got {item!r}")
        overrides[key.strip()] = value.strip()
    return overrides


def _population(name_or_path):
    """The population of --population (a file or a shipped name), or None."""
    if not name_or_path:
        return None
    from cotransport.studies.population import PopulationError, load_population
    try:
        return load_population(name_or_path)
    except PopulationError as e:
        raise BadInput(f"--population: {e}") from None


def _run(args) -> int:
    from cotransport.diagrams.run import record_run, simulate, write_run
    from cotransport.diagrams.scenario import save_scenario
    from cotransport.systems.humans import ReplayError
    population = _population(args.population)
    if population is not None and args.seed is None:
        raise BadInput("--population: give --seed S too (the person drawn is the seed's)")
    scenario = _load(args)
    out = Path(args.out)
    if population is not None:
        from cotransport.diagrams.scenario import ScenarioError, validate
        from cotransport.studies.population import apply_human, draw_human
        human = draw_human(population, args.seed)
        try:
            apply_human(scenario, human)
            apply_human(scenario, _parse_set(args.set))  # --set still has the last word
            validate(scenario, args.scenario or "--population", check_reach=False)
        except ScenarioError as e:
            raise BadInput(f"--population {args.population}: {e}") from None
        print(f"human drawn from {population.name} with seed {args.seed}: "
              + json.dumps({k: round(v, 6) if isinstance(v, float) else v for k, v in human.items()}))
    save_scenario(scenario, out / "scenario.yaml")
    if args.duration is not None and args.duration <= 0:
        raise BadInput(f"--duration: must be > 0, got {args.duration}")
    try:
        if args.live:
            from cotransport.diagrams.live import play
            result = play(scenario, out, host=args.host, announce=lambda text: print(text, flush=True))
        elif args.no_html:
            result = simulate(scenario, progress=sys.stderr.isatty(), duration_s=args.duration,
                              realtime_rate=1.0 if args.realtime else 0.0)
            write_run(result, out)
        else:
            result = record_run(scenario, out, progress=sys.stderr.isatty(), duration_s=args.duration,
                                realtime_rate=1.0 if args.realtime else 0.0, host=args.host)
    except ReplayError as e:
        raise BadInput(str(e)) from None
    if args.plots:
        from cotransport.studies.plots import plot_run
        plot_run(result, out)
    s = result.summary
    print(json.dumps({k: s[k] for k in ("scenario", "policy", "collision_free", "reached_target",
                                        "time_to_target_s", "peak_human_force_N", "intervening_force_s",
                                        "safe_stop_s", "mean_alpha", "error")}))
    print(f"wrote {out}/scenario.yaml, {out}/log.csv, {out}/summary.json"
          + ("" if args.no_html else f", {out}/meshcat.html"))
    return 1 if result.error else 0


def _bench(args) -> int:
    if args.what not in ("mpc", "sim", "run"):
        raise BadInput(f"bench: unknown benchmark {args.what!r} (available: mpc, sim, run)")
    if args.what == "run":
        return _bench_run(args)
    if args.what == "sim":
        from cotransport.studies.bench import benchmark_sim
        text = json.dumps(benchmark_sim(), indent=2)
        print(text)
        if args.out:
            Path(args.out).write_text(text + "\n")
        return 0
    if args.states < 1:
        raise BadInput(f"--states: must be >= 1, got {args.states}")
    from cotransport.studies.bench import benchmark_mpc, benchmark_scaling
    report = benchmark_mpc(n_states=args.states, progress=sys.stderr.isatty())
    if args.scaling:
        report["scaling"] = benchmark_scaling(progress=sys.stderr.isatty())
    text = json.dumps(report, indent=2)
    print(text)
    if args.out:
        Path(args.out).write_text(text + "\n")
    return 0


def _bench_run(args) -> int:
    """``bench run``: whole runs' CPU time per simulated second (studies/bench_run.py)."""
    from cotransport.studies.bench_run import ARMS, CONFIGURATIONS, benchmark_run
    scenes = [s.strip() for s in args.scenes.split(",") if s.strip()]
    configurations = [c.strip() for c in args.configurations.split(",") if c.strip()]
    arms = [a.strip() for a in args.arms.split(",") if a.strip()]
    for option, values, known in (("--configurations", configurations, tuple(CONFIGURATIONS)),
                                  ("--arms", arms, ARMS)):
        unknown = [v for v in values if v not in known]
        if unknown or not values:
            raise BadInput(f"{option}: {', '.join(unknown) or 'none given'} (known: {', '.join(known)})")
    for option, value, least in (("--repeats", args.repeats, 1), ("--study-trials", args.study_trials, 0),
                                 ("--command-line", args.command_line, 0)):
        if value < least:
            raise BadInput(f"{option}: must be >= {least}, got {value}")
    if args.duration is not None and not args.duration > 0:
        raise BadInput(f"--duration: must be > 0, got {args.duration}")
    from cotransport.diagrams.scenario import shipped_scenario
    for name in scenes:
        if not Path(shipped_scenario(name)).is_file():
            raise BadInput(f"--scenes: no shipped scene {name!r}")
    against = None
    if args.against:
        try:
            against = json.loads(Path(args.against).read_text())
        except (OSError, ValueError) as e:
            raise BadInput(f"--against {args.against}: {e}") from None
    report = benchmark_run(scenes, configurations, arms, repeats=args.repeats, study_trials=args.study_trials,
                           command_line_repeats=args.command_line, duration_s=args.duration, against=against,
                           progress=sys.stderr.isatty())
    text = json.dumps(report, indent=2)
    print(text)
    if args.out:
        Path(args.out).write_text(text + "\n")
    return 0


def _study(args) -> int:
    from cotransport.studies.configurations import parse_configurations
    from cotransport.studies.study import run_study
    try:
        policies = parse_configurations(args.policies)
    except ValueError as e:
        raise BadInput(str(e)) from None
    if args.trials < 1:
        raise BadInput(f"--trials: must be >= 1, got {args.trials}")
    _check_execution(args)
    overrides = _parse_set(args.set)
    for key in ("controller.policy", "controller.safety_filter"):
        if key in overrides:
            raise BadInput(f"--set {key}: each configuration of --policies sets it; set one of its fields "
                           f"instead (e.g. {key}.FIELD=VALUE)")
    population = _population(args.population)
    try:
        from cotransport.diagrams.scenario import Scenario, ScenarioError, apply_overrides
        from cotransport.studies.random_scenarios import scene_options
        apply_overrides(Scenario(), overrides)  # a bad key or value fails here, before any trial
        scene_options(args.scenes, None)
        table = run_study(args.trials, args.seed, policies, args.out, resume=args.resume,
                          executor=args.executor, scheduler=args.scheduler, workers=args.workers,
                          duration_s=args.duration, simulate_arm=args.arm, progress=sys.stderr.isatty(),
                          overrides=overrides, scenes=args.scenes, population=population)
    except (ScenarioError, ValueError) as e:
        raise BadInput(str(e)) from None
    print(Path(args.out, "table.md").read_text())
    print(f"wrote {args.out}/results.csv, collisions.csv, table.md, table.json, study_metrics.png/pdf, "
          f"paired_differences.png/pdf, failures_by_kind.png/pdf and peak_force_distribution.png/pdf "
          f"in {table['wall_time_s']:.0f} s")
    return 0


def _seeds(text: str, option: str) -> list:
    try:
        seeds = [int(v) for v in text.split(",") if v.strip()]
    except ValueError:
        raise BadInput(f"{option}: expected comma-separated integers, got {text!r}") from None
    if any(seed < 0 for seed in seeds) or len(set(seeds)) != len(seeds):
        raise BadInput(f"{option}: expected distinct seeds >= 0, got {text!r}")
    return seeds


def _check_execution(args, duration: bool = True) -> None:
    """Where the trials run (--executor) and, for studies, the cap on each (--duration)."""
    from cotransport.studies.engine import check_executor
    try:
        check_executor(args.executor)
    except ValueError as e:
        raise BadInput(str(e)) from None
    if duration and args.duration is not None and args.duration <= 0:
        raise BadInput(f"--duration: must be > 0, got {args.duration}")


def _calibrate(args) -> int:
    from cotransport.studies.calibrate import CalibrationSpec, run_calibration
    from cotransport.studies.population import PopulationError
    seeds = _seeds(args.seeds, "--seeds")
    predict = _seeds(args.predict_seeds, "--predict-seeds") if args.predict_seeds not in ("", "none") else []
    rungs = _seeds(args.rungs, "--rungs")
    _check_execution(args)
    _population(args.population)  # a bad file fails here, with its own message
    from cotransport.studies.paper import PAPER_SETUP
    spec = CalibrationSpec(population=args.population, seeds=tuple(seeds), rungs=tuple(rungs),
                           evaluations=args.evaluations, scenes=args.scenes, configuration=args.configuration,
                           duration_s=args.duration, name=args.name,
                           overrides=PAPER_SETUP.overrides if args.setup == "paper" else ())
    try:
        report = run_calibration(spec, args.out, resume=args.resume, workers=args.workers, executor=args.executor,
                                 scheduler=args.scheduler, progress=sys.stderr.isatty(), predict_seeds=predict)
    except (PopulationError, ValueError) as e:
        raise BadInput(str(e)) from None
    best = report["best"]
    print(f"best candidate {best['number']} (loss {best['loss']:.2f}): "
          + ", ".join(f"{k} = {v:.4g}" for k, v in best["params"].items()))
    for seed, m in best["seeds"].items():
        print(f"  calibration seed {seed}: success {m['collision_free_rate']:.2f} {m['collision_free_ci95']}, "
              f"peak {m['peak_human_force_N_mean']:.1f} N, above 30 N {m['intervening_force_s_mean']:.2f} s")
    for check in best["range_checks"]:
        if check["outside_source_range"] or check["at_search_edge"]:
            print(f"  note: {check['parameter']}:{check['hyper']} = {check['value']:.4g} "
                  + ("lies outside its source's range " + str(check["source_range"])
                     if check["outside_source_range"] else f"is at the edge of its search bounds {check['search_bounds']}"))
    if "prediction" in report:
        print(Path(args.out, report["prediction"]["folder"], "prediction.md").read_text())
    print(f"wrote {args.out}/calibration.json, population.yaml, calibration_progress.png/pdf"
          + (f", {report['prediction']['folder']}/prediction.json and prediction.md" if predict else "")
          + f" in {report['wall_time_s_this_run']:.0f} s")
    return 0


def _sweep(args) -> int:
    from cotransport.studies.configurations import parse_configurations
    from cotransport.studies.population import PopulationError
    from cotransport.studies.sweep import parse_axis, run_sweep
    try:
        x, y = parse_axis(args.x, "--x"), parse_axis(args.y, "--y")
        configurations = parse_configurations(args.configurations, "--configurations")
    except ValueError as e:
        raise BadInput(str(e)) from None
    if args.trials < 1:
        raise BadInput(f"--trials: must be >= 1, got {args.trials}")
    _check_execution(args)
    overrides = _parse_set(args.set)
    population = _population(args.population)
    try:
        from cotransport.diagrams.scenario import Scenario, ScenarioError, apply_overrides
        apply_overrides(Scenario(), overrides)
        report = run_sweep(x, y, configurations, args.trials, args.seed, args.out, scenes=args.scenes,
                           population=population, overrides=overrides, resume=args.resume, executor=args.executor,
                           scheduler=args.scheduler, workers=args.workers, progress=sys.stderr.isatty(),
                           duration_s=args.duration)
    except (ScenarioError, PopulationError, ValueError) as e:
        raise BadInput(str(e)) from None
    print(f"{report['difference']} over {x.name} x {y.name}, {args.trials} trials a cell:")
    for cell in report["cells"]:
        d = cell["difference"]
        number = (lambda v: "–" if v is None else f"{v:.3g}")  # no interval from too few trials
        print(f"  {x.short}={cell['x']:g} {y.short}={cell['y']:g}: "
              + ", ".join(f"{k} {number(d[k]['mean'])} [{number((d[k]['ci95'] or [None, None])[0])}, "
                          f"{number((d[k]['ci95'] or [None, None])[1])}]"
                          + (" (contains 0)" if d[k]["contains_zero"] else "")
                          for k in ("success", "peak_human_force_N", "intervening_force_s")))
    print(f"wrote {args.out}/sweep.csv, sweep.json, sweep.png/pdf and cells/*/results.csv "
          f"in {report['wall_time_s']:.0f} s ({report['trials_run']} trials run)")
    return 0


def _campaign(args) -> int:
    from cotransport.studies import campaign
    from cotransport.studies.configurations import parse_configurations
    split = (lambda text: [v.strip() for v in text.split(",") if v.strip()])
    try:
        configurations = parse_configurations(args.policies)
        magnitudes = [float(v) for v in split(args.magnitudes)]
    except ValueError as e:
        raise BadInput(str(e) if "--" in str(e) else f"--magnitudes: expected numbers, got {args.magnitudes!r}") from None
    scenes, faults, adversaries = split(args.scenes), split(args.faults), split(args.adversaries)
    if args.falsify_budget < 0:
        raise BadInput(f"--falsify-budget: must be >= 0 evaluations per scene, got {args.falsify_budget}")
    try:
        campaign.check_options(scenes, magnitudes, faults, adversaries)
        report = campaign.run_campaign(args.out, configurations, scenes, magnitudes, faults, adversaries,
                                       resume=args.resume, workers=args.workers, progress=sys.stderr.isatty(),
                                       falsify_budget=args.falsify_budget, arm=args.arm)
    except ValueError as e:
        raise BadInput(str(e)) from None
    print(Path(args.out, "campaign.md").read_text())
    print(f"wrote {args.out}/campaign.csv, campaign.md, campaign.json and campaign_unsafe.png/pdf "
          f"in {report['wall_time_s']:.0f} s")
    return 0


def _check(args) -> int:
    """The guarantee the robot can give for a scenario, before any run."""
    from cotransport.diagrams.guarantee import guarantee
    if args.scenario_file:
        if args.scenario:
            raise BadInput("check: give the scenario once (positional or --scenario)")
        args.scenario = args.scenario_file
    entry = guarantee(_load(args))
    print(json.dumps(entry, ensure_ascii=False))
    verdict = "covered" if entry["covered"] else "NOT covered"
    print(f"U^h of the scenario ({entry['scenario_human_force_N']} N, {entry['scenario_human_torque_Nm']} N·m): "
          f"{verdict}; the robot certifies up to {entry['certified_human_force_N']} N and "
          f"{entry['certified_human_torque_Nm']} N·m per axis: {entry['reason']}")
    return 0 if entry["covered"] else 1


def _falsify(args) -> int:
    from cotransport.diagrams.scenario import ScenarioError, shipped_scenario
    from cotransport.studies.falsify import SearchSpec, run_falsification
    _check_execution(args, duration=False)  # the search checks its own run length
    if args.workers is not None and args.workers < 1:
        raise BadInput(f"--workers: must be >= 1, got {args.workers}")
    path = Path(args.scenario) if args.scenario else shipped_scenario("default")
    spec = SearchSpec(scenario=str(path.resolve()), overrides=_parse_set(args.set), seed=args.seed,
                      duration_s=args.duration, segment_s=args.segment,
                      families=tuple(f.strip() for f in args.families.split(",") if f.strip()),
                      popsize=args.popsize)
    try:
        report = run_falsification(spec, args.budget, args.out, resume=args.resume, executor=args.executor,
                                   scheduler=args.scheduler, workers=args.workers, progress=sys.stderr.isatty())
    except (ScenarioError, ValueError) as e:
        raise BadInput(str(e)) from None
    worst = report["worst"] or {}
    print(json.dumps({k: report[k] for k in ("evaluations", "smallest_robustness_m", "unsafe_evaluations",
                                             "unsafe_preventable", "failed_evaluations", "mean_wall_time_per_evaluation_s")}
                     | {"worst": {k: worst.get(k) for k in ("family", "violated", "preventable", "replay_matches")}}))
    print(f"wrote {args.out}/evaluations.csv, falsify.json, convergence.png/pdf and worst/scenario.yaml "
          f"in {report['wall_time_s']:.0f} s")
    return 0


def _paper(args) -> int:
    """Fig. 3, Fig. 4 and a Table II study, as the paper's set-up (studies/paper.py)."""
    from cotransport.diagrams.scenario import ScenarioError
    from cotransport.studies.paper import run_paper
    if args.trials < 1:
        raise BadInput(f"--trials: must be >= 1, got {args.trials}")
    if args.seed < 0:
        raise BadInput(f"--seed: must be >= 0, got {args.seed}")
    if args.workers is not None and args.workers < 1:
        raise BadInput(f"--workers: must be >= 1, got {args.workers}")
    population = _population(args.population)
    try:
        report = run_paper(args.out, trials=args.trials, seed=args.seed, population=population,
                           overrides=_parse_set(args.set), workers=args.workers, resume=args.resume,
                           progress=sys.stderr.isatty())
    except (ScenarioError, ValueError) as e:
        raise BadInput(str(e)) from None
    print(Path(args.out, "paper.md").read_text())
    print(f"wrote {args.out}/paper.md, paper.json, {', '.join(report['figures'])} (each a run with its plots) "
          f"and table_ii/ (a study)")
    return 0


COMMANDS = {"run": _run, "bench": _bench, "study": _study, "calibrate": _calibrate, "sweep": _sweep,
            "campaign": _campaign, "check": _check, "falsify": _falsify, "paper": _paper}


def kernels_cached(cache_dir: str | None = None) -> bool:
    """Whether numba's cache holds compiled kernels of this install: its
    files (``*.nbi``) beside the kernels' modules, or in NUMBA_CACHE_DIR."""
    import importlib.util
    folder = cache_dir if cache_dir is not None else os.environ.get("NUMBA_CACHE_DIR")
    if folder:
        return any(Path(folder).rglob("*.nbi"))
    spec = importlib.util.find_spec("cotransport.systems")  # found, not imported
    roots = list(spec.submodule_search_locations) if spec is not None else []
    return any(any(Path(root).glob("**/__pycache__/*.nbi")) for root in roots)


def say_if_compiling(stream=None, cache_dir: str | None = None) -> bool:
    """On an install whose kernels are not compiled yet, say (on stderr) that
    this run compiles them, once; returns whether it said so."""
    if kernels_cached(cache_dir):
        return False
    print("cotransport: first run on this install: numba compiles the kernels once (about a minute on 2 cores); "
          "later runs load them from its cache", file=stream or sys.stderr, flush=True)
    return True


def main(argv=None) -> int:
    args = build_parser(__doc__, COMMANDS).parse_args(argv)
    say_if_compiling()
    try:
        if args.command == "bench":
            if args.out:
                output_file(args.out)
        elif args.command != "check":  # check writes nothing
            output_folder(args.out)
        return args.func(args)
    except BadInput as e:
        print(f"cotransport: error: {e}", file=sys.stderr)
        return 2
    except BrokenPipeError:  # the reader of our output left (``| head``): not an error of the run
        os.dup2(os.open(os.devnull, os.O_WRONLY), sys.stdout.fileno())
        return 0


if __name__ == "__main__":
    sys.exit(main())
