"""What every human model is given, and what it reports.

A human is any System with an output port ``human_wrench`` (6): force in
world axes (N) and torque in the object's axes (N·m), referred to the
object's centre of mass (the paper's u^h), held over each period Ts. It may
have the input ports ``object_state`` (12), ``noise`` (6 standard normal
samples a period, from a ``RandomSource``) and ``u_star`` (6, the planner's
u*: only test fixtures read it), and an output port ``intent``
(:data:`INTENT_NAMES`); the diagram connects whichever it declares.

A human model is chosen by its config dataclass (``human.model`` in a
scenario): its ``name``, ``problems()`` (``(field, problem)`` pairs),
``make(task)``, which builds the system from a :class:`HumanTask`, and
``bracing_distance_m``, how close to an obstacle it sees the human braces
(0 for none: the run's stall diagnosis asks it).
"""

from __future__ import annotations

import dataclasses as dc

import numpy as np
from pydrake.common.containers import namedview

from cotransport.systems.model import ObstacleSet

INTENT_NAMES = ("leadership", "resolve", "resistance_s", "nearest_seen_obstacle_m", "route_changes", "effort_N")
HumanIntent = namedview("HumanIntent", INTENT_NAMES)
"""Named entries of the ``intent`` port: leadership lambda (0..1), resolve (1
while it keeps its own plan, 0 once it has yielded), resistance felt (s),
distance to the nearest obstacle it sees (m), how often it has planned
its route again after yielding, and the effort it adds while it disagrees (N)."""


@dc.dataclass(frozen=True)
class HumanTask:
    """The task as the human knows it, in SI units and the world frame W."""

    time_step_s: float  # Ts, s: the human's output is held over each period
    mass: float  # of the object, kg
    inertia_diagonal: tuple  # of the object about its centre of mass, kg·m²
    start: np.ndarray  # S_0 (12)
    goal_xyz: np.ndarray  # the human's goal for the centre of mass, m
    goal_rpy: np.ndarray  # the goal orientation, rad
    seen: ObstacleSet  # C_h, the obstacles the human knows
    half_size: np.ndarray  # the object's half side lengths in O, m
    force_limit: float  # U^h: |F_i| <= this, N
    torque_limit: float  # U^h: |tau_i| <= this, N·m
    p: float  # Assumption 1's share (only the oracle fixture uses it)
    meshcat: object = None  # the Meshcat of the run, or None (the live human needs one)
    # C_r and the workspace: what the robot knows (only an adversary reads it).
    robot_known: ObstacleSet | None = None
    # The load the person feels moving the object: the object alone (None:
    # ``mass``, no damper), or the body the UR5e's admittance renders (its
    # mass, kg, and damper, N·s/m): a person's internal model of what it carries.
    load_mass_kg: float | None = None
    load_damping_N_s_per_m: float = 0.0

    @property
    def load_mass(self) -> float:
        return self.mass if self.load_mass_kg is None else self.load_mass_kg

    @property
    def u_max(self) -> np.ndarray:
        """Half-widths of the box U^h, (6,)."""
        return np.array([self.force_limit] * 3 + [self.torque_limit] * 3)
