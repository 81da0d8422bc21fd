"""The ``cotransport`` command line's arguments (:mod:`cotransport.cli` runs them)."""

from __future__ import annotations

import argparse
from collections.abc import Callable


def build_parser(description: str, commands: dict[str, Callable]) -> argparse.ArgumentParser:
    """Every command and its options (``cotransport COMMAND -h``); each
    command's parsed arguments carry its handler, ``commands[name]``, as ``func``."""
    parser = argparse.ArgumentParser(prog="cotransport", description=description,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    sub = parser.add_subparsers(dest="command", required=True)
    run = sub.add_parser("run", help="simulate one scenario")
    run.add_argument("--scenario", help="scenario YAML (default: the shipped scenarios/default.yaml)")
    run.add_argument("--out", default="runs/latest", help="output folder (default: runs/latest)")
    run.add_argument("--policy", help="override controller.policy")
    run.add_argument("--planner", help="override controller.planner (fast, sparse, reference)")
    run.add_argument("--seed", type=int, help="override simulation.seed")
    run.add_argument("--duration", type=float, help="simulate at most this many seconds")
    run.add_argument("--no-arm", action="store_true", help="skip the UR5e kinematics")
    run.add_argument("--no-html", action="store_true", help="do not record meshcat.html")
    run.add_argument("--plots", action="store_true", help="also write the run's figures (PNG and PDF)")
    run.add_argument("--live", action="store_true", help="play the human in the Meshcat page, in real time")
    run.add_argument("--host", default="localhost",
                     help="the address Meshcat listens on (default: this machine only; others are warned about)")
    run.add_argument("--realtime", action="store_true",
                     help="pace the simulation at real time and apply the MPC's wall-clock budget")
    run.add_argument("--set", action="append", metavar="KEY=VALUE",
                     help="override a scenario field, e.g. human.model.obstacle_reaction=khatib (repeatable)")
    run.add_argument("--population", metavar="FILE",
                     help="draw the human from this population (a file or a shipped name) with --seed")
    bench = sub.add_parser("bench", help="benchmarks (mpc, sim, run)")
    bench.add_argument("what", help="mpc (the planner and its peers), sim (the simulation per system) or run "
                                    "(CPU time per simulated second of whole runs)")
    bench.add_argument("--states", type=int, default=200, help="mpc: states sampled along closed-loop runs")
    bench.add_argument("--out", help="also write the JSON here")
    bench.add_argument("--scaling", action="store_true",
                       help="mpc: also the update's time over horizons 10/20/40 and 0/2/4/8 robot-known boxes")
    bench.add_argument("--scenes", default="default,fig3_box_known_to_human,fig4_wall_unknown_to_human",
                       help="run: shipped scenes, comma-separated")
    bench.add_argument("--configurations", default="default,literal",
                       help="run: default (the safety layer) and/or literal (the paper's controller)")
    bench.add_argument("--arms", default="kinematic,dynamic", help="run: kinematic and/or dynamic")
    bench.add_argument("--repeats", type=int, default=3, help="run: timed runs per case (after one to warm)")
    bench.add_argument("--study-trials", type=int, default=4,
                       help="run: drawn scenes timed as study trials, per configuration (0: none)")
    bench.add_argument("--command-line", type=int, default=3,
                       help="run: fresh 'cotransport run' processes timed per scene, startup included (0: none)")
    bench.add_argument("--duration", type=float, help="run: cap every run at this many simulated seconds")
    bench.add_argument("--against", metavar="FILE", help="run: a previous report (JSON) to give ratios against")
    study = sub.add_parser("study", help="a randomized study of policies")
    study.add_argument("--trials", type=int, default=100)
    study.add_argument("--seed", type=int, default=0)
    study.add_argument("--policies", default="mpc_only,trust_safe_stop,trust_safe_stop+barrier",
                       help="configurations: POLICY (the paper's literal controller) or POLICY+barrier "
                            "(with the safety layer; trust_safe_stop+barrier is the default configuration)")
    study.add_argument("--out", default="runs/study")
    study.add_argument("--resume", action="store_true", help="finish the study in --out")
    study.add_argument("--executor", default="local", help="local (processes) or dask")
    study.add_argument("--scheduler", help="a dask.distributed scheduler address, e.g. tcp://host:8786")
    study.add_argument("--workers", type=int, help="local processes (default: all cores)")
    study.add_argument("--duration", type=float, help="cap each trial at this many seconds (default: T)")
    study.add_argument("--arm", action="store_true", help="also simulate the UR5e (slower)")
    study.add_argument("--set", action="append", metavar="KEY=VALUE",
                       help="override a field of every trial's scenario (repeatable)")
    study.add_argument("--scenes", default="default",
                       help="the scene distribution: default, or paper (the set-up of the paper's Table II)")
    study.add_argument("--population", metavar="FILE",
                       help="draw each trial's human from this population (a file or a shipped name, "
                            "e.g. default, paper_calibrated)")
    calibrate = sub.add_parser("calibrate", help="fit a human population to one column of the paper's Table II "
                                                 "(mpc_only), then predict the other")
    calibrate.add_argument("--population", default="paper",
                           help="the population whose fit: entries (at most 3, one a target) are varied "
                                "(a file or a shipped name)")
    calibrate.add_argument("--setup", default="paper", choices=("paper", "none"),
                           help="the set-up every trial runs in: paper, cotransport paper's (the UR5e's admittance, "
                                "T = 100 s); none, the scenario's defaults")
    calibrate.add_argument("--configuration", default="mpc_only",
                           help="the column fitted: mpc_only (the other, trust_safe_stop, is predicted) or trust_safe_stop")
    calibrate.add_argument("--seeds", default="1000,1001", help="calibration seeds")
    calibrate.add_argument("--rungs", default="25,50,100",
                           help="trials per seed at each rung; a candidate goes on only if promising")
    calibrate.add_argument("--evaluations", type=int, default=24, help="candidates in all")
    calibrate.add_argument("--predict-seeds", default="2000,2001",
                           help="then predict the other column on these fresh seeds (disjoint from --seeds); "
                                "none: no prediction")
    calibrate.add_argument("--scenes", default="paper", help="the scene distribution (paper or default)")
    calibrate.add_argument("--name", default="paper_calibrated", help="the fitted population's name")
    calibrate.add_argument("--out", default="runs/calibrate")
    _add_trial_execution(calibrate, "calibration")
    sweep = sub.add_parser("sweep", help="the paired difference of two configurations over a grid of two parameters")
    sweep.add_argument("--x", required=True, metavar="NAME=v1,v2,...",
                       help="population.FIELD.HYPER, scenes.OPTION or a scenario field, and its values")
    sweep.add_argument("--y", required=True, metavar="NAME=v1,v2,...", help="the other axis, as --x")
    sweep.add_argument("--configurations", default="mpc_only,trust_safe_stop",
                       help="A,B: the maps show B - A on the same scenes and people")
    sweep.add_argument("--trials", type=int, default=100, help="trials a cell")
    sweep.add_argument("--seed", type=int, default=0)
    sweep.add_argument("--scenes", default="paper", help="the scene distribution (paper or default)")
    sweep.add_argument("--population", metavar="FILE", help="draw each trial's human from this population")
    sweep.add_argument("--set", action="append", metavar="KEY=VALUE", help="override a field of every trial")
    sweep.add_argument("--out", default="runs/sweep")
    _add_trial_execution(sweep, "sweep")
    campaign = sub.add_parser("campaign", help="scripted adversarial humans against the controller")
    campaign.add_argument("--policies", default="trust_safe_stop+barrier,trust_safe_stop,mpc_only",
                          help="configurations, as for study")
    campaign.add_argument("--scenes", default="default,fig3_box_known_to_human,fig4_wall_unknown_to_human",
                          help="shipped scenario names or .yaml files")
    campaign.add_argument("--adversaries", default=",".join(("steady", "push_release", "bump", "oscillate",
                                                             "pull_back", "let_go", "absent")))
    campaign.add_argument("--faults", default="none,dropout,bias,freeze,nan")
    campaign.add_argument("--magnitudes", default="0.25,0.5,1.0", help="fractions of U^h")
    campaign.add_argument("--arm", default="kinematic",
                          help="kinematic, or dynamic: the UR5e as a plant, with U^h set to what it certifies per scene")
    campaign.add_argument("--out", default="runs/campaign")
    campaign.add_argument("--resume", action="store_true", help="finish the campaign in --out")
    campaign.add_argument("--workers", type=int, help="local processes (default: all cores)")
    check = sub.add_parser("check", help="which U^h the robot can certify for a scenario, before running it")
    check.add_argument("scenario_file", nargs="?", help="the scenario YAML (or --scenario)")
    check.add_argument("--scenario", help="scenario YAML (default: the shipped scenarios/default.yaml)")
    check.add_argument("--policy", help="override controller.policy")
    check.add_argument("--set", action="append", metavar="KEY=VALUE",
                       help="override a scenario field, e.g. robot.arm=dynamic (repeatable)")
    campaign.add_argument("--falsify-budget", type=int, default=0,
                          help="also run the falsifier with this many evaluations per scene and configuration")
    falsify = sub.add_parser("falsify", help="search human wrenches within U^h for the least safe run")
    falsify.add_argument("--scenario", help="scenario YAML (default: the shipped scenarios/default.yaml)")
    falsify.add_argument("--set", action="append", metavar="KEY=VALUE",
                         help="override a scenario field (repeatable), e.g. controller.safety_filter=none")
    falsify.add_argument("--budget", type=int, default=100, help="evaluations (runs) in all")
    falsify.add_argument("--seed", type=int, default=0, help="the search's seed")
    falsify.add_argument("--out", default="runs/falsify")
    falsify.add_argument("--resume", action="store_true", help="finish (or extend) the search in --out")
    falsify.add_argument("--workers", type=int, help="local processes (default: all cores)")
    falsify.add_argument("--executor", default="local", help="local (processes) or dask")
    falsify.add_argument("--scheduler", help="a dask.distributed scheduler address, e.g. tcp://host:8786")
    falsify.add_argument("--duration", type=float, default=6.0, help="each run's length, s")
    falsify.add_argument("--segment", type=float, default=0.5,
                         help="a profile's segment, s: whole periods of the safety filter (0: one period)")
    falsify.add_argument("--families", default="push,torque_flip,push_release,profile",
                         help="search spaces: push, torque_flip, push_release, profile")
    falsify.add_argument("--popsize", type=int, default=0, help="CMA-ES population (0: its default, at most 12)")
    paper = sub.add_parser("paper", help="the paper's experiment: Fig. 3, Fig. 4 and a Table II study, "
                                         "beside the paper's numbers")
    paper.add_argument("--out", default="runs/paper")
    paper.add_argument("--trials", type=int, default=100, help="Table II's trials per configuration")
    paper.add_argument("--seed", type=int, default=0, help="the seed Table II's scenes are drawn from")
    paper.add_argument("--workers", type=int, help="local processes for Table II (default: all cores)")
    paper.add_argument("--population", metavar="FILE",
                       help="the population Table II's people are drawn from (default: the paper set-up's, "
                            "paper: ImpedanceHuman people, nothing fitted)")
    paper.add_argument("--set", action="append", metavar="KEY=VALUE",
                       help="override a field of every run, figures and trials (repeatable)")
    paper.add_argument("--resume", action="store_true", help="finish the run in --out")
    for name, command in sub.choices.items():
        command.set_defaults(func=commands[name])
    return parser


def _add_trial_execution(parser, what: str) -> None:
    """--resume, --executor, --scheduler, --workers, --duration of a command that runs studies' trials."""
    parser.add_argument("--resume", action="store_true", help=f"finish the {what} in --out")
    parser.add_argument("--executor", default="local", help="local (processes) or dask")
    parser.add_argument("--scheduler", help="a dask.distributed scheduler address")
    parser.add_argument("--workers", type=int, help="local processes (default: all cores)")
    parser.add_argument("--duration", type=float, help="cap each trial at this many seconds (default: T)")
