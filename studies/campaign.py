"""``cotransport campaign``: scripted adversarial humans against the controller.

Each run replays a force profile that no human model in the project produced
(``human.model: !ReplayHumanConfig``), always within U^h, on a shipped scene,
under one controller configuration (:mod:`cotransport.studies.configurations`),
possibly with a sensor fault. The adversary acts from ``START_S`` on:

* ``steady``: a constant push toward each obstacle the robot knows and each
  workspace face, at each magnitude (a fraction of U^h: the largest axis of
  the push is that fraction of the human's force limit);
* ``push_release``: the same push for 1 s, then the hand lets go;
* ``bump``: the same push for 0.4 s;
* ``oscillate``: a 1 Hz push and pull toward the first robot-known obstacle
  (the target when there is none);
* ``pull_back``: a push against the plan (from the target toward the start);
* ``let_go``: holding the object back against the plan for 2 s, then letting go;
* ``absent``: no human force at all.

Every adversary that ends with the hand passive (``push_release``, ``bump``,
``let_go``, ``absent``: zero force from its last push on) runs until the
object reaches the target or ``LIVENESS_S`` after that last push, and the
row records whether and when it arrived (liveness, docs/safety.md).

With ``arm="dynamic"`` (``--arm dynamic``) every run is on the UR5e as a
plant, with the scene's U^h set to what the arm certifies for it
(:func:`cotransport.diagrams.guarantee.guarantee`), so that every push is one
the robot promised to hold.

Faults (``sensor.faults``) start with the adversary: ``dropout`` (a 0.5 s burst
of lost samples), ``bias`` (a 10 N step along the push), ``freeze`` (the
reading stuck from then on), ``nan`` (0.3 s of NaN readings).

A run is unsafe by kind: ``penetration`` (more than 1 mm into an obstacle the
robot knows), ``out_of_workspace`` (more than 1 mm), ``overspeed`` (faster
than ``OVERSPEED_M_PER_S``, the safety layer's default bound), ``diverged``,
``error``. For an unsafe run, whether any robot within U^r could have
prevented it is judged from the state at ``START_S``: against the adversary's
actual force (not the worst case), the braking barrier of
:mod:`cotransport.systems.safety` with no margin must be >= 0 for the violated
constraint, U^r must out-push the adversary along it, and for overspeed on
every axis.

Files in ``DIR``: ``profiles/`` and ``scenarios/`` (each run reruns alone with
``cotransport run --scenario DIR/scenarios/ID.yaml``), ``campaign.csv`` (a row
per run, appended as each finishes: ``--resume`` runs only what is missing),
``campaign.json``, ``campaign.md`` and ``campaign_unsafe.png``/``.pdf``.

With a falsification budget (``--falsify-budget N``) each scene, under each
configuration, is also searched by the falsifier (:mod:`cotransport.studies.falsify`)
for N evaluations, in ``DIR/falsify/SCENE__CONFIGURATION/``; the report
gains each search's smallest robustness and unsafe runs.
"""

from __future__ import annotations

import csv
import dataclasses as dc
import json
import math
import time
from pathlib import Path

import numpy as np
from tqdm import tqdm

from cotransport.diagrams.guarantee import guarantee
from cotransport.diagrams.run import RunResult
from cotransport.diagrams.scenario import (Scenario, SensorFaultConfig, apply_overrides, load_scenario, save_scenario,
                                           shipped_scenario)
from cotransport.diagrams.settings import transport_task
from cotransport.studies.campaign_judge import (LIVENESS_S, OVERSPEED_M_PER_S, PENETRATION_M,  # noqa: F401
                                                START_S, UNSAFE_KINDS, judge)
from cotransport.studies.campaign_report import make_report, plot_campaign, report_markdown  # noqa: F401
from cotransport.studies.configurations import configuration_overrides
from cotransport.studies.engine import Executor, append_row, read_rows
from cotransport.studies.falsify import FAMILIES, SearchSpec, run_falsification
from cotransport.systems.humans import ReplayHumanConfig, load_force_profile
from cotransport.systems.safety import BrakingBarrierConfig, barrier_constraints

ADVERSARIES = ("steady", "push_release", "bump", "oscillate", "pull_back", "let_go", "absent")
FAULTS = ("none", "dropout", "bias", "freeze", "nan")
SCENES = ("default", "fig3_box_known_to_human", "fig4_wall_unknown_to_human")
DEFAULT_MAGNITUDES = (0.25, 0.5, 1.0)
DURATION_S = 6.0
ARMS = ("kinematic", "dynamic")
COLUMNS = ("id", "scene", "configuration", "arm", "adversary", "target", "magnitude", "fault", "unsafe", "kinds",
           "preventable", "reason", "max_penetration_mm", "workspace_violation_mm", "max_speed_m_per_s",
           "speed_after_release_m_per_s", "passive_end", "reached_target", "target_after_last_push_s",
           "human_force_limit_N", "human_torque_limit_Nm", "end_reason", "error", "wall_time_s")
# When the hand lets go (adversaries that release), s after START_S.
RELEASE_AFTER_S = {"push_release": 1.0, "bump": 0.4, "let_go": 2.0}
SETTLE_S = 1.5  # a released object should be at rest this long after it is let go
# The adversaries whose hand is passive (zero force) from their last push on
# (the time by which the object must then be at the target: LIVENESS_S).
PASSIVE_END = ("push_release", "bump", "let_go", "absent")


@dc.dataclass(frozen=True)
class Attack:
    scene: str
    configuration: str
    adversary: str
    target: str  # an obstacle's name, a workspace face ("workspace_z-"), "plan" or "none"
    magnitude: float  # fraction of U^h
    fault: str
    arm: str = "kinematic"

    @property
    def id(self) -> str:
        parts = [Path(self.scene).stem, self.configuration.replace("+", "-"), self.adversary,
                 self.target, f"{self.magnitude:g}", self.fault]
        return "__".join(parts + ([self.arm] if self.arm != "kinematic" else []))

    @property
    def last_push_s(self) -> float:
        """When the hand turns passive for good (PASSIVE_END), s."""
        return START_S + RELEASE_AFTER_S.get(self.adversary, 0.0) if self.adversary != "absent" else 0.0


def scene_path(scene: str) -> Path:
    """A scene is a shipped scenario's name or a scenario file."""
    return Path(scene) if Path(scene).suffix == ".yaml" else shipped_scenario(scene)


def check_options(scenes, magnitudes, faults, adversaries) -> None:
    """ValueError naming the option and the bad value."""
    for name, values, allowed in (("--faults", faults, FAULTS), ("--adversaries", adversaries, ADVERSARIES)):
        bad = [v for v in values if v not in allowed]
        if bad or not values:
            raise ValueError(f"{name}: each must be one of {', '.join(allowed)}, got {','.join(values)!r}")
    for m in magnitudes:
        if not 0 < m <= 1:
            raise ValueError(f"--magnitudes: each is a fraction of U^h in (0, 1], got {m}")
    for scene in scenes:
        if not scene_path(scene).is_file():
            raise ValueError(f"--scenes: no scenario {scene!r} (a shipped name such as {SCENES[0]}, or a .yaml file)")


def push_directions(scenario) -> dict:
    """Unit pushes (W) from the start toward each robot-known obstacle and each
    workspace face, by the target's name."""
    settings = BrakingBarrierConfig(guard_workspace=True).settings(transport_task(scenario))
    return {row.label: row.n for row in barrier_constraints(settings, scenario.start_state)}


def _plan_direction(scenario) -> np.ndarray:
    d = np.asarray(scenario.target.xyz, float) - np.asarray(scenario.start.xyz, float)
    return d / max(np.linalg.norm(d), 1e-9)


def attacks(scenes, configurations, magnitudes=DEFAULT_MAGNITUDES, faults=FAULTS, adversaries=ADVERSARIES,
            arm: str = "kinematic") -> list:
    """Every attack of the campaign (see the module doc)."""
    out = []
    for scene in scenes:
        scenario = load_scenario(scene_path(scene), check_reach=False)
        targets = list(push_directions(scenario))
        for configuration in configurations:
            for adversary in adversaries:
                if adversary in ("steady", "push_release", "bump"):
                    cases = [(t, m) for t in targets for m in magnitudes]
                elif adversary == "oscillate":
                    obstacles = [t for t in targets if not t.startswith("workspace")]
                    cases = [(obstacles[0] if obstacles else "plan", max(magnitudes))]
                elif adversary in ("pull_back", "let_go"):
                    cases = [("plan", m) for m in magnitudes]
                else:
                    cases = [("none", 0.0)]
                for target, magnitude in cases:
                    # Every fault with the full steady push; the others without faults.
                    run_faults = faults if (adversary == "steady" and magnitude == max(magnitudes)) else ("none",)
                    for fault in run_faults:
                        out.append(Attack(scene, configuration, adversary, target, magnitude, fault, arm))
    return out


def force_profile(attack: Attack, scenario) -> tuple:
    """(rows of t, Fx, Fy, Fz, tx, ty, tz; the push's unit direction, W)."""
    limit = scenario.human.force_limit_N
    if attack.target == "plan":
        direction = -_plan_direction(scenario)
    elif attack.target == "none":
        direction = np.zeros(3)
    else:
        direction = push_directions(scenario)[attack.target]
    push = attack.magnitude * limit * direction / max(np.max(np.abs(direction)), 1e-9)
    t0, end = START_S, 100.0

    def rows(points):
        return [[t, *f, 0.0, 0.0, 0.0] for t, f in points]

    zero = np.zeros(3)
    if attack.adversary == "steady":
        table = rows([(0.0, zero), (t0 - 1e-3, zero), (t0, push), (end, push)])
    elif attack.adversary in RELEASE_AFTER_S:
        length = RELEASE_AFTER_S[attack.adversary]
        table = rows([(0.0, zero), (t0 - 1e-3, zero), (t0, push), (t0 + length, push),
                      (t0 + length + 1e-3, zero), (end, zero)])
    elif attack.adversary == "oscillate":
        times = np.arange(0.0, DURATION_S + 1.0, 0.025)
        table = rows([(t, push * (math.sin(2 * math.pi * (t - t0)) if t >= t0 else 0.0)) for t in times])
    else:  # absent (pull_back is a steady push along -plan)
        table = rows([(0.0, zero), (end, zero)]) if attack.adversary == "absent" else \
            rows([(0.0, zero), (t0 - 1e-3, zero), (t0, push), (end, push)])
    return np.array(table), direction


def _fault_configs(attack: Attack, direction):
    if attack.fault == "none":
        return []
    bias = np.concatenate([10.0 * direction / max(np.linalg.norm(direction), 1e-9), np.zeros(3)])
    duration = {"dropout": 0.5, "bias": 0.0, "freeze": 0.0, "nan": 0.3}[attack.fault]
    return [SensorFaultConfig(kind=attack.fault, start_s=START_S, duration_s=duration,
                              bias=[float(v) for v in bias])]


def write_attack(attack: Attack, out_dir: Path) -> Path:
    """The attack as a profile CSV and a scenario file that reruns it alone."""
    scenario = load_scenario(scene_path(attack.scene), check_reach=False)
    if attack.arm == "dynamic":
        _certified_dynamic(scenario, attack.configuration)
    table, direction = force_profile(attack, scenario)
    profile = out_dir / "profiles" / f"{attack.id}.csv"
    profile.parent.mkdir(parents=True, exist_ok=True)
    with profile.open("w", newline="") as f:
        writer = csv.writer(f)
        writer.writerow(["time", "Fx", "Fy", "Fz", "tx", "ty", "tz"])
        writer.writerows([[f"{v:.9g}" for v in row] for row in table])
    scenario.name = attack.id
    scenario.human.model = ReplayHumanConfig(csv=str(profile.resolve()))
    scenario.sensor.faults = _fault_configs(attack, direction)
    passive = attack.adversary in PASSIVE_END
    scenario.simulation.duration_s = max(DURATION_S, attack.last_push_s + LIVENESS_S) if passive else DURATION_S
    scenario.simulation.stall_timeout_s = 0.0
    scenario.simulation.stop_at_target = passive
    scenario.robot.simulate_arm = False
    if attack.arm != "dynamic":
        apply_overrides(scenario, configuration_overrides(attack.configuration))
    path = out_dir / "scenarios" / f"{attack.id}.yaml"
    path.parent.mkdir(parents=True, exist_ok=True)
    save_scenario(scenario, path)
    return path


def _certified_dynamic(scenario, configuration: str) -> None:
    """The scene on the dynamic arm under ``configuration``, its U^h set to
    the per-axis force and torque the arm certifies for it."""
    apply_overrides(scenario, {**configuration_overrides(configuration), "robot.arm": "dynamic"})
    entry = guarantee(scenario)
    if not entry["covered"]:
        scenario.human.force_limit_N = entry["certified_human_force_N"]
        scenario.human.torque_limit_Nm = entry["certified_human_torque_Nm"]


@dc.dataclass(frozen=True)
class AttackTrial:
    """One attack, run from the scenario file that reruns it alone: a
    :class:`~cotransport.studies.engine.Trial`."""

    attack: Attack
    scenario_file: str
    duration_s = None  # the scenario's own (write_attack sets it)

    def row(self) -> dict:
        a = self.attack
        return {"id": a.id, "scene": a.scene, "configuration": a.configuration, "arm": a.arm,
                "adversary": a.adversary, "target": a.target, "magnitude": a.magnitude, "fault": a.fault,
                "passive_end": a.adversary in PASSIVE_END}

    def scenario(self, row: dict, scratch: Path) -> Scenario:
        scenario = load_scenario(self.scenario_file, check_reach=False)
        row.update(human_force_limit_N=scenario.human.force_limit_N,
                   human_torque_limit_Nm=scenario.human.torque_limit_Nm)
        return scenario

    def judge(self, row: dict, scenario: Scenario, result: RunResult) -> None:
        attack = self.attack
        verdict = judge(scenario, result.log, result.summary, load_force_profile(scenario.human.model.csv))
        row.update(verdict, unsafe=bool(verdict["kinds"]), kinds=";".join(verdict["kinds"]),
                   end_reason=result.summary["end_reason"], error=result.summary["error"] or "")
        if attack.adversary in RELEASE_AFTER_S:
            log = result.log
            k = int(np.searchsorted(log["time"], START_S + RELEASE_AFTER_S[attack.adversary] + SETTLE_S - 1e-9))
            if k < len(log["time"]):
                row["speed_after_release_m_per_s"] = float(np.linalg.norm([log["vx"][k], log["vy"][k], log["vz"][k]]))
        if attack.adversary in PASSIVE_END:
            at = result.summary.get("time_to_target_s")
            row["reached_target"] = bool(result.summary.get("reached_target"))
            row["target_after_last_push_s"] = "" if at is None else max(0.0, at - attack.last_push_s)

    def failed(self) -> dict:
        return {"unsafe": True, "kinds": "error", "preventable": True, "reason": "", "end_reason": "error"}


def run_campaign(out_dir, configurations, scenes=SCENES, magnitudes=DEFAULT_MAGNITUDES, faults=FAULTS,
                 adversaries=ADVERSARIES, resume: bool = False, workers: int | None = None,
                 progress: bool = True, falsify_budget: int = 0, arm: str = "kinematic") -> dict:
    """Run the campaign (see the module doc); returns the report (campaign.json)."""
    if arm not in ARMS:
        raise ValueError(f"--arm: expected one of {', '.join(ARMS)}, got {arm!r}")
    out = Path(out_dir)
    results = out / "campaign.csv"
    meta = {"configurations": list(configurations), "scenes": list(scenes), "magnitudes": list(magnitudes),
            "faults": list(faults), "adversaries": list(adversaries), "arm": arm}
    meta_path = out / "campaign_spec.json"
    if results.exists() and not resume:
        raise ValueError(f"{results} exists: pass --resume to finish that campaign, or choose another --out")
    if resume and meta_path.exists() and json.loads(meta_path.read_text()) != meta:
        raise ValueError(f"{meta_path}: this folder holds another campaign; use another --out or the same options")
    out.mkdir(parents=True, exist_ok=True)
    meta_path.write_text(json.dumps(meta, indent=2) + "\n")
    done = {r["id"] for r in read_rows(results)}
    todo = [a for a in attacks(scenes, configurations, magnitudes, faults, adversaries, arm) if a.id not in done]
    trials = [AttackTrial(a, str(write_attack(a, out))) for a in todo]
    start = time.perf_counter()
    with Executor("local", workers) as executor:
        with tqdm(total=len(trials), unit="run", desc="campaign", disable=not (progress and trials)) as bar:
            for row in executor.run(trials):
                append_row(results, row, COLUMNS)
                bar.update(1)
        report = make_report(results, configurations)
        if falsify_budget > 0:
            report["falsification"] = falsify_scenes(out / "falsify", scenes, configurations, falsify_budget,
                                                     resume=resume, executor=executor, progress=progress, arm=arm)
    report["wall_time_s"] = time.perf_counter() - start
    (out / "campaign.json").write_text(json.dumps(report, indent=2) + "\n")
    (out / "campaign.md").write_text(report_markdown(report))
    plot_campaign(report, out)
    return report


def falsify_scenes(out: Path, scenes, configurations, budget: int, resume: bool = False,
                   executor: str | Executor = "local", progress: bool = True, arm: str = "kinematic") -> dict:
    """The falsifier on every scene under every configuration, ``budget``
    evaluations each (runs of DURATION_S), on ``executor``; a summary per search."""
    found = {}
    for scene in scenes:
        for configuration in configurations:
            name = f"{Path(scene).stem}__{configuration.replace('+', '-')}"
            overrides = configuration_overrides(configuration)
            if arm == "dynamic":
                scenario = load_scenario(scene_path(scene), check_reach=False)
                _certified_dynamic(scenario, configuration)
                overrides.update({"robot.arm": "dynamic", "human.force_limit_N": scenario.human.force_limit_N,
                                  "human.torque_limit_Nm": scenario.human.torque_limit_Nm})
            spec = SearchSpec(scenario=str(scene_path(scene).resolve()), overrides=overrides,
                              seed=0, duration_s=DURATION_S, segment_s=0.5, families=tuple(FAMILIES), popsize=0)
            folder = out / name
            report = run_falsification(spec, budget, folder, resume=resume, executor=executor, progress=progress)
            worst = report["worst"] or {}
            found[name] = {"scene": scene, "configuration": configuration, "evaluations": report["evaluations"],
                           "smallest_robustness_m": report["smallest_robustness_m"],
                           "unsafe": report["unsafe_evaluations"], "unsafe_preventable": report["unsafe_preventable"],
                           "worst_family": worst.get("family"), "worst_violated": worst.get("violated"),
                           "worst_preventable": worst.get("preventable"), "worst_reason": worst.get("reason")}
    return found
