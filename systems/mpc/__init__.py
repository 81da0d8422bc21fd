"""The robot's MPC planner, problem (2) of the paper, and its LeafSystem
:class:`MpcPlanner` (the diagram's ``mpc``).

Ports (``system.py``): in ``object_state`` (12, S held at the ticks; position
in W, m; Z-Y-X roll-pitch-yaw, rad; velocity and angular velocity in O) and
``inferred_obstacle_points`` (abstract (k, 3), W, m); out ``u_star`` (6, the
whole wrench u* on the object: force in W, N, torque in O, N·m), ``u_hat_h``
(6, p u*, equation (4)), ``u_star_r`` (6, (1 - p) u*, equation (3)),
``planned_trajectory`` (abstract (N+1, 12)) and ``diagnostics``
(7, :class:`MpcDiagnostics`). Updated every Ts.

The problem, its additions to the paper (terminal cost, speed, rate and tilt
limits, waypoints), the three planners (:class:`FastMpc`, :class:`SparseMpc`,
:class:`ReferencePlanner`), the condensing, the screening, the compiled
kernels and the measured speed against its peers: ``docs/mpc.md``.
Assumes the obstacles the robot knows are static boxes and walls.
"""

from cotransport.systems.mpc.fast import FastMpc, FastMpcConfig
from cotransport.systems.mpc.reference import ReferencePlanner, ReferencePlannerConfig
from cotransport.systems.mpc.settings import (MpcConfig, MpcSettings, Plan, Planner, lqr_terminal_cost, plan_cost,
                                              plan_overlap, plan_violation)
from cotransport.systems.mpc.sparse import SparseMpc, SparseMpcConfig
from cotransport.systems.mpc.system import DIAGNOSTIC_NAMES, MpcDiagnostics, MpcMemory, MpcPlanner
from cotransport.systems.mpc.terms import braking_input

__all__ = ["DIAGNOSTIC_NAMES", "FastMpc", "FastMpcConfig", "MpcConfig", "MpcDiagnostics", "MpcMemory", "MpcPlanner",
           "MpcSettings", "Plan", "Planner", "ReferencePlanner", "ReferencePlannerConfig", "SparseMpc",
           "SparseMpcConfig", "braking_input", "lqr_terminal_cost", "plan_cost", "plan_overlap", "plan_violation"]
