"""The robot's MPC planner, problem (2) of the paper, and its LeafSystem.

Problem (2), at time t with horizon N::

    min  sum_{k=1..N} (S_k - S_tar)' Qs (S_k - S_tar) + u_{k-1}' Q_i u_{k-1}  +  I_O
    s.t. S_k = f(S_{k-1}, u_{k-1}),  S_0 = S_t            (object_dynamics.discrete_step)
         every sample point of the object at S_k is at least `safety_margin_m`
         outside every obstacle the robot knows (C_r) and inside the workspace X
         u_k in U^r (+) U^h  (a box: the robot's and the human's limits added)

Qs is diag(Q_s) on position and Euler angles and zero on the velocities (the
paper's Table I gives Q_s for those six only). Table I states no units; we
read Q_s per cm² and deg² (``controller.Q_s_position_unit_m``,
``Q_s_angle_unit_deg``) and convert to SI here. Read in m² and rad² its
position stiffness is sqrt(20/10) = 1.4 N/m and the robot can neither lead
against nor resist any human force; per cm² it is 141 N/m.

Additions the paper does not state, each a scenario option:

* a terminal cost, the LQR cost-to-go at the target (``controller.terminal_cost``);
* speed limits on every predicted state (``controller.speed_limit_m_per_s``,
  ISO 10218-1's 250 mm/s for collaborative operation, and
  ``angular_speed_limit_rad_per_s``), soft (slack with an exact L1
  penalty). They keep the plan's forces small while it cruises, which is
  what lets a stiff plan coexist with the trust of equation (5): a plan that
  pulled with 100 N from the first step would read every lagging follower
  as a disagreement;
* a rate limit on the planned wrench (``controller.force_rate_limit_N_per_s``,
  100 N/s, and ``torque_rate_limit_Nm_per_s``, 10 N·m/s), from the wrench
  applied last: a partner who jerks 50 N onto the object in one period is
  one no follower can follow;
* a bound on the planned roll and pitch (``controller.max_tilt_rad``, 0.5
  rad, soft): a carried box stays near level, and the Z-Y-X angles are
  singular at pitch ±90 deg.

Three planners solve it:

* :class:`FastMpc` (real-time iteration, the default): one convex QP per step.
  The dynamics are linearised with their exact analytic Jacobians
  (``discrete_step_with_jacobians``, the RK4 model the simulator runs) around
  the previous plan shifted by one step, and the states are eliminated
  (condensing, S_{k+1} = G_k U + h_k), which leaves a dense QP in the 6N
  inputs and nine slacks. It lives in a ``MathematicalProgram`` built once and
  updated in place, and is solved by DAQP, a dual active-set solver
  (:mod:`cotransport.systems.daqp_qp`), started from the shifted plan. Rows
  far from their bounds at the linearisation point (by more than 0.2 m for
  obstacle rows, 70 % of the limit for speed, tilt and rate rows) are left
  out; a solution violating a left-out row is solved again with it, so this
  screening changes how many rows DAQP carries, not the solution. When DAQP
  hits its iteration limit (states already deep in a violation) the step is
  solved by :class:`SparseMpc`.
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

from __future__ import annotations

import dataclasses as dc
import functools
import time

import numpy as np
from pydrake.autodiffutils import ExtractGradient, ExtractValue, InitializeAutoDiff
from pydrake.common.value import Value
from pydrake.solvers import (ClarabelSolver, MathematicalProgram, SnoptSolver, IpoptSolver,
                             SolverOptions)
from pydrake.systems.framework import LeafSystem

from cotransport.systems.object_dynamics import (RigidBodyParameters, _rotations_and_partials,
                                                 discrete_step, discrete_step_with_jacobians)
from cotransport.systems.daqp_qp import DaqpQpSolver
from cotransport.systems.obstacles import (ObstacleSet, box_separation_and_gradient, object_surface_points,
                                          route_over_boxes)

DIAGNOSTIC_NAMES = ("solver_success", "solve_ms", "update_ms", "iterations", "fallback", "cost")
FALLBACK_NONE, FALLBACK_SHIFTED, FALLBACK_BRAKE = 0, 1, 2
FALLBACK_NAMES = {0: "none", 1: "shifted_plan", 2: "brake"}
_WAYPOINT_REACHED_M = 0.05
_REPLAN_DEVIATION_M = 0.10  # farther than this from the route, it is planned again from where the object is
_SLACK_CURVATURE = 1.0  # quadratic weight on the slacks, per m² (their L1 weight is slack_weight)
# Screening (FastMpc): a row enters the QP only if, at the linearisation
# point, it is within this of its bound: obstacle rows in metres, speed,
# tilt and rate rows as a fraction of their limit. A solution that violates a
# row left out is solved again with it, so the screening never changes the
# solution, only how many rows the solver carries.
_OBSTACLE_BAND_M = 0.20
# Beyond this many active-set changes (states already deep in a violation
# take thousands) FastMpc solves the step with SparseMpc instead.
_DAQP_ITERATION_LIMIT = 400
_BAND_FRACTION = 0.7


@dc.dataclass(frozen=True)
class MpcSettings:
    """Everything problem (2) needs, in SI units."""

    params: RigidBodyParameters
    time_step: float
    horizon: int
    Q_s: np.ndarray  # (6,) on x, y, z (per m²), roll, pitch, yaw (per rad²)
    Q_i: np.ndarray  # (6,) on F (per N²), tau (per (N·m)²)
    target: np.ndarray  # (12,) S_tar
    u_max: np.ndarray  # (6,) half-widths of U^r (+) U^h
    obstacles: ObstacleSet  # C_r and the workspace faces, as boxes and walls
    half_size: np.ndarray  # (3,) of the object
    safety_margin: float = 0.02
    human_grasp_O: np.ndarray = dc.field(default_factory=lambda: np.array([-0.3, 0, 0]))
    io_weight: float = 1.0
    rows_per_stage: int = 8
    activation_distance_m: float = 0.30
    slack_weight: float = 1e8
    points_O: np.ndarray | None = None  # sample points in O; default: 26 surface points
    terminal_P: np.ndarray | None = None  # (12, 12) terminal cost S_N' P S_N, or None
    route: np.ndarray | None = None  # (k, 3) waypoints over robot-known boxes, ending at the target
    route_margin: float = 0.05  # the route's clearance from the boxes, m
    route_z_range: tuple = (-np.inf, np.inf)  # heights the route's detours may use, m
    rate_limit: np.ndarray | None = None  # (6,) |u_k - u_{k-1}| per step, N and N·m; None: free
    speed_limit: float = np.inf  # |v_W,i| <= this on every predicted state, m/s (soft)
    angular_speed_limit: float = np.inf  # |w_B,i| <= this, rad/s (soft)
    max_tilt: float = 1.4  # |roll|, |pitch| <= this on every predicted state, rad (soft)

    @staticmethod
    def from_scenario(scenario) -> "MpcSettings":
        from cotransport.diagrams.scenario import Scenario  # noqa: F401 (type only)
        c = scenario.controller
        params = RigidBodyParameters(scenario.object.mass, scenario.object.inertia_diagonal(),
                                     tuple(scenario.simulation.gravity))
        u_max = np.array([scenario.robot.force_limit_N + scenario.human.force_limit_N] * 3
                         + [scenario.robot.torque_limit_Nm + scenario.human.torque_limit_Nm] * 3)
        known = ObstacleSet.from_scenario(scenario).known_to("robot")
        with_workspace = ObstacleSet(known.all + known.workspace_walls())
        settings = MpcSettings(params=params, time_step=c.time_step, horizon=c.horizon,
                           Q_s=np.asarray(c.Q_s, float) / np.repeat(
                               [c.Q_s_position_unit_m ** 2, np.radians(c.Q_s_angle_unit_deg) ** 2], 3),
                           Q_i=np.asarray(c.Q_i, float),
                           target=scenario.target_state, u_max=u_max, obstacles=with_workspace,
                           half_size=0.5 * np.asarray(scenario.object.size, float),
                           safety_margin=c.safety_margin_m,
                           human_grasp_O=np.asarray(scenario.human.grasp_offset_O, float),
                           io_weight=c.io_weight, speed_limit=c.speed_limit_m_per_s,
                           rate_limit=c.time_step * np.repeat([c.force_rate_limit_N_per_s,
                                                               c.torque_rate_limit_Nm_per_s], 3),
                           angular_speed_limit=c.angular_speed_limit_rad_per_s,
                           max_tilt=min(c.max_tilt_rad, 1.4))
        if c.terminal_cost == "lqr":
            settings = dc.replace(settings, terminal_P=lqr_terminal_cost(settings))
        settings = dc.replace(
            settings, route_margin=settings.safety_margin + 0.03,
            route_z_range=(scenario.workspace.lower[2] + settings.half_size[2] + 0.02,
                           scenario.workspace.upper[2] - settings.half_size[2] - 0.02))
        return dc.replace(settings, route=settings.route_from(scenario.start.xyz))

    def route_from(self, position) -> np.ndarray | None:
        """Waypoints from ``position`` over (or under) the boxes of C_r to the
        target (:func:`route_over_boxes`), the position itself left out; None
        without boxes."""
        if not self.boxes:
            return None
        return route_over_boxes(position, self.target[0:3], self.boxes, self.half_size,
                                margin=self.route_margin, z_range=self.route_z_range)[1:]

    def waypoint_target(self, index: int, route: np.ndarray | None = None) -> np.ndarray:
        """S_tar for the index-th waypoint of ``route`` (default: the route
        from the start), the target itself at its end."""
        route = self.route if route is None else route
        if route is None or index >= len(route) - 1:
            return self.target
        target = self.target.copy()
        target[0:3] = route[index]
        return target

    @functools.cached_property
    def boxes(self) -> list:
        """The box obstacles of C_r: one separating-axis row per stage each."""
        return [o for o in self.obstacles.all if o.kind == "box"]

    @functools.cached_property
    def half_spaces(self) -> ObstacleSet:
        """The walls of C_r and the workspace faces: rows on the sample points."""
        return ObstacleSet([o for o in self.obstacles.all if o.kind != "box"])

    @property
    def obstacle_rows_per_stage(self) -> int:
        return self.rows_per_stage + len(self.boxes)

    @functools.cached_property
    def sample_points_O(self) -> np.ndarray:
        return object_surface_points(self.half_size) if self.points_O is None else self.points_O

    @property
    def Qs_full(self) -> np.ndarray:
        return np.diag(np.concatenate([self.Q_s, np.zeros(6)]))


@dc.dataclass
class Plan:
    """A solution of problem (2): inputs u_0..u_{N-1} and states S_0..S_N."""

    u: np.ndarray  # (N, 6)
    x: np.ndarray  # (N + 1, 12)
    success: bool
    solve_time_s: float = 0.0
    iterations: int = 0
    cost: float = np.nan
    status: str = ""


def lqr_terminal_cost(settings: MpcSettings) -> np.ndarray:
    """P of the discrete-time LQR for the model linearised at rest at the target.

    Q is Qs (zero on the velocities: detectable through the positions), R is Q_i.
    """
    from pydrake.systems.controllers import DiscreteTimeLinearQuadraticRegulator
    _, A, B = discrete_step_with_jacobians(settings.target[None], np.zeros((1, 6)),
                                           settings.time_step, settings.params)
    _, P = DiscreteTimeLinearQuadraticRegulator(A[0], B[0], settings.Qs_full, np.diag(settings.Q_i))
    return 0.5 * (P + P.T)


def _wrapped_target(settings: MpcSettings, S: np.ndarray, target=None) -> np.ndarray:
    target = (settings.target if target is None else target).copy()
    target[3:6] = S[3:6] + (target[3:6] - S[3:6] + np.pi) % (2 * np.pi) - np.pi
    return target


def plan_cost(settings: MpcSettings, S0, u, x, inferred_points=None, target=None) -> float:
    """The true (nonlinear) cost of problem (2) of a plan, for comparisons."""
    target = _wrapped_target(settings, S0, target)
    e = x[1:] - target
    cost = float(np.einsum("ki,ij,kj->", e, settings.Qs_full, e)
                 + np.einsum("ki,i,ki->", u, settings.Q_i, u))
    if settings.terminal_P is not None:
        cost += float(e[-1] @ settings.terminal_P @ e[-1])
    if inferred_points is not None and len(inferred_points):
        H = _human_points(settings, x[1:])
        d = np.linalg.norm(H[:, None, :] - inferred_points[None, :, :], axis=2)
        cost += settings.io_weight * float(np.sum(1.0 / np.maximum(d, 1e-6)))
    return cost


def plan_violation(settings: MpcSettings, x: np.ndarray) -> float:
    """Largest penetration (m) of any sample point into any robot-known obstacle
    or out of the workspace along the plan (<= 0: none); the margin is not counted."""
    P = _points_W(settings, x)  # (K, m, 3)
    d, _, _ = settings.obstacles.distances(P.reshape(-1, 3))
    return float(-np.min(d)) if d.size else -np.inf


def _points_W(settings: MpcSettings, x: np.ndarray) -> np.ndarray:
    R, _ = _rotations_and_partials(x[:, 3:6])
    return x[:, None, 0:3] + np.einsum("kij,mj->kmi", R, settings.sample_points_O)


def _human_points(settings: MpcSettings, x: np.ndarray) -> np.ndarray:
    R, _ = _rotations_and_partials(x[:, 3:6])
    return x[:, 0:3] + R @ settings.human_grasp_O


def shifted_guess(previous: Plan | None, S: np.ndarray, horizon: int):
    """Linearisation point: the previous plan shifted by one step, from S."""
    if previous is None or not previous.success:
        return np.tile(S, (horizon + 1, 1)), np.zeros((horizon, 6))
    x = np.vstack([S, previous.x[2:], previous.x[-1:]])
    u = np.vstack([previous.u[1:], previous.u[-1:]])
    return x, u


def linearisation(settings: MpcSettings, S: np.ndarray, previous: Plan | None):
    """The linearisation point (x_bar, u_bar: the previous plan shifted from S)
    and the dynamics around it, x_{k+1} = A_k x_k + B_k u_k + c_k (k = 0..N-1)."""
    s, N = settings, settings.horizon
    x_bar, u_bar = shifted_guess(previous, S, N)
    with np.errstate(over="ignore", invalid="ignore"):
        f, A, B = discrete_step_with_jacobians(x_bar[:N], u_bar, s.time_step, s.params)
    if not (np.all(np.isfinite(f)) and np.all(np.isfinite(A)) and np.all(np.isfinite(B))):
        x_bar, u_bar = shifted_guess(None, S, N)  # a diverged warm start: linearise at S
        f, A, B = discrete_step_with_jacobians(x_bar[:N], u_bar, s.time_step, s.params)
    c = f - np.einsum("kij,kj->ki", A, x_bar[:N]) - np.einsum("kij,kj->ki", B, u_bar)
    if not (np.all(np.isfinite(c)) and np.all(np.isfinite(A)) and np.all(np.isfinite(B))):
        raise FloatingPointError("the linearised dynamics are not finite")
    return x_bar, u_bar, A, B, c


def obstacle_rows(settings: MpcSettings, x_bar: np.ndarray):
    """Linearised obstacle constraints a_r' S_k + slack >= lb_r at the predicted states.

    Walls and workspace faces: for every stage the ``rows_per_stage``
    (sample point, half-space) pairs of smallest distance on x_bar closer than
    ``activation_distance_m``, n' P_i(S_k) >= n' q + margin linearised in S_k
    (exact for a half-space: the corners are sample points). Boxes: one row
    per (stage, box), the separation along the best separating axis at x_bar
    (:func:`box_separation_and_gradient`) >= margin, linearised with the axis
    held, so that a panel thinner than the points' spacing is kept out too.
    Returns (a (N, R, 12), lb (N, R)) with R = ``obstacle_rows_per_stage``;
    unused rows have a = 0 and lb = -inf.
    """
    s = settings
    N, R_points = x_bar.shape[0], s.rows_per_stage
    a_full = np.zeros((N, s.obstacle_rows_per_stage, 12))
    lb_full = np.full((N, s.obstacle_rows_per_stage), -np.inf)
    Rm, dR = _rotations_and_partials(x_bar[:, 3:6])
    if len(s.half_spaces):
        points_O = s.sample_points_O
        P = x_bar[:, None, 0:3] + np.einsum("kij,mj->kmi", Rm, points_O)  # (N, m, 3)
        m = P.shape[1]
        d, q, n = s.half_spaces.distances(P.reshape(-1, 3))
        n_obs = d.shape[1]
        d, q, n = d.reshape(N, m * n_obs), q.reshape(N, m * n_obs, 3), n.reshape(N, m * n_obs, 3)
        # dP_i/dS = [I, dR/droll r_i, dR/dpitch r_i, dR/dyaw r_i, 0] for each point
        dP_drpy = np.stack([np.einsum("kij,mj->kmi", dR[a], points_O) for a in range(3)], axis=-1)
        R = min(R_points, m * n_obs)
        order = np.argsort(d, axis=1)[:, :R]
        stage = np.repeat(np.arange(N), R)
        pair = order.ravel()
        point = pair // n_obs
        normal = n[stage, pair]
        a = np.zeros((N * R, 12))
        a[:, 0:3] = normal
        a[:, 3:6] = np.einsum("ri,rij->rj", normal, dP_drpy[stage, point])
        lb = (s.safety_margin + np.einsum("ri,ri->r", normal, q[stage, pair] - P[stage, point])
              + np.einsum("ri,ri->r", a, x_bar[stage]))
        unused = d[stage, pair] > s.activation_distance_m
        a[unused], lb[unused] = 0.0, -np.inf
        a_full[:, :R], lb_full[:, :R] = a.reshape(N, R, 12), lb.reshape(N, R)
    for j, box in enumerate(s.boxes):
        g, gradient, _ = box_separation_and_gradient(x_bar, s.half_size, box, dR, Rm)
        used = g <= s.activation_distance_m
        column = R_points + j
        a_full[used, column] = gradient[used]
        lb_full[used, column] = (s.safety_margin - g + np.einsum("ki,ki->k", gradient, x_bar))[used]
    return a_full, lb_full


def speed_rows(x_bar: np.ndarray):
    """(v_W, w_B) of the predicted states linearised: J_k S_k + offset_k.
    Returns (J (N, 6, 12), offset (N, 6)); v_W = R v_B, so turning the body
    does not buy speed."""
    N = x_bar.shape[0]
    Rm, dR = _rotations_and_partials(x_bar[:, 3:6])
    v_B = x_bar[:, 6:9]
    J = np.zeros((N, 6, 12))
    for a in range(3):
        J[:, 0:3, 3 + a] = np.einsum("kij,kj->ki", dR[a], v_B)
    J[:, 0:3, 6:9] = Rm
    J[:, 3:6, 9:12] = np.eye(3)
    value = np.concatenate([np.einsum("kij,kj->ki", Rm, v_B), x_bar[:, 9:12]], axis=1)
    return J, value - np.einsum("kai,ki->ka", J, x_bar)


def state_cost_terms(settings: MpcSettings, S, x_bar, inferred_points, target=None):
    """The stage costs 0.5 S_k' Q_k S_k + b_k' S_k (k = 1..N) of problem (2),
    with the terminal cost on S_N and the convexified I_O term (see module doc)."""
    s = settings
    target = _wrapped_target(s, S, target)
    Qs = s.Qs_full
    Q = np.broadcast_to(2 * Qs, (s.horizon, 12, 12)).copy()
    b = np.broadcast_to(-2 * Qs @ target, (s.horizon, 12)).copy()
    if s.terminal_P is not None:
        Q[-1] += 2 * s.terminal_P
        b[-1] -= 2 * s.terminal_P @ target
    if inferred_points is not None and len(inferred_points) and s.io_weight > 0:
        Rm, dR = _rotations_and_partials(x_bar[:, 3:6])
        H = x_bar[:, 0:3] + Rm @ s.human_grasp_O  # (N, 3)
        G = np.zeros((s.horizon, 3, 12))
        G[:, :, 0:3] = np.eye(3)
        for a in range(3):
            G[:, :, 3 + a] = dR[a] @ s.human_grasp_O
        for o in np.asarray(inferred_points, float):
            diff = H - o
            dist = np.maximum(np.linalg.norm(diff, axis=1), 1e-3)
            nrm = diff / dist[:, None]
            grad_H = -s.io_weight * nrm / dist[:, None] ** 2
            hess_H = (2 * s.io_weight / dist**3)[:, None, None] * np.einsum("ki,kj->kij", nrm, nrm)
            # Second-order model in x around x_bar: g'(x - x_bar) + 1/2 (x - x_bar)' H (x - x_bar).
            Hx = np.einsum("kai,kab,kbj->kij", G, hess_H, G)
            gx = np.einsum("kai,ka->ki", G, grad_H)
            Q += Hx
            b += gx - np.einsum("kij,kj->ki", Hx, x_bar)
    return Q, b


def _iterations_and_time(result):
    details = result.get_solver_details()
    iterations = getattr(details, "iter", getattr(details, "iterations", 0))
    solve_time = getattr(details, "run_time", getattr(details, "solve_time", 0.0))
    return int(iterations), float(solve_time)


class FastMpc:
    """Real-time iteration of problem (2) as one condensed QP per step (see module doc).

    The states are eliminated through the linearised dynamics, S_{k+1} =
    G_k U + h_k, so the QP's variables are the N inputs and the slacks. The
    ``MathematicalProgram`` is built once; ``solve`` overwrites all of its
    coefficients from its arguments, so it carries nothing from call to call
    (the warm start is the ``previous`` plan the caller keeps in its Context).
    ``qp_solver`` "daqp" (default) solves it with DAQP's dual active set
    (:mod:`cotransport.systems.daqp_qp`), "clarabel" with Drake's Clarabel.
    """

    def __init__(self, settings: MpcSettings, qp_solver: str = "daqp"):
        self.settings = s = settings
        N = s.horizon
        nu = 6 * N
        prog = self._prog = MathematicalProgram()
        self._u = prog.NewContinuousVariables(nu, "u")
        # One slack for all obstacle rows, one per speed axis, one per tilt
        # angle, each shared by the horizon: the largest excess over the limit.
        self._slack = prog.NewContinuousVariables(1, "obstacle_slack")
        self._speed_slack = prog.NewContinuousVariables(6, "speed_slack")
        self._tilt_slack = prog.NewContinuousVariables(2, "tilt_slack")
        slacks = np.concatenate([self._slack, self._speed_slack, self._tilt_slack])
        self._cost = prog.AddQuadraticCost(np.eye(nu), np.zeros(nu), self._u, is_convex=True)
        # Exact L1 penalty on every slack, plus a small quadratic term that keeps
        # the Hessian positive definite (DAQP factorises it).
        prog.AddLinearCost(s.slack_weight * np.ones(len(slacks)), 0.0, slacks)
        prog.AddQuadraticCost(2 * _SLACK_CURVATURE * np.eye(len(slacks)), np.zeros(len(slacks)), slacks,
                              is_convex=True)
        prog.AddBoundingBoxConstraint(0.0, np.inf, slacks)
        self._input_bounds = prog.AddBoundingBoxConstraint(np.tile(-s.u_max, N), np.tile(s.u_max, N), self._u)
        if s.rate_limit is not None:
            D = np.zeros((6 * (N - 1), nu))
            for k in range(1, N):
                D[6 * (k - 1):6 * k, 6 * k:6 * k + 6] = np.eye(6)
                D[6 * (k - 1):6 * k, 6 * (k - 1):6 * k] = -np.eye(6)
            self._rate_A, self._rate_lower = D, np.tile(-s.rate_limit, N - 1)
            self._rate_rows = prog.AddLinearConstraint(D, self._rate_lower, -self._rate_lower, self._u)
        else:
            self._rate_rows = None
        # Where each group's variables sit in the program's decision vector.
        self._obstacle_columns = np.arange(nu + 1)
        self._speed_columns = np.concatenate([np.arange(nu), nu + 1 + np.arange(6)])
        self._tilt_columns = np.concatenate([np.arange(nu), nu + 7 + np.arange(2)])
        assert list(prog.FindDecisionVariableIndices(self._tilt_slack)) == list(nu + 7 + np.arange(2))
        R = s.obstacle_rows_per_stage
        self._obstacle_rows = prog.AddLinearConstraint(
            np.zeros((N * R, nu + 1)), np.full(N * R, -np.inf), np.full(N * R, np.inf),
            np.concatenate([self._u, self._slack]))
        self._speed_limits = np.concatenate([np.full(3, s.speed_limit), np.full(3, s.angular_speed_limit)])
        self._speed_rows = None
        if np.all(np.isfinite(self._speed_limits)):
            # |v_W,i| <= limit + slack_i and |w_B,i| <= limit + slack_i.
            self._speed_rows = prog.AddLinearConstraint(
                np.zeros((12 * N, nu + 6)), np.full(12 * N, -np.inf), np.zeros(12 * N),
                np.concatenate([self._u, self._speed_slack]))
        # |roll|, |pitch| <= max_tilt + slack.
        self._tilt_rows = prog.AddLinearConstraint(
            np.zeros((4 * N, nu + 2)), np.full(4 * N, -np.inf), np.zeros(4 * N),
            np.concatenate([self._u, self._tilt_slack]))
        if qp_solver not in ("daqp", "clarabel"):
            raise ValueError(f"qp_solver must be 'daqp' or 'clarabel', got {qp_solver!r}")
        self._daqp = DaqpQpSolver(prog, iter_limit=_DAQP_ITERATION_LIMIT) if qp_solver == "daqp" else None
        self._fallback = None  # a SparseMpc, built when first needed
        if qp_solver == "clarabel":
            self._clarabel = ClarabelSolver()
            self._options = SolverOptions()
            self._options.SetOption(ClarabelSolver.id(), "iterative_refinement_enable", False)

    def solve(self, S: np.ndarray, previous: Plan | None = None,
              inferred_points: np.ndarray | None = None, target: np.ndarray | None = None,
              u_previous: np.ndarray | None = None) -> Plan:
        """One real-time iteration from S; ``target`` overrides S_tar (a waypoint),
        ``u_previous`` is the wrench applied last (for the rate limit; None: free)."""
        s = self.settings
        N, nu = s.horizon, 6 * s.horizon
        S = np.asarray(S, float)
        if not np.all(np.isfinite(S)):
            raise FloatingPointError(f"object state is not finite: {S}")
        input_lower, input_upper = np.tile(-s.u_max, N), np.tile(s.u_max, N)
        input_lower[:6], input_upper[:6] = _first_input_bounds(s, u_previous)
        self._input_bounds.evaluator().set_bounds(input_lower, input_upper)
        x_bar, u_bar, A, B, c = linearisation(s, S, previous)
        G, h = _condense(S, A, B, c)
        Q, b = state_cost_terms(s, S, x_bar[1:], inferred_points, target)
        GtQ = np.swapaxes(G, 1, 2) @ Q  # (N, nu, 12)
        H = GtQ.transpose(1, 0, 2).reshape(nu, 12 * N) @ G.reshape(12 * N, nu)
        H[np.diag_indices(nu)] += np.tile(2 * s.Q_i, N)
        gradient = np.einsum("kib,kb->i", GtQ, h) + np.einsum("kai,ka->i", G, b)
        self._cost.evaluator().UpdateCoefficients(0.5 * (H + H.T), gradient, 0.0, is_convex=True)
        groups = self._row_groups(x_bar, G, h)

        guess = np.concatenate([u_bar.ravel(), np.zeros(self._prog.num_vars() - nu)])
        # Rows far from their bounds at the linearisation point are left out of
        # the QP; a solution that violates one of them is solved again with
        # every row of that group (so at most one solve more per group).
        keep = [_near_bounds(rows @ guess[columns], lower, upper, band)
                for _, columns, rows, lower, upper, band in groups]
        for _ in range(len(groups) + 1):
            for (binding, _, rows, lower, upper, _), kept in zip(groups, keep):
                binding.evaluator().UpdateCoefficients(rows, np.where(kept, lower, -np.inf),
                                                       np.where(kept, upper, np.inf))
            if self._daqp is not None:
                result = self._daqp.solve(initial_guess=guess)
                z, success, iterations, solve_time = result.z, result.success, result.iterations, result.solve_time_s
                cost, status = result.cost, result.status
                if not success:
                    # DAQP's iteration limit (states deep in a violation): the
                    # same iteration, sparse, with Clarabel.
                    if self._fallback is None:
                        self._fallback = SparseMpc(s)
                    plan = self._fallback.solve(S, previous, inferred_points, target, u_previous)
                    plan.status = f"{status}; then sparse: {plan.status}"
                    return plan
            else:
                result = self._clarabel.Solve(self._prog, guess, self._options)
                z, success = result.get_x_val(), bool(result.is_success())
                iterations, solve_time = _iterations_and_time(result)
                cost, status = float(result.get_optimal_cost()), str(result.get_solution_result())
            if not success:
                break
            violated_groups = [index for index, (_, columns, rows, lower, upper, _) in enumerate(groups)
                               if np.any(~keep[index] & ((rows @ z[columns] > upper + 1e-6)
                                                        | (rows @ z[columns] < lower - 1e-6)))]
            if not violated_groups:
                break
            for index in violated_groups:
                keep[index] = np.ones_like(keep[index])
            guess = z
        success = success and bool(np.all(np.isfinite(z)))
        u = z[:nu].reshape(N, 6)
        x = np.vstack([S, np.einsum("kai,i->ka", G, z[:nu]) + h])
        return Plan(u=u, x=x, success=success, solve_time_s=solve_time, iterations=iterations,
                    cost=cost, status=status)

    def _row_groups(self, x_bar, G, h) -> list:
        """The QP's rows in the inputs (and slacks), by kind: (binding, its
        columns in the decision vector, rows, lower, upper, screening band)."""
        s = self.settings
        N, nu = s.horizon, 6 * s.horizon
        groups = []
        a, lb = obstacle_rows(s, x_bar[1:])  # (N, R, 12), (N, R)
        R = s.obstacle_rows_per_stage
        rows = np.zeros((N, R, nu + 1))
        rows[:, :, :nu] = np.einsum("kra,kai->kri", a, G)
        rows[:, :, nu] = np.isfinite(lb)
        groups.append((self._obstacle_rows, self._obstacle_columns, rows.reshape(N * R, nu + 1),
                       (lb - np.einsum("kra,ka->kr", a, h)).ravel(), np.full(N * R, np.inf), _OBSTACLE_BAND_M))
        if self._speed_rows is not None:
            J, offset = speed_rows(x_bar[1:])
            JG = np.einsum("kai,kij->kaj", J, G)
            Jh = np.einsum("kai,ki->ka", J, h) + offset
            rows = np.zeros((N, 12, nu + 6))
            rows[:, 0:6, :nu], rows[:, 6:12, :nu] = JG, -JG
            rows[:, :, nu:] = -np.vstack([np.eye(6), np.eye(6)])
            bound = np.concatenate([self._speed_limits - Jh, self._speed_limits + Jh], axis=1)
            groups.append((self._speed_rows, self._speed_columns, rows.reshape(12 * N, nu + 6),
                           np.full(12 * N, -np.inf), bound.ravel(), _BAND_FRACTION * np.tile(self._speed_limits, 2 * N)))
        tilt = G[:, 3:5, :]
        rows = np.zeros((N, 4, nu + 2))
        rows[:, 0:2, :nu], rows[:, 2:4, :nu] = tilt, -tilt
        rows[:, :, nu:] = -np.vstack([np.eye(2), np.eye(2)])
        bound = np.concatenate([s.max_tilt - h[:, 3:5], s.max_tilt + h[:, 3:5]], axis=1)
        groups.append((self._tilt_rows, self._tilt_columns, rows.reshape(4 * N, nu + 2),
                       np.full(4 * N, -np.inf), bound.ravel(), _BAND_FRACTION * s.max_tilt))
        if self._rate_rows is not None:
            groups.append((self._rate_rows, slice(0, nu), self._rate_A, self._rate_lower, -self._rate_lower,
                           -_BAND_FRACTION * self._rate_lower))
        return groups


def _condense(S, A, B, c):
    """The predicted states as affine functions of the inputs U = (u_0..u_{N-1}):
    S_{k+1} = G[k] U + h[k], from S_{k+1} = A_k S_k + B_k u_k + c_k and S_0 = S."""
    N = A.shape[0]
    G = np.zeros((N, 12, 6 * N))
    h = np.zeros((N, 12))
    G_k, h_k = np.zeros((12, 6 * N)), S
    for k in range(N):
        G_k = A[k] @ G_k
        G_k[:, 6 * k:6 * k + 6] += B[k]
        h_k = A[k] @ h_k + c[k]
        G[k], h[k] = G_k, h_k
    return G, h


def _near_bounds(value, lower, upper, band):
    """Rows whose value is within `band` of a bound (or past it)."""
    return (value > upper - band) | (value < lower + band)


class SparseMpc:
    """The same real-time iteration as :class:`FastMpc`, with the states kept
    as variables: a sparse QP (dynamics as equality constraints) for Drake's
    Clarabel interior-point solver. Slower (see ``cotransport bench mpc``); a
    second planner to compare against, selected by ``controller.planner: sparse``.
    """

    def __init__(self, settings: MpcSettings, solver_options: SolverOptions | None = None):
        self.settings = s = settings
        N = s.horizon
        self._solver = ClarabelSolver()
        if solver_options is None:
            solver_options = SolverOptions()
            solver_options.SetOption(ClarabelSolver.id(), "iterative_refinement_enable", False)
        self._options = solver_options
        prog = self._prog = MathematicalProgram()
        self._u = [prog.NewContinuousVariables(6, f"u{k}") for k in range(N)]
        self._x = [prog.NewContinuousVariables(12, f"x{k + 1}") for k in range(N)]
        self._slack = prog.NewContinuousVariables(N, "slack")
        # One slack per velocity axis, shared by the horizon: the largest
        # excess over the limit on that axis, with an exact L1 penalty.
        self._speed_slack = prog.NewContinuousVariables(6, "speed_slack")
        Qs = s.Qs_full
        self._state_costs = [prog.AddQuadraticCost(2 * Qs, np.zeros(12), self._x[k], is_convex=True)
                             for k in range(N)]
        self._input_bounds = []
        for k in range(N):
            prog.AddQuadraticCost(2 * np.diag(s.Q_i), np.zeros(6), self._u[k], is_convex=True)
            self._input_bounds.append(prog.AddBoundingBoxConstraint(-s.u_max, s.u_max, self._u[k]))
        if s.rate_limit is not None:
            difference = np.hstack([np.eye(6), -np.eye(6)])
            for k in range(1, N):
                prog.AddLinearConstraint(difference, -s.rate_limit, s.rate_limit,
                                         np.concatenate([self._u[k], self._u[k - 1]]))
        prog.AddLinearCost(s.slack_weight * np.ones(N), 0.0, self._slack)
        prog.AddBoundingBoxConstraint(0.0, np.inf, self._slack)
        prog.AddLinearCost(s.slack_weight * np.ones(6), 0.0, self._speed_slack)
        prog.AddBoundingBoxConstraint(0.0, np.inf, self._speed_slack)
        self._speed_limits = np.concatenate([np.full(3, s.speed_limit), np.full(3, s.angular_speed_limit)])
        self._speed_rows = []
        if np.all(np.isfinite(self._speed_limits)):
            for k in range(N):
                self._speed_rows.append(prog.AddLinearConstraint(
                    np.zeros((12, 18)), np.full(12, -np.inf), np.zeros(12),
                    np.concatenate([self._x[k], self._speed_slack])))
        _add_tilt_limit(prog, s, self._x)
        eye = np.eye(12)
        self._dynamics = [prog.AddLinearEqualityConstraint(
            np.hstack([eye, np.zeros((12, 6))]), np.zeros(12),
            np.concatenate([self._x[0], self._u[0]]))]
        for k in range(1, N):
            self._dynamics.append(prog.AddLinearEqualityConstraint(
                np.hstack([eye, -eye, np.zeros((12, 6))]), np.zeros(12),
                np.concatenate([self._x[k], self._x[k - 1], self._u[k]])))
        R = s.obstacle_rows_per_stage
        self._obstacle_rows = [prog.AddLinearConstraint(
            np.zeros((R, 13)), -np.inf * np.ones(R), np.inf * np.ones(R),
            np.concatenate([self._x[k], [self._slack[k]]])) for k in range(N)]

    def solve(self, S: np.ndarray, previous: Plan | None = None,
              inferred_points: np.ndarray | None = None, target: np.ndarray | None = None,
              u_previous: np.ndarray | None = None) -> Plan:
        """As :meth:`FastMpc.solve`."""
        s = self.settings
        N = s.horizon
        S = np.asarray(S, float)
        if not np.all(np.isfinite(S)):
            raise FloatingPointError(f"object state is not finite: {S}")
        self._input_bounds[0].evaluator().set_bounds(*_first_input_bounds(s, u_previous))
        x_bar, u_bar, A, B, c = linearisation(s, S, previous)
        self._dynamics[0].evaluator().UpdateCoefficients(np.hstack([np.eye(12), -B[0]]), c[0] + A[0] @ S)
        for k in range(1, N):
            self._dynamics[k].evaluator().UpdateCoefficients(np.hstack([np.eye(12), -A[k], -B[k]]), c[k])
        a, lb = obstacle_rows(s, x_bar[1:])
        slack_column = np.isfinite(lb)[:, :, None].astype(float)
        for k in range(N):
            self._obstacle_rows[k].evaluator().UpdateCoefficients(
                np.hstack([a[k], slack_column[k]]), lb[k], np.full(s.obstacle_rows_per_stage, np.inf))
        if self._speed_rows:
            J, offset = speed_rows(x_bar[1:])
            for k, binding in enumerate(self._speed_rows):
                rows = np.zeros((12, 18))
                rows[0:6, 0:12], rows[6:12, 0:12] = J[k], -J[k]
                rows[0:6, 12:18] = rows[6:12, 12:18] = -np.eye(6)
                bound = np.concatenate([self._speed_limits - offset[k], self._speed_limits + offset[k]])
                binding.evaluator().UpdateCoefficients(rows, np.full(12, -np.inf), bound)
        Q, b = state_cost_terms(s, S, x_bar[1:], inferred_points, target)
        for k in range(N):
            self._state_costs[k].evaluator().UpdateCoefficients(Q[k], b[k], 0.0, is_convex=True)

        guess = np.concatenate([u_bar.ravel(), x_bar[1:].ravel(), np.zeros(self._prog.num_vars() - 18 * N)])
        result = self._solver.Solve(self._prog, guess, self._options)
        z = result.get_x_val()
        u = z[:6 * N].reshape(N, 6)
        x = np.vstack([S, z[6 * N:18 * N].reshape(N, 12)])
        success = bool(result.is_success()) and bool(np.all(np.isfinite(z)))
        iterations, solve_time = _iterations_and_time(result)
        return Plan(u=u, x=x, success=success, solve_time_s=solve_time, iterations=iterations,
                    cost=float(result.get_optimal_cost()), status=str(result.get_solution_result()))


class ReferencePlanner:
    """Problem (2) as a full nonlinear program, solved by SNOPT (see module doc)."""

    def __init__(self, settings: MpcSettings, solver=None, max_outer: int = 3):
        self.settings = settings
        self._solver = solver or (SnoptSolver() if SnoptSolver().available() else IpoptSolver())
        self._max_outer = max_outer
        self._points_O = settings.sample_points_O

    def solve(self, S: np.ndarray, previous: Plan | None = None,
              inferred_points: np.ndarray | None = None, target: np.ndarray | None = None,
              u_previous: np.ndarray | None = None, initial_guess: Plan | None = None) -> Plan:
        s = self.settings
        N = s.horizon
        S = np.asarray(S, float)
        if initial_guess is not None:
            x0, u0 = initial_guess.x.copy(), initial_guess.u.copy()
        else:
            x0, u0 = shifted_guess(previous, S, N)
            for k in range(N):
                x0[k + 1] = discrete_step(x0[k], u0[k], s.time_step, s.params)
        active = self._active_pairs(x0[1:])
        start = time.perf_counter()
        for _ in range(self._max_outer):
            plan = self._solve_once(S, x0, u0, inferred_points, active, target, u_previous)
            # Add every (stage, point, obstacle) pair the solution violates and resolve.
            new_active = active | self._active_pairs(plan.x[1:], distance=s.safety_margin - 1e-6)
            if new_active == active:
                break
            active, x0, u0 = new_active, plan.x, plan.u
        plan.solve_time_s = time.perf_counter() - start
        return plan

    def _active_pairs(self, x, distance=None) -> set:
        s = self.settings
        P = _points_W(s, x)
        d, _, _ = s.obstacles.distances(P.reshape(-1, 3))
        d = d.reshape(P.shape[0], P.shape[1], -1)
        limit = s.activation_distance_m if distance is None else distance
        return {tuple(i) for i in np.argwhere(d < limit)}

    def _solve_once(self, S, x0, u0, inferred_points, active, target=None, u_previous=None) -> Plan:
        s = self.settings
        N = s.horizon
        prog = MathematicalProgram()
        U = prog.NewContinuousVariables(N, 6, "u")
        X = prog.NewContinuousVariables(N, 12, "x")
        target = _wrapped_target(s, S, target)
        Qs = s.Qs_full
        for k in range(N):
            prog.AddQuadraticErrorCost(Qs, target, X[k])
            prog.AddQuadraticCost(np.diag(2 * s.Q_i), np.zeros(6), U[k], is_convex=True)
            if k == 0:
                prog.AddBoundingBoxConstraint(*_first_input_bounds(s, u_previous), U[0])
            else:
                prog.AddBoundingBoxConstraint(-s.u_max, s.u_max, U[k])
                if s.rate_limit is not None:
                    prog.AddLinearConstraint(np.hstack([np.eye(6), -np.eye(6)]), -s.rate_limit,
                                             s.rate_limit, np.concatenate([U[k], U[k - 1]]))
        if s.terminal_P is not None:
            prog.AddQuadraticErrorCost(s.terminal_P, target, X[N - 1])
        limits = np.concatenate([np.full(3, s.speed_limit), np.full(3, s.angular_speed_limit)])
        if np.all(np.isfinite(limits)):
            speed_slack = prog.NewContinuousVariables(6, "speed_slack")
            prog.AddLinearCost(s.slack_weight * np.ones(6), 0.0, speed_slack)
            prog.AddBoundingBoxConstraint(0.0, np.inf, speed_slack)
            for k in range(N):
                prog.AddConstraint(lambda z: self._speed_excess(z, limits), np.full(12, -np.inf),
                                   np.zeros(12), np.concatenate([X[k], speed_slack]))
        params, h = s.params, s.time_step

        def dynamics_residual(z):
            """x_{k+1} - f(x_k, u_k) for k = 0..N-1 at once (x_0 = S); z = [U, X] row-major."""
            zv = ExtractValue(z).ravel() if z.dtype == object else z
            u, x = zv[:6 * N].reshape(N, 6), zv[6 * N:].reshape(N, 12)
            x_prev = np.vstack([S, x[:-1]])
            fx, Ax, Bx = discrete_step_with_jacobians(x_prev, u, h, params)
            value = (x - fx).ravel()
            if z.dtype != object:
                return value
            J = np.zeros((12 * N, 18 * N))
            for k in range(N):
                rows = slice(12 * k, 12 * k + 12)
                J[rows, 6 * k:6 * k + 6] = -Bx[k]
                J[rows, 6 * N + 12 * k:6 * N + 12 * k + 12] = np.eye(12)
                if k > 0:
                    J[rows, 6 * N + 12 * (k - 1):6 * N + 12 * k] = -Ax[k]
            return InitializeAutoDiff(value, J @ ExtractGradient(z))

        prog.AddConstraint(dynamics_residual, np.zeros(12 * N), np.zeros(12 * N),
                           np.concatenate([U.ravel(), X.ravel()]))
        by_stage = {}
        for k, i, j in active:
            by_stage.setdefault(k, []).append((i, j))
        for k, pairs in by_stage.items():
            pairs = np.array(sorted(pairs))
            prog.AddConstraint(lambda xk, pairs=pairs: self._pair_distances(xk, pairs),
                               np.full(len(pairs), s.safety_margin), np.full(len(pairs), np.inf), X[k])
        if inferred_points is not None and len(inferred_points) and s.io_weight > 0:
            pts = np.asarray(inferred_points, float)
            for k in range(N):
                prog.AddCost(lambda xk: self._io_cost(xk, pts), X[k])
        _add_tilt_limit(prog, s, X)
        # Keep the iterates off the Euler singularity at pitch = ±90 deg.
        prog.AddBoundingBoxConstraint(-1.4, 1.4, X[:, 4])
        prog.SetInitialGuess(U, u0)
        prog.SetInitialGuess(X, x0[1:])
        options = SolverOptions()
        if self._solver.solver_id() == SnoptSolver.id():
            options.SetOption(SnoptSolver.id(), "Major optimality tolerance", 1e-6)
            options.SetOption(SnoptSolver.id(), "Major feasibility tolerance", 1e-7)
        result = self._solver.Solve(prog, None, options)
        u = result.GetSolution(U)
        x = np.vstack([S, result.GetSolution(X)])
        return Plan(u=u, x=x, success=bool(result.is_success()),
                    cost=plan_cost(s, S, u, x, inferred_points, target),
                    status=str(result.get_solution_result()))

    @staticmethod
    def _speed_excess(z, limits):
        """[v_W - limit - slack; -v_W - limit - slack] and the same for w_B (<= 0)."""
        zv = ExtractValue(z).ravel() if z.dtype == object else z
        Rm, dR = _rotations_and_partials(zv[None, 3:6])
        v_W = Rm[0] @ zv[6:9]
        speeds = np.concatenate([v_W, zv[9:12]])
        slack = zv[12:18]
        value = np.concatenate([speeds - limits - slack, -speeds - limits - slack])
        if z.dtype != object:
            return value
        J = np.zeros((6, 18))
        for a in range(3):
            J[0:3, 3 + a] = dR[a][0] @ zv[6:9]
        J[0:3, 6:9] = Rm[0]
        J[3:6, 9:12] = np.eye(3)
        grad = np.vstack([J, -J])
        grad[:, 12:18] = np.vstack([-np.eye(6), -np.eye(6)])
        return InitializeAutoDiff(value, grad @ ExtractGradient(z))

    def _pair_distances(self, xk, pairs):
        s = self.settings
        xv = ExtractValue(xk).ravel() if xk.dtype == object else xk
        Rm, dR = _rotations_and_partials(xv[None, 3:6])
        r = self._points_O[pairs[:, 0]]
        P = xv[0:3] + r @ Rm[0].T
        d_all, _, n_all = s.obstacles.distances(P)
        rows = np.arange(len(pairs))
        d = d_all[rows, pairs[:, 1]]
        if xk.dtype != object:
            return d
        n = n_all[rows, pairs[:, 1]]  # (rows, 3)
        grad = np.zeros((len(pairs), 12))
        grad[:, 0:3] = n
        for a in range(3):
            grad[:, 3 + a] = np.einsum("ri,ri->r", n, r @ dR[a][0].T)
        return InitializeAutoDiff(d, grad @ ExtractGradient(xk))

    def _io_cost(self, xk, pts):
        s = self.settings
        xv = ExtractValue(xk).ravel() if xk.dtype == object else xk
        Rm, dR = _rotations_and_partials(xv[None, 3:6])
        H = xv[0:3] + Rm[0] @ s.human_grasp_O
        diff = H - pts
        dist = np.maximum(np.linalg.norm(diff, axis=1), 1e-6)
        value = s.io_weight * np.sum(1.0 / dist)
        if xk.dtype != object:
            return value
        grad_H = -s.io_weight * np.sum(diff / dist[:, None] ** 3, axis=0)
        G = np.zeros((3, 12))
        G[:, 0:3] = np.eye(3)
        for a in range(3):
            G[:, 3 + a] = dR[a][0] @ s.human_grasp_O
        return InitializeAutoDiff(np.array([value]), (grad_H @ G)[None, :] @ ExtractGradient(xk))[0, 0]


def _add_tilt_limit(prog: MathematicalProgram, settings: MpcSettings, states):
    """|roll|, |pitch| <= max_tilt + slack on every predicted state, one slack
    per angle shared by the horizon with an exact L1 penalty (soft, so that a
    start already tilted past it gives a plan back instead of an infeasible one)."""
    slack = prog.NewContinuousVariables(2, "tilt_slack")
    prog.AddLinearCost(settings.slack_weight * np.ones(2), 0.0, slack)
    prog.AddBoundingBoxConstraint(0.0, np.inf, slack)
    eye = np.eye(2)
    A = np.block([[eye, -eye], [-eye, -eye]])
    for x in states:
        prog.AddLinearConstraint(A, np.full(4, -np.inf), np.full(4, settings.max_tilt),
                                 np.concatenate([x[3:5], slack]))
    return slack


def _first_input_bounds(settings: MpcSettings, u_previous):
    """Bounds on u_0: U^r (+) U^h, within the rate limit of the last applied wrench."""
    if settings.rate_limit is None or u_previous is None:
        return -settings.u_max, settings.u_max
    u_previous = np.clip(np.asarray(u_previous, float), -settings.u_max, settings.u_max)
    return (np.maximum(-settings.u_max, u_previous - settings.rate_limit),
            np.minimum(settings.u_max, u_previous + settings.rate_limit))


def braking_input(settings: MpcSettings, S: np.ndarray, time_constant_s: float = 0.5) -> np.ndarray:
    """A wrench that brings the object to rest: -M v_W / tau and -J w / tau, in bounds."""
    R, _ = _rotations_and_partials(S[None, 3:6])
    v_W = R[0] @ S[6:9]
    u = np.concatenate([-settings.params.mass * v_W / time_constant_s,
                        -np.asarray(settings.params.inertia_diagonal) * S[9:12] / time_constant_s])
    return np.clip(u, -settings.u_max, settings.u_max)


def _distance_to_polyline(p: np.ndarray, points: np.ndarray) -> float:
    a, b = points[:-1], points[1:]
    if len(a) == 0:
        return float(np.linalg.norm(p - points[0]))
    ab = b - a
    t = np.clip(np.einsum("ki,ki->k", p - a, ab) / np.maximum(np.einsum("ki,ki->k", ab, ab), 1e-12), 0.0, 1.0)
    return float(np.min(np.linalg.norm(a + t[:, None] * ab - p, axis=1)))


@dc.dataclass
class MpcMemory:
    """The planner's abstract state: its last plan (the warm start) and outputs."""

    plan: Plan | None = None
    u_star: np.ndarray = dc.field(default_factory=lambda: np.zeros(6))
    diagnostics: np.ndarray = dc.field(default_factory=lambda: np.zeros(len(DIAGNOSTIC_NAMES)))
    fallback_streak: int = 0
    waypoint: int = 0  # index into the route
    route: np.ndarray | None = None  # the route in use (None: settings.route, from the start)
    route_origin: np.ndarray | None = None  # where it was planned from (None: the start)


class MpcPlanner(LeafSystem):
    """Solves problem (2) every Ts; equations (3) and (4) split the result.

    Input ports:
        object_state (12): S_t, see object_dynamics.
        inferred_obstacle_points (abstract, (n, 3) array, W, m): the arbiter's
            virtual obstacle points of equation (6); may be empty.
    Output ports (zero-order hold, updated at every multiple of Ts):
        u_star (6): u*_t, the total optimal wrench (force W N, torque O N·m).
        u_hat_h (6): p u*_t, the estimated human wrench, equation (3).
        u_star_r (6): u*_t - u_hat_h, the robot's share, equation (4).
        planned_trajectory (abstract, (N + 1, 12) array): S_0..S_N of the plan.
        diagnostics (6): solver success (0/1), solver ms, whole update ms,
            iterations, fallback (0 none, 1 shifted previous plan, 2 brake), cost.

    A failed or over-budget solve never reaches the outputs: the previous
    plan shifted by one step is used while it lasts, then a braking input.

    The plan tracks the waypoints of a route over (or under) the boxes the
    robot knows, then the target (``MpcSettings.route_from``). When the
    object is led more than 10 cm off that route (the human took another
    way), the route is planned again from where the object is, so that the
    robot adopts the human's detour instead of pulling back to its own. The
    route, where it was planned from and the waypoint reached live in the
    Context (the abstract state), with the last plan.
    """

    def __init__(self, planner, p: float, time_step: float, solve_time_budget_s: float = 0.04):
        super().__init__()
        self._planner = planner
        self._settings = planner.settings
        self._p = p
        self._budget = solve_time_budget_s
        self._state_port = self.DeclareVectorInputPort("object_state", 12)
        self._points_port = self.DeclareAbstractInputPort(
            "inferred_obstacle_points", Value(np.zeros((0, 3))))
        self._memory_index = self.DeclareAbstractState(Value(MpcMemory()))
        self.DeclarePeriodicUnrestrictedUpdateEvent(time_step, 0.0, self._update)
        ticket = {self.abstract_state_ticket(self._memory_index)}
        self.DeclareVectorOutputPort("u_star", 6, self._calc_u_star, prerequisites_of_calc=ticket)
        self.DeclareVectorOutputPort("u_hat_h", 6, self._calc_u_hat_h, prerequisites_of_calc=ticket)
        self.DeclareVectorOutputPort("u_star_r", 6, self._calc_u_star_r, prerequisites_of_calc=ticket)
        self.DeclareAbstractOutputPort("planned_trajectory", lambda: Value(np.zeros((0, 12))),
                                       self._calc_plan, prerequisites_of_calc=ticket)
        self.DeclareVectorOutputPort("diagnostics", len(DIAGNOSTIC_NAMES), self._calc_diagnostics,
                                     prerequisites_of_calc=ticket)

    @property
    def settings(self) -> MpcSettings:
        return self._settings

    def _memory(self, context) -> MpcMemory:
        return context.get_abstract_state(self._memory_index).get_value()

    def _update(self, context, state):
        start = time.perf_counter()
        S = self._state_port.Eval(context)
        points = self._points_port.Eval(context)
        old = self._memory(context)
        waypoint = old.waypoint
        route = self._settings.route if old.route is None else old.route
        origin = S[0:3].copy() if old.route_origin is None else old.route_origin  # the first tick: the start
        if route is not None and _distance_to_polyline(
                S[0:3], np.vstack([origin if waypoint == 0 else route[waypoint - 1], route[waypoint:]])) \
                > _REPLAN_DEVIATION_M:
            # Led off the route (the human took another way): plan it again from here.
            route, origin, waypoint = self._settings.route_from(S[0:3]), S[0:3].copy(), 0
        if route is not None and waypoint < len(route) - 1 and \
                np.linalg.norm(S[0:3] - route[waypoint]) < _WAYPOINT_REACHED_M:
            waypoint += 1
        try:
            plan = self._planner.solve(S, old.plan, points, self._settings.waypoint_target(waypoint, route),
                                       old.u_star)
        except Exception as e:  # a solver crash must not reach the actuators
            plan = Plan(u=np.zeros((self._settings.horizon, 6)), x=np.tile(S, (self._settings.horizon + 1, 1)),
                        success=False, status=f"exception: {e}")
        elapsed = time.perf_counter() - start
        fallback = FALLBACK_NONE
        ok = plan.success and np.all(np.isfinite(plan.u)) and elapsed <= self._budget
        if ok:
            u_star, streak = plan.u[0], 0
        elif old.plan is not None and old.plan.success and old.fallback_streak + 1 < len(old.plan.u):
            streak = old.fallback_streak + 1
            plan = dc.replace(old.plan, u=np.vstack([old.plan.u[1:], old.plan.u[-1:]]),
                              x=np.vstack([S, old.plan.x[2:], old.plan.x[-1:]]))
            u_star, fallback = plan.u[0], FALLBACK_SHIFTED
        else:
            streak = old.fallback_streak + 1
            u_star, fallback = braking_input(self._settings, S), FALLBACK_BRAKE
            plan = None
        total_ms = 1000 * (time.perf_counter() - start)
        diagnostics = np.array([float(ok), 1000 * (plan.solve_time_s if plan else 0.0), total_ms,
                                plan.iterations if plan else 0, fallback,
                                plan.cost if plan else np.nan])
        state.get_mutable_abstract_state(self._memory_index).set_value(
            MpcMemory(plan=plan, u_star=np.asarray(u_star, float).copy(), diagnostics=diagnostics,
                      fallback_streak=streak, waypoint=waypoint, route=route, route_origin=origin))

    def _calc_u_star(self, context, output):
        output.SetFromVector(self._memory(context).u_star)

    def _calc_u_hat_h(self, context, output):
        output.SetFromVector(self._p * self._memory(context).u_star)

    def _calc_u_star_r(self, context, output):
        output.SetFromVector((1.0 - self._p) * self._memory(context).u_star)

    def _calc_plan(self, context, output):
        plan = self._memory(context).plan
        output.set_value(np.zeros((0, 12)) if plan is None else plan.x)

    def _calc_diagnostics(self, context, output):
        output.SetFromVector(self._memory(context).diagnostics)
