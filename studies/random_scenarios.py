"""Randomized scenarios for studies, drawn from a seed and written as ordinary files.

``draw_scenarios(n, seed, out_dir, scenes="default" | "paper")`` draws start,
goal and obstacles, rejects infeasible draws (start or goal in collision,
within the planner's safety margin of an obstacle, out of the workspace or
out of the UR5e's reach, or closer to an obstacle the human sees than its
bracing distance, 7 cm: it would push the object away from its own goal)
counting each reason, and writes every accepted scenario as
``out_dir/trial_NNN.yaml``, so that any trial reruns alone with
``cotransport run --scenario out_dir/trial_NNN.yaml``.

Both distributions draw the start and goal centres uniformly in the box x in
[0.45, 0.65], y in [-0.55, 0.55], z in [0.30, 0.60] m (reachable by the UR5e
at its default base), at least 0.45 m apart, level, yaw within ±15°, and
take every other field from the base scenario (the controller's defaults are
the paper's Table I). The obstacles:

* ``default``: 1 to 3, boxes with probability 0.75, placed on the straight
  path between start and goal (at 30-70 % of the way, offset up to 0.1 m
  across it), sides 0.05-0.25 m; otherwise a wall panel (a thin box 0.02 m
  thick, 0.6-1.2 m wide, 0.2-0.3 m high) across the path; each known by the
  human, the robot or both with probability 1/3.
* ``paper`` (:class:`PaperScenes`), the set-up of the paper's Table II: two
  obstacles between the agents and the target, the first at 30-45 % of the
  straight path, the second at 55-70 %, each offset up to 5 cm across it
  and 3 cm in height; each is a box like Fig. 3's (0.15-0.30 m across the
  path, 0.05-0.15 m along it, 0.15-0.25 m high) or, with probability
  ``panel_probability`` (0.25), a wall panel like Fig. 4's (0.6-1.2 m across, 2 cm
  thick, 0.2-0.3 m high); each is known only by the human with probability
  ``human_only_probability`` (Fig. 3's box), otherwise by the robot only
  (Fig. 4's wall) or by both (Fig. 3's wall), half and half.

Randomness comes from one ``numpy.random.Generator`` seeded by ``seed``; trial
i is the i-th accepted draw, so the set for a seed is fixed. Each accepted
trial also draws its ``simulation.seed``.
"""

from __future__ import annotations

import collections
import copy
import dataclasses as dc
from pathlib import Path

import numpy as np

from cotransport.diagrams.scenario import ObstacleConfig, PoseConfig, Scenario, ScenarioError, save_scenario, validate
from cotransport.diagrams.settings import half_size, obstacle_set
from cotransport.studies.population import apply_human, draw_human
from cotransport.systems.model import object_box_penetrations

KNOWER_PROBABILITIES = {"human": 1 / 3, "robot": 1 / 3, "both": 1 / 3}
BOX_PROBABILITY = 0.75
REGION_LOW = np.array([0.45, -0.55, 0.30])
REGION_HIGH = np.array([0.65, 0.55, 0.60])
MIN_DISTANCE_M = 0.45


def _across_path(start, goal):
    """The unit vector across the straight path, horizontal."""
    direction = (goal - start) / np.linalg.norm(goal - start)
    across = np.cross(direction, [0.0, 0.0, 1.0])
    if np.linalg.norm(across) < 1e-6:
        across = np.array([1.0, 0.0, 0.0])
    return across / np.linalg.norm(across)


def _start_and_goal(rng: np.random.Generator, scenario: Scenario):
    while True:
        start, goal = rng.uniform(REGION_LOW, REGION_HIGH), rng.uniform(REGION_LOW, REGION_HIGH)
        if np.linalg.norm(goal - start) >= MIN_DISTANCE_M:
            break
    scenario.start = PoseConfig(xyz=[float(v) for v in start], rpy_deg=[0.0, 0.0, float(rng.uniform(-15, 15))])
    scenario.target = PoseConfig(xyz=[float(v) for v in goal], rpy_deg=[0.0, 0.0, float(rng.uniform(-15, 15))])
    return start, goal


def _draw_one(rng: np.random.Generator, base: Scenario, index: int) -> Scenario:
    scenario = copy.deepcopy(base)
    scenario.name = f"trial_{index:03d}"
    start, goal = _start_and_goal(rng, scenario)
    across = _across_path(start, goal)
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


@dc.dataclass(frozen=True)
class PaperScenes:
    """The ``paper`` scene distribution's parameters (see the module doc);
    a sweep may vary them (``scenes.human_only_probability``)."""

    # Probability that an obstacle is known only by the human.
    human_only_probability: float = 0.5
    # Probability that an obstacle is a wall panel rather than a box.
    panel_probability: float = 0.25

    def problems(self):
        for key in ("human_only_probability", "panel_probability"):
            if not 0 <= getattr(self, key) <= 1:
                yield key, f"must be in [0, 1], got {getattr(self, key)}"


SCENES = ("default", "paper")


def _draw_paper(rng: np.random.Generator, base: Scenario, index: int, options: PaperScenes) -> Scenario:
    scenario = copy.deepcopy(base)
    scenario.name = f"trial_{index:03d}"
    start, goal = _start_and_goal(rng, scenario)
    across = _across_path(start, goal)
    across_is_x = abs(across[0]) >= abs(across[1])
    obstacles = []
    for k, (low, high) in enumerate(((0.30, 0.45), (0.55, 0.70))):
        centre = start + rng.uniform(low, high) * (goal - start) + rng.uniform(-0.05, 0.05) * across
        centre[2] += rng.uniform(-0.03, 0.03)
        # A fixed number of draws per obstacle, whatever the options: scenes drawn
        # with other options differ only where the options decide.
        u_human, u_robot, u_panel = rng.random(3)
        box = rng.uniform([0.15, 0.05, 0.15], [0.30, 0.15, 0.25])
        panel = [rng.uniform(0.6, 1.2), 0.02, rng.uniform(0.2, 0.3)]
        known_by = "human" if u_human < options.human_only_probability else ("robot" if u_robot < 0.5 else "both")
        is_panel = u_panel < options.panel_probability
        name, (wide, deep, high_m) = (f"wall{k}", panel) if is_panel else (f"box{k}", box)
        size = [wide, deep, high_m] if across_is_x else [deep, wide, high_m]
        obstacles.append(ObstacleConfig(name=name, kind="box", known_by=known_by,
                                        center=[float(v) for v in centre], size=[float(v) for v in size]))
    scenario.obstacles = obstacles
    return scenario


def scene_options(scenes: str, options: dict | None):
    """The options of a scene distribution from a dict of its fields; ValueError naming a bad one."""
    if scenes not in SCENES:
        raise ValueError(f"--scenes: must be one of {', '.join(SCENES)}, got {scenes!r}")
    options = dict(options or {})
    if scenes == "default":
        if options:
            raise ValueError(f"scenes.{next(iter(options))}: the default scenes have no options "
                             f"(the paper's have {', '.join(f.name for f in dc.fields(PaperScenes))})")
        return None
    known = {f.name for f in dc.fields(PaperScenes)}
    for key in options:
        if key not in known:
            raise ValueError(f"scenes.{key}: unknown option of the paper's scenes (known: {', '.join(sorted(known))})")
    paper = PaperScenes(**{k: float(v) for k, v in options.items()})
    for key, problem in paper.problems():
        raise ValueError(f"scenes.{key}: {problem}")
    return paper


def draw_scenarios(n: int, seed: int, out_dir=None, base: Scenario | None = None,
                   max_draws: int | None = None, scenes: str = "default", options: dict | None = None,
                   population=None):
    """Draw n feasible scenarios from the distribution ``scenes`` (with
    ``options``, fields of :class:`PaperScenes`) and, with a ``population``
    (:class:`cotransport.studies.population.Population`), each trial's human
    from it (with the trial's ``simulation.seed``; after the scene is
    accepted, so that the scenes do not depend on the population). Returns
    (scenarios, rejections by reason, paths)."""
    paper = scene_options(scenes, options)
    base = base or Scenario()
    rng = np.random.default_rng(seed)
    accepted, rejected, paths = [], collections.Counter(), []
    draws = 0
    max_draws = max_draws or 50 * n
    while len(accepted) < n:
        draws += 1
        if draws > max_draws:
            raise RuntimeError(f"only {len(accepted)} of {n} feasible scenarios in {max_draws} draws: {dict(rejected)}")
        candidate = _draw_one(rng, base, len(accepted)) if paper is None else \
            _draw_paper(rng, base, len(accepted), paper)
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
        if population is not None:
            apply_human(candidate, draw_human(population, candidate.simulation.seed))
        accepted.append(candidate)
        if out_dir is not None:
            path = Path(out_dir) / f"{candidate.name}.yaml"
            path.parent.mkdir(parents=True, exist_ok=True)
            save_scenario(candidate, path)
            paths.append(path)
    return accepted, dict(rejected), paths


class DrawnScenes:
    """Each seed's scenes drawn once, without their humans: a study of n
    trials has the first n (the studies of a calibration or a sweep share them)."""

    def __init__(self):
        self._drawn = {}  # (seed, scenes, options) -> the scenes drawn so far

    def first(self, trials: int, seed: int, scenes: str, options: dict | None = None) -> list:
        key = (seed, scenes, tuple(sorted((options or {}).items())))
        have = self._drawn.get(key, [])
        if len(have) < trials:
            have, _, _ = draw_scenarios(trials, seed, scenes=scenes, options=options)
            self._drawn[key] = have
        return have[:trials]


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
