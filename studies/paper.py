"""The paper's experiment as the project sets it up: ``cotransport paper``.

``run_paper(out_dir, ...)`` runs, each under the paper's literal controller
(a configuration of :mod:`cotransport.studies.configurations` named by its
policy alone: ``controller.safety_filter: none`` and the arbiter's ``paper``
preset):

* the figures (:data:`FIGURES`): Fig. 3, the box only the human knows, under
  ``mpc_only`` and ``trust_safe_stop``; Fig. 4, the wall only the robot knows,
  under ``trust`` and ``trust_safe_stop``. Each runs in this process, on its
  scenario file's own seed; ``DIR/<run>/`` gets the run's files and plots
  (:func:`cotransport.studies.plots.plot_run`) and ``timeline.json``, the
  quantities the paper states of its figure, measured (:func:`timeline`);
* Table II: a study (:func:`cotransport.studies.study.run_study`) of
  ``mpc_only`` and ``trust_safe_stop`` on the set-up's scenes with its
  population, the scenes drawn from ``seed``, in ``DIR/table_ii/``;

then ``DIR/paper.md`` (every measured number beside the paper's) and
``DIR/paper.json``. The set-up is one value, :data:`PAPER_SETUP` (the study's
base scenario, the fields set on every run, the population, the scenes): by
default the bench's (:data:`BENCH`: the UR5e's admittance, ImpedanceHuman
people, T = 100 s; each figure run then sets its person's role); the
caller's ``overrides`` (``--set``) go on top, on every run.

Resumable: ``DIR/paper_setup.json`` records what was asked; with
``resume=True`` a figure run whose folder holds its timeline and the same
scenario is not rerun, and the study resumes as ``cotransport study --resume``.
"""

from __future__ import annotations

import dataclasses as dc
import json
from pathlib import Path

import numpy as np
from tqdm import tqdm

from cotransport.diagrams.metrics import intervals, run_geometry
from cotransport.diagrams.run import simulate, write_run
from cotransport.diagrams.scenario import Scenario, apply_overrides, load_scenario, save_scenario, shipped_scenario
from cotransport.diagrams.settings import obstacle_set
from cotransport.studies.configurations import configuration_overrides
from cotransport.studies.plots import plot_run
from cotransport.studies.population import Population, load_population
from cotransport.studies.study import run_study
from cotransport.studies.table import PAPER_TABLE_II, against_paper_markdown, failures_markdown, paired_markdown

# A force toward an obstacle counts from this many newtons (a choice: well above a held force's
# tremor, 0.1 N, and below any push that moves the 10 kg object; the paper marks its interval by eye).
ASSIST_N = 2.0


@dc.dataclass(frozen=True)
class FigureRun:
    """One run of a figure: ``scenario`` (a shipped name or a file) under ``configuration``."""

    name: str  # its folder under DIR
    figure: str  # the paper's figure
    scenario: str
    configuration: str
    overrides: tuple = ()  # (field, value) pairs of this run, after the set-up's, before the caller's


# The figures' people: the scenes' own roles (Fig. 3's follows, Fig. 4's leads) as the
# experiment's person (ImpedanceHuman) with its defaults, not a reaction made for the figure.
_FOLLOWER = (("human.model", "!ImpedanceHumanConfig {leadership: 0.0}"),)
_LEADER = (("human.model", "!ImpedanceHumanConfig {leadership: 1.0}"),)
FIGURES = (FigureRun("fig3_mpc_only", "Fig. 3", "fig3_box_known_to_human", "mpc_only", _FOLLOWER),
           FigureRun("fig3_trust_safe_stop", "Fig. 3", "fig3_box_known_to_human", "trust_safe_stop", _FOLLOWER),
           FigureRun("fig4_trust", "Fig. 4", "fig4_wall_unknown_to_human", "trust", _LEADER),
           FigureRun("fig4_trust_safe_stop", "Fig. 4", "fig4_wall_unknown_to_human", "trust_safe_stop", _LEADER))

# The bench's set-up (docs/arbiter.md, *The bench's loop*; docs/human.md, *ImpedanceHuman*):
# the UR5e's admittance between policy (7) and the object, the experiment's people, the
# paper's T and a stall that a person who stops to think does not end.
BENCH = (("human.model", "impedance"), ("robot.arm.admittance", {}), ("simulation.duration_s", 100.0),
         ("simulation.stall_timeout_s", 20.0))


@dc.dataclass(frozen=True)
class PaperSetup:
    """What ``cotransport paper`` runs, in one place: switch ``base`` (a
    scenario file the study's scenes are drawn on; None: the scenario's
    defaults) or ``overrides`` (fields set on every run, figures and trials)
    here to change the paper's set-up everywhere."""

    base: str | None = None
    overrides: tuple = BENCH  # (field, value) pairs, in order
    population: str = "paper"
    scenes: str = "paper"
    columns: tuple = ("mpc_only", "trust_safe_stop")
    figures: tuple = FIGURES


PAPER_SETUP = PaperSetup()


def then(*layers) -> dict:
    """The fields of ``layers`` applied in order as one ordered dict: a key a
    later layer sets again moves to that layer's place (a dict merge would
    keep it where it first came, before fields it should follow)."""
    out = {}
    for layer in layers:
        for key, value in dict(layer or {}).items():
            out.pop(key, None)
            out[key] = value
    return out


def figure_scenario(run: FigureRun, overrides: dict, caller: dict | None = None) -> Scenario:
    """A figure run's scenario: its file, its configuration, the set-up's
    ``overrides``, the run's own, then the caller's."""
    path = Path(run.scenario)
    if not path.exists():
        path = shipped_scenario(run.scenario)
    return load_scenario(path, **then(configuration_overrides(run.configuration), overrides, run.overrides, caller))


def _toward(scenario, log: dict, who: str) -> np.ndarray | None:
    """(rows, 3): the unit direction from the object's centre to the nearest
    obstacle ``who`` knows, per log row (None without one)."""
    known = obstacle_set(scenario).known_to(who)
    if not len(known):
        return None
    centres = np.column_stack([log[a] for a in "xyz"])
    d, _, outward = known.distances(centres)
    return -outward[np.arange(len(centres)), np.argmin(d, axis=1)]


def timeline(result) -> dict:
    """What the paper states of its figures, measured on one run: when the
    object came nearest an obstacle only the human knows (and trust then),
    trust's minimum, the safe stop's intervals, the intervals in which the
    robot pushed toward the nearest obstacle it knows (above ASSIST_N), and
    those in which the human pushed that way too, the obstacles entered, and
    the run's outcome."""
    log, s = result.log, result.summary
    t = np.asarray(log["time"])
    step = result.scenario.controller.time_step
    out = {k: s.get(k) for k in ("end_reason", "error", "simulated_s", "collision_free", "reached_target",
                                 "time_to_target_s", "peak_human_force_N", "intervening_force_s", "safe_stop_s",
                                 "safe_stop_intervals_s", "min_alpha", "min_clearance_robot_known_m")}
    out["collisions"] = s.get("collisions") or []
    out["min_alpha_s"] = float(t[np.nanargmin(log["alpha"])]) if len(t) else None
    geometry = run_geometry(result.scenario, log, result.fine_log)
    human_only = np.array([o.known_by == "human" for o in geometry.obstacles], bool)
    out["nearest_human_only"] = None
    if human_only.any() and len(geometry.times):
        d = geometry.distances[:, human_only].min(axis=1)
        k = int(np.argmin(d))
        out["nearest_human_only"] = {"time_s": float(geometry.times[k]), "clearance_m": float(d[k]),
                                     "alpha": float(np.interp(geometry.times[k], t, log["alpha"]))}
    toward = _toward(result.scenario, log, "robot")
    out["robot_toward_robot_known_s"], out["assisting_toward_robot_known_s"] = [], []
    if toward is not None:
        robot = np.einsum("ij,ij->i", np.column_stack([log[f"ur_F{a}"] for a in "xyz"]), toward)
        human = np.einsum("ij,ij->i", np.column_stack([log[f"uh_F{a}"] for a in "xyz"]), toward)
        out["robot_toward_robot_known_s"] = intervals(t, robot > ASSIST_N, step)
        out["assisting_toward_robot_known_s"] = intervals(t, (robot > ASSIST_N) & (human > ASSIST_N), step)
    return out


# --------------------------------------------------------------------------
# Running it
# --------------------------------------------------------------------------

def setup_record(setup: PaperSetup, trials: int, seed: int, population: Population, overrides: dict) -> dict:
    """What ``paper_setup.json`` holds: a resumed run must ask for the same."""
    return {"trials": trials, "seed": seed, "scenes": setup.scenes, "columns": list(setup.columns),
            "base": setup.base, "overrides": [[key, value] for key, value in overrides.items()],  # in order
            "population": {"name": population.name, "digest": population.digest()},
            "figures": [dc.asdict(f) for f in setup.figures]}


def _check_resume(path: Path, record: dict, resume: bool) -> None:
    if not path.exists():
        return
    if not resume:
        raise ValueError(f"{path} exists: pass --resume to finish that run, or choose another --out")
    old = json.loads(path.read_text())
    fresh = json.loads(json.dumps(record))  # as it was written (tuples as lists)
    changed = [k for k in fresh if old.get(k) != fresh[k]]
    if changed:
        raise ValueError(f"{path}: this folder holds a run with other {', '.join(changed)}; use another --out "
                         f"or the same --trials, --seed, --population and --set")


def run_figure(run: FigureRun, scenario: Scenario, folder: Path, resume: bool) -> dict:
    """One figure run (or, resumed, the timeline it left): its files, plots and timeline.json."""
    done = folder / "timeline.json"
    if resume and done.exists() and (folder / "scenario.yaml").exists() \
            and load_scenario(folder / "scenario.yaml", check_reach=False) == scenario:
        return json.loads(done.read_text())
    folder.mkdir(parents=True, exist_ok=True)
    save_scenario(scenario, folder / "scenario.yaml")
    result = simulate(scenario)
    write_run(result, folder)
    plot_run(result, folder)
    measured = {**dc.asdict(run), **timeline(result)}
    done.write_text(json.dumps(measured, indent=2, default=float) + "\n")
    return measured


def run_paper(out_dir, trials: int = 100, seed: int = 0, population=None, overrides: dict | None = None,
              workers: int | None = None, resume: bool = False, progress: bool = True,
              setup: PaperSetup = PAPER_SETUP) -> dict:
    """The paper's experiment (see the module doc); returns paper.json's content."""
    out = Path(out_dir)
    population = population if isinstance(population, Population) else load_population(population or setup.population)
    merged = then(setup.overrides, overrides)
    for key in ("controller.policy", "controller.safety_filter"):
        if key in merged:
            raise ValueError(f"--set {key}: each run's configuration sets it (the paper's literal controller); "
                             f"set one of its fields instead")
    scenarios = {run.name: figure_scenario(run, dict(setup.overrides), overrides) for run in setup.figures}  # bad input fails here
    apply_overrides(Scenario() if setup.base is None else load_scenario(setup.base, check_reach=False), merged)
    record = setup_record(setup, trials, seed, population, merged)
    out.mkdir(parents=True, exist_ok=True)
    _check_resume(out / "paper_setup.json", record, resume)
    (out / "paper_setup.json").write_text(json.dumps(record, indent=2) + "\n")
    figures = {}
    for run in tqdm(setup.figures, desc="figures", unit="run", disable=not progress, leave=True):
        figures[run.name] = run_figure(run, scenarios[run.name], out / run.name, resume)
    study_dir = out / "table_ii"
    table = run_study(trials, seed, list(setup.columns), study_dir, resume=resume, workers=workers,
                      progress=progress, overrides=merged, scenes=setup.scenes, population=population, base=setup.base)
    report = {"setup": record, "figures": figures, "claims": figure_claims(figures), "table_ii": table,
              "population_calibration": population.calibration}
    (out / "paper.json").write_text(json.dumps(report, indent=2, default=float) + "\n")
    (out / "paper.md").write_text(paper_markdown(report))
    return report


# --------------------------------------------------------------------------
# The report
# --------------------------------------------------------------------------

def _interval_text(spans) -> str:
    if not spans:
        return "none"
    total = sum(b - a for a, b in spans)
    text = ", ".join(f"{a:.2f}-{b:.2f} s" for a, b in spans[:4]) + (", ..." if len(spans) > 4 else "")
    return f"{text} ({total:.2f} s in {len(spans)} interval{'s' if len(spans) > 1 else ''})"


def _entered(t: dict, who: tuple) -> str:
    hits = [c for c in t["collisions"] if c["known_by"] in who]
    if not hits:
        return "not entered" + (f" (closest {100 * t['min_clearance_robot_known_m']:.1f} cm)"
                                if "robot" in who and t.get("min_clearance_robot_known_m") is not None else "")
    return "; ".join(f"entered {c['obstacle']} at {c['first_time_s']:.2f} s, {100 * c['max_penetration_m']:.1f} cm deep"
                     for c in hits)


def _outcome(t: dict) -> str:
    if t.get("error"):
        return f"{t['end_reason']}: {t['error']}"
    arrival = f", at the target at {t['time_to_target_s']:.2f} s" if t.get("reached_target") else ""
    return f"ended {t['end_reason']} after {t['simulated_s']:.2f} s{arrival}"


def _nearest(t: dict) -> str:
    near = t.get("nearest_human_only")
    return "no such obstacle" if near is None else \
        f"nearest at {near['time_s']:.2f} s ({100 * near['clearance_m']:.1f} cm)"


def _trust_there(t: dict) -> str:
    near = t.get("nearest_human_only")
    return ("–" if near is None else f"α = {near['alpha']:.2f} there; ") + \
        f"its minimum {t['min_alpha']:.2f} at {t['min_alpha_s']:.2f} s"


def _into_human_only(t: dict) -> str:
    return _entered(t, ("human",)) + "; " + _outcome(t)


def _into_robot_known(t: dict) -> str:
    return _entered(t, ("robot", "both")) + "; " + _outcome(t)


def _resisting(t: dict) -> str:
    return f"peak {t['peak_human_force_N']:.1f} N, {t['intervening_force_s']:.2f} s above 30 N"


def _safe_stop(t: dict) -> str:
    return _interval_text(t.get("safe_stop_intervals_s") or [])


def _assisting(t: dict) -> str:
    return (f"the robot toward it: {_interval_text(t.get('robot_toward_robot_known_s') or [])}; with the human "
            f"pushing that way too: {_interval_text(t.get('assisting_toward_robot_known_s') or [])}")


# The paper's words on its figures: (run, what the paper speaks of, the paper's value, the measured side).
FIGURE_CLAIMS = (
    ("fig3_trust_safe_stop", "the object nears the box only the human knows", "around 30 s", _nearest),
    ("fig3_trust_safe_stop", "trust there", "α ≈ 0.3", _trust_there),
    ("fig3_trust_safe_stop", "the collision with the box", "averted", _into_human_only),
    ("fig3_mpc_only", "the robot's plan takes the object into the box", "it collides", _into_human_only),
    ("fig3_mpc_only", "the human's resisting force", "higher than with trust", _resisting),
    ("fig3_trust_safe_stop", "the human's resisting force", "lower", _resisting),
    ("fig4_trust_safe_stop", "the safe stop", "from 8.5 s to 11.2 s", _safe_stop),
    ("fig4_trust_safe_stop", "the wall only the robot knows", "not entered; the task completed", _into_robot_known),
    ("fig4_trust", "the robot's assisting force toward the wall", "from 8.8 s to 11.9 s", _assisting),
    ("fig4_trust", "the wall only the robot knows", "entered", _into_robot_known),
)


def figure_claims(figures: dict) -> list:
    """Each of FIGURE_CLAIMS with its run's measured side."""
    return [{"run": run, "figure": figures[run]["figure"], "paper_says": words, "paper": value,
             "measured": measure(figures[run])} for run, words, value, measure in FIGURE_CLAIMS if run in figures]


def paper_markdown(report: dict) -> str:
    setup, table = report["setup"], report["table_ii"]
    lines = ["# The paper's experiment, as this project sets it up", "",
             "Every run under the paper's literal controller (`controller.safety_filter: none`, the arbiter's "
             "`paper` preset)" + (f", with {setup['overrides']}" if setup["overrides"] else "")
             + ". Measured numbers as they came out, beside the paper's.", "",
             "## Figures 3 and 4", "",
             "Each run on its scenario file's own seed; its plots in its folder. A force toward an obstacle "
             f"counts from {ASSIST_N:g} N.", "",
             "| figure | run | the paper says | paper | measured |", "| --- | --- | --- | --- | --- |"]
    lines += [f"| {c['figure']} | {c['run']} | {c['paper_says']} | {c['paper']} | {c['measured']} |"
              for c in report["claims"]]
    lines += ["", "| run | outcome | peak human force | above 30 N | safe stop | min α |",
              "| --- | --- | --- | --- | --- | --- |"]
    for name, t in report["figures"].items():
        lines.append(f"| {name} | {_outcome(t)} | {t['peak_human_force_N']:.1f} N | {t['intervening_force_s']:.2f} s"
                     f" | {t['safe_stop_s']:.2f} s | {t['min_alpha']:.2f} |")
    calibration = report.get("population_calibration") or {}
    fitted_on = calibration.get("calibration_seeds") or []
    fitted = (calibration.get("fitted_to") or {}).get("configuration")
    roles = {c: ("fitted by the population's calibration" if c == fitted else "predicted") for c in setup["columns"]
             if fitted in PAPER_TABLE_II}
    lines += ["", "## Table II", "",
              f"{setup['trials']} trials on the {setup['scenes']} scenes of seed {setup['seed']}, each person drawn "
              f"from the population {setup['population']['name']}"
              + (f" (fitted to the paper's {fitted} column on seeds {fitted_on})" if fitted else "") + "."]
    if setup["seed"] in fitted_on:
        lines += ["", f"**Seed {setup['seed']} is one the population was fitted on: its {fitted} column is no "
                      "test of the fit.** Use a fresh `--seed`."]
    lines += ["", "Success, peak force and time above 30 N are over the trials without an error; "
              "`table_ii/table.md` has the whole table, with success over every trial.", ""]
    lines += against_paper_markdown(table, roles) + paired_markdown(table) + failures_markdown(table)
    return "\n".join(lines) + "\n"
