"""Randomized scenarios for studies, drawn from a seed and written as ordinary files.

``draw_scenarios(n, seed, out_dir)`` draws start, goal and obstacles, rejects
infeasible draws (start or goal in collision, within the planner's safety
margin of an obstacle, out of the workspace or out of the UR5e's reach, or
closer to an obstacle the human sees than its bracing distance, 7 cm: it would
push the object away from its own goal) counting each reason, and writes every accepted scenario as
``out_dir/trial_NNN.yaml``, so that any trial reruns alone with
``cotransport run --scenario out_dir/trial_NNN.yaml``.

The distribution (all uniform unless said):

* start and goal centres in the box x in [0.45, 0.65], y in [-0.55, 0.55],
  z in [0.30, 0.60] m (reachable by the UR5e at its default base), at least
  0.45 m apart, level (roll = pitch = 0), yaw within ±15°;
* 1 to 3 obstacles: boxes with probability 0.75, placed on the straight path
  between start and goal (at 30-70 % of the way, offset up to 0.1 m across
  it), sides 0.05-0.25 m; otherwise a wall panel (a thin box 0.02 m thick,
  0.6-1.2 m wide, 0.2-0.3 m high) across the path;
* who knows each obstacle: the human, the robot or both with probability 1/3 each.

Randomness comes from one ``numpy.random.Generator`` seeded by ``seed``; trial
i is the i-th accepted draw, so the set for a seed is fixed.
"""

from __future__ import annotations

import collections
import copy
from pathlib import Path

import numpy as np

from cotransport.diagrams.scenario import ObstacleConfig, PoseConfig, Scenario, ScenarioError, save_scenario, validate
from cotransport.diagrams.settings import half_size, obstacle_set
from cotransport.systems.obstacles import object_box_penetrations

KNOWER_PROBABILITIES = {"human": 1 / 3, "robot": 1 / 3, "both": 1 / 3}
BOX_PROBABILITY = 0.75
REGION_LOW = np.array([0.45, -0.55, 0.30])
REGION_HIGH = np.array([0.65, 0.55, 0.60])
MIN_DISTANCE_M = 0.45


def _draw_one(rng: np.random.Generator, base: Scenario, index: int) -> Scenario:
    scenario = copy.deepcopy(base)
    scenario.name = f"trial_{index:03d}"
    while True:
        start, goal = rng.uniform(REGION_LOW, REGION_HIGH), rng.uniform(REGION_LOW, REGION_HIGH)
        if np.linalg.norm(goal - start) >= MIN_DISTANCE_M:
            break
    scenario.start = PoseConfig(xyz=[float(v) for v in start], rpy_deg=[0.0, 0.0, float(rng.uniform(-15, 15))])
    scenario.target = PoseConfig(xyz=[float(v) for v in goal], rpy_deg=[0.0, 0.0, float(rng.uniform(-15, 15))])
    direction = (goal - start) / np.linalg.norm(goal - start)
    across = np.cross(direction, [0.0, 0.0, 1.0])
    if np.linalg.norm(across) < 1e-6:
        across = np.array([1.0, 0.0, 0.0])
    across /= np.linalg.norm(across)
    obstacles = []
    knowers = list(KNOWER_PROBABILITIES)
    for k in range(int(rng.integers(1, 4))):
        known_by = str(rng.choice(knowers, p=list(KNOWER_PROBABILITIES.values())))
        centre = start + rng.uniform(0.3, 0.7) * (goal - start) + rng.uniform(-0.1, 0.1) * across
        if rng.random() < BOX_PROBABILITY:
            size = rng.uniform(0.05, 0.25, size=3)
            obstacles.append(ObstacleConfig(name=f"box{k}", kind="box", known_by=known_by,
                                            center=[float(v) for v in centre], size=[float(v) for v in size]))
        else:
            width, height = rng.uniform(0.6, 1.2), rng.uniform(0.2, 0.3)
            # A panel across the path: its long side along `across` (axis-aligned boxes only,
            # so along whichever of x, y is closer to it).
            size = [width, 0.02, height] if abs(across[0]) >= abs(across[1]) else [0.02, width, height]
            obstacles.append(ObstacleConfig(name=f"wall{k}", kind="box", known_by=known_by,
                                            center=[float(v) for v in centre], size=[float(v) for v in size]))
    scenario.obstacles = obstacles
    return scenario


def draw_scenarios(n: int, seed: int, out_dir=None, base: Scenario | None = None,
                   max_draws: int | None = None):
    """Draw n feasible scenarios. Returns (scenarios, rejections by reason, paths)."""
    base = base or Scenario()
    rng = np.random.default_rng(seed)
    accepted, rejected, paths = [], collections.Counter(), []
    draws = 0
    max_draws = max_draws or 50 * n
    while len(accepted) < n:
        draws += 1
        if draws > max_draws:
            raise RuntimeError(f"only {len(accepted)} of {n} feasible scenarios in {max_draws} draws: {dict(rejected)}")
        candidate = _draw_one(rng, base, len(accepted))
        candidate.simulation.seed = int(rng.integers(0, 2**31 - 1))
        try:
            validate(candidate, filename=candidate.name)
        except ScenarioError as e:
            rejected[_reason(e)] += 1
            continue
        crowded = _within_bracing(candidate)
        if crowded:
            rejected[f"{crowded} within the human's bracing distance of an obstacle it sees"] += 1
            continue
        accepted.append(candidate)
        if out_dir is not None:
            path = Path(out_dir) / f"{candidate.name}.yaml"
            path.parent.mkdir(parents=True, exist_ok=True)
            save_scenario(candidate, path)
            paths.append(path)
    return accepted, dict(rejected), paths


def _within_bracing(scenario: Scenario) -> str | None:
    """'start' or 'target' if the object there is closer to an obstacle the
    human sees than its bracing distance (it would push the object away from
    its own goal), else None."""
    half = half_size(scenario)
    seen = obstacle_set(scenario).known_to("human").all
    bracing = scenario.human.model.bracing_distance_m
    for name in ("start", "target"):
        S = getattr(scenario, f"{name}_state")[None, :]
        if any(-object_box_penetrations(S, half, o)[0] < bracing for o in seen):
            return name
    return None


def _reason(error: ScenarioError) -> str:
    if "inside obstacle" in error.problem:
        return f"{error.field.split('.')[0]} in collision"
    if "closer than controller.mpc.safety_margin_m" in error.problem:
        return f"{error.field.split('.')[0]} within the safety margin of an obstacle"
    if "workspace" in error.problem:
        return f"{error.field.split('.')[0]} out of the workspace"
    if "cannot hold" in error.problem:
        return f"{error.field.split('.')[0]} out of the arm's reach"
    return error.field
