"""The robot's MPC planner, problem (2) of the paper, and its LeafSystem.

Problem (2), at time t with horizon N::

    min  sum_{k=1..N} (S_k - S_tar)' Qs (S_k - S_tar) + u_{k-1}' Q_i u_{k-1}  +  I_O
    s.t. S_k = f(S_{k-1}, u_{k-1}),  S_0 = S_t            (object_dynamics.discrete_step)
         every sample point of the object at S_k is at least `safety_margin_m`
         outside every obstacle the robot knows (C_r) and inside the workspace X
         u_k in U^r (+) U^h  (a box: the robot's and the human's limits added)

Qs is diag(Q_s) on position and Euler angles and zero on the velocities (the
paper's Table I gives Q_s for those six only). Table I states no units; we
read Q_s per cm² and deg² (``controller.mpc.Q_s_position_unit_m``,
``Q_s_angle_unit_deg``) and convert to SI here. Read in m² and rad² its
position stiffness is sqrt(20/10) = 1.4 N/m and the robot can neither lead
against nor resist any human force; per cm² it is 141 N/m.

Additions the paper does not state, each a scenario option:

* a terminal cost, the LQR cost-to-go at the target (``controller.mpc.terminal_cost``);
* speed limits on every predicted state (``controller.mpc.speed_limit_m_per_s``,
  ISO 10218-1's 250 mm/s for collaborative operation, and
  ``angular_speed_limit_rad_per_s``), soft (slack with an exact L1
  penalty). They keep the plan's forces small while it cruises, which is
  what lets a stiff plan coexist with the trust of equation (5): a plan that
  pulled with 100 N from the first step would read every lagging follower
  as a disagreement;
* a rate limit on the planned wrench (``controller.mpc.force_rate_limit_N_per_s``,
  100 N/s, and ``torque_rate_limit_Nm_per_s``, 10 N·m/s), from the wrench
  applied last: a partner who jerks 50 N onto the object in one period is
  one no follower can follow;
* a bound on the planned roll and pitch (``controller.mpc.max_tilt_rad``, 0.5
  rad, soft): a carried box stays near level, and the Z-Y-X angles are
  singular at pitch ±90 deg.

Three planners solve it:

* :class:`FastMpc` (real-time iteration, the default): one convex QP per step.
  The dynamics are linearised with their exact analytic Jacobians
  (``discrete_step_with_jacobians``, the RK4 model the simulator runs) around
  the previous plan shifted by one step, and the states are eliminated
  (condensing, S_{k+1} = G_k U + h_k), which leaves a dense QP in the 6N
  inputs and nine slacks; its Hessian is formed by a backward recursion in
  O(N^2). The hot path (linearisation, condensing, the Hessian, every row,
  the screening) is compiled (:mod:`cotransport.systems.mpc.kernels`, numba,
  each kernel tested against its numpy reference). The QP lives in a
  ``MathematicalProgram`` built once and updated in place (the rows as
  sparse matrices, the constant rate rows by their bounds only), and is
  solved by DAQP, a dual active-set solver (:mod:`cotransport.systems.daqp_qp`),
  started from the shifted plan. Rows far from their bounds at the
  linearisation point (by more than 5 cm for obstacle rows, 70 % of the
  limit for speed, tilt, rate and input-bound rows; the first input's bounds
  and the first 8 stages' rate rows always enter) are left out; a solution
  violating a left-out row is solved again with its group, so this screening
  changes how many rows DAQP carries, not the solution. When DAQP hits its
  iteration limit (states already deep in a violation) the step is solved by
  :class:`SparseMpc`.
* :class:`SparseMpc`: the same iteration with the states kept as variables
  and the dynamics as equality constraints, a sparse QP for Drake's Clarabel
  (interior point). Slower; a second planner to compare with.

  In both, each obstacle constraint becomes the tangent half-space at the
  obstacle point closest to the sample point on the previous plan,
  ``n' P_i(S_k) >= n' q + margin``, itself linearised in S_k; for every stage
  the `rows_per_stage` most critical (point, obstacle) pairs closer than
  `activation_distance_m` are kept. Obstacle, speed and tilt rows are soft:
  slacks with an exact L1 penalty (``slack_weight``), so that a start already
  inside the margin gives a plan that pushes out instead of an infeasible QP
  (FastMpc shares one slack per kind over the horizon, SparseMpc one per
  stage for the obstacles; they differ only when a row must be violated).
  The inferred obstacle zone (equation (6)) is convexified: each term
  w/||H - o_j|| on the human's grasp point H is replaced by its second-order
  model around the previous plan with the Hessian's negative curvature
  dropped (its PSD part 2w/d^3 n n'), which keeps the QP convex and exact to
  first order.
* :class:`ReferencePlanner`: the same problem as a full nonlinear program
  (SNOPT), nonlinear RK4 dynamics as equality constraints, true signed
  distances to the obstacle boxes and walls, and the exact I_O term. It is
  slow (tens to hundreds of ms) and is the yardstick of the fast planners.

Where we differ from the paper: equation (6) writes the I_O term as a
function of S_t, a constant of the problem; we read it as a penalty on the
planned human grasp point H_k = p_k + R_k r_h approaching the virtual
obstacle points, summed over the horizon (each stage weighted ``io_weight``).
"""

from cotransport.systems.mpc.fast import FastMpc, FastMpcConfig
from cotransport.systems.mpc.reference import ReferencePlanner, ReferencePlannerConfig
from cotransport.systems.mpc.settings import (MpcConfig, MpcSettings, Plan, Planner, lqr_terminal_cost, plan_cost,
                                              plan_violation)
from cotransport.systems.mpc.sparse import SparseMpc, SparseMpcConfig
from cotransport.systems.mpc.system import DIAGNOSTIC_NAMES, MpcDiagnostics, MpcMemory, MpcPlanner
from cotransport.systems.mpc.terms import braking_input

__all__ = ["DIAGNOSTIC_NAMES", "FastMpc", "FastMpcConfig", "MpcConfig", "MpcDiagnostics", "MpcMemory", "MpcPlanner",
           "MpcSettings", "Plan", "Planner", "ReferencePlanner", "ReferencePlannerConfig", "SparseMpc",
           "SparseMpcConfig", "braking_input", "lqr_terminal_cost", "plan_cost", "plan_violation"]
