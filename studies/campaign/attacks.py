"""The campaign's attacks (:mod:`cotransport.studies.campaign`): who pushes
where, how hard and with which sensor fault, each written as a force profile
and a scenario file that reruns it alone.
"""

from __future__ import annotations

import csv
import dataclasses as dc
import math
from pathlib import Path

import numpy as np

from cotransport.diagrams.guarantee import guarantee
from cotransport.diagrams.scenario import (SensorFaultConfig, apply_overrides, load_scenario, save_scenario,
                                           shipped_scenario)
from cotransport.diagrams.settings import transport_task
from cotransport.studies.configurations import configuration_overrides
from cotransport.studies.judge import LIVENESS_S, START_S
from cotransport.systems.humans import ReplayHumanConfig
from cotransport.systems.safety import BrakingBarrierConfig, barrier_constraints

ADVERSARIES = ("steady", "push_release", "bump", "oscillate", "pull_back", "let_go", "absent")
FAULTS = ("none", "dropout", "bias", "freeze", "nan")
SCENES = ("default", "fig3_box_known_to_human", "fig4_wall_unknown_to_human")
DEFAULT_MAGNITUDES = (0.25, 0.5, 1.0)
DURATION_S = 6.0
ARMS = ("kinematic", "dynamic")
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
        certified_dynamic(scenario, attack.configuration)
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


def certified_dynamic(scenario, configuration: str) -> None:
    """The scene on the dynamic arm under ``configuration``, its U^h set to
    the per-axis force and torque the arm certifies for it."""
    apply_overrides(scenario, {**configuration_overrides(configuration), "robot.arm": "dynamic"})
    entry = guarantee(scenario)
    if not entry["covered"]:
        scenario.human.force_limit_N = entry["certified_human_force_N"]
        scenario.human.torque_limit_Nm = entry["certified_human_torque_Nm"]
