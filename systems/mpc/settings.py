"""Problem (2)'s data and its solutions: :class:`MpcConfig` (the scenario's
``controller.mpc``), :class:`MpcSettings`, :class:`Plan`, the
:class:`Planner` interface every planner implements, and the true cost and
violation of a plan (for comparisons)."""


import dataclasses as dc
import functools
import math
import typing

if typing.TYPE_CHECKING:
    from cotransport.systems.interfaces import TransportTask

import numpy as np

from cotransport.systems.model import (ObstacleSet, RigidBodyParameters, discrete_step_with_jacobians,
                                       object_box_penetrations, object_surface_points, rotation_matrices_and_partials,
                                       route_over_boxes)


# The planned roll and pitch are bounded by this whatever max_tilt_rad says,
# rad (80 deg): it keeps the iterates off the Euler singularity at ±90 deg.
_MAX_PLANNED_TILT_RAD = 1.4
# The route's via points clear the boxes by this much more than the plan's
# own margin, m, so that tracking one does not hold the object on the margin.
_ROUTE_EXTRA_CLEARANCE_M = 0.03
# The route's detours keep the object this far inside the workspace's floor
# and ceiling, m (a via point on a face would sit on the plan's workspace rows).
_ROUTE_HEIGHT_CLEARANCE_M = 0.02
# The planners' rows per (stage, robot-known box): the separation along one
# axis with the two smallest |L·R_j| taken with both signs (terms.box_rows).
BOX_ROWS = 4


def _or_inf(limit):
    """A limit, or inf for none (null)."""
    return math.inf if limit is None else float(limit)


@dc.dataclass
class MpcConfig:
    """``controller.mpc``: problem (2) (Table I) and what we add to it (see
    :mod:`cotransport.systems.mpc`). The planner that solves it is
    ``controller.planner``. The preset ``paper`` (``controller.mpc: paper``)
    is problem (2) with only what a solver needs added: no terminal cost, no
    speed or rate limit (the tilt bound stays: the Z-Y-X angles are
    singular at ±90°; Q_s keeps its reading per cm²; docs/mpc.md)."""

    # N, the horizon (Table I).
    horizon: int = 20
    # Q_s on (x, y, z, roll, pitch, yaw) and Q_i on (F, tau) (Table I).
    Q_s: typing.List[float] = dc.field(default_factory=lambda: [20, 20, 20, 1, 1, 1])
    Q_i: typing.List[float] = dc.field(default_factory=lambda: [10, 10, 10, 100, 100, 100])
    # The units Q_s is written in (Table I states none); Q_i is per N² and
    # (N·m)². We read Q_s per cm² and per deg²: in metres and radians Table I
    # gives the plan a stiffness of 1.4 N/m (a 1 N push moves the object
    # 0.7 m), with which no robot leads or resists anything. Set 1.0 and
    # 57.2958 for the literal SI reading.
    Q_s_position_unit_m: float = 0.01
    Q_s_angle_unit_deg: float = 1.0
    # Speed limits of the plan (soft constraints on every predicted state):
    # ISO 10218-1's 250 mm/s for collaborative operation, and 0.5 rad/s
    # (null: none, as in the paper).
    speed_limit_m_per_s: typing.Optional[float] = 0.25
    angular_speed_limit_rad_per_s: typing.Optional[float] = 0.5
    # Rate limits of the planned wrench, N/s and N·m/s (null: none, as in the paper).
    force_rate_limit_N_per_s: typing.Optional[float] = 100.0
    torque_rate_limit_Nm_per_s: typing.Optional[float] = 10.0
    # Terminal cost on S_N: "lqr" adds the infinite-horizon LQR cost-to-go of
    # the model linearised at the target (Q = Q_s, R = Q_i). The paper states
    # none; without it a 1 s horizon with no velocity weight overshoots the
    # target by about its own distance. "none" is the paper's literal cost.
    terminal_cost: str = "lqr"
    # Clearance the planner keeps from every obstacle it knows, m.
    safety_margin_m: float = 0.02
    # Bound on the planned roll and pitch, rad (soft, like the speed limits,
    # on every predicted state). The paper states none; a carried box stays
    # near level, and the Z-Y-X angles are singular at pitch ±90 deg.
    max_tilt_rad: float = 0.5
    # Weight of the inferred obstacle zone penalty I_O (equation (6)) in the cost.
    io_weight: float = 1.0
    # The model the plan predicts with: "driven", what the robot's wrench
    # moves (robot.arm.driven: the object, or under the bench's admittance the
    # object with the admittance's virtual mass and dampers); "object",
    # equation (1) of the object alone, whatever the arm renders (docs/mpc.md).
    model: str = "driven"
    # Wall-clock budget of one MPC update, s; over it the fallback is used.
    # Applied in real time only (cotransport run --realtime or --live): in
    # simulation the planner's budget is DAQP's iteration limit, so that the
    # same seed gives the same run whatever the machine's load.
    solve_time_budget_s: float = 0.04

    shorthands: typing.ClassVar[dict] = {
        "default": {},
        "paper": {"terminal_cost": "none", "speed_limit_m_per_s": None, "angular_speed_limit_rad_per_s": None,
                  "force_rate_limit_N_per_s": None, "torque_rate_limit_Nm_per_s": None}}

    def problems(self):
        if self.model not in ("driven", "object"):
            yield "model", f"must be 'driven' or 'object', got {self.model!r}"
        if self.terminal_cost not in ("lqr", "none"):
            yield "terminal_cost", f"must be 'lqr' or 'none', got {self.terminal_cost!r}"
        if not self.horizon >= 1:
            yield "horizon", f"must be >= 1, got {self.horizon}"
        for key in ("solve_time_budget_s", "Q_s_position_unit_m", "Q_s_angle_unit_deg", "max_tilt_rad"):
            if not getattr(self, key) > 0:
                yield key, f"must be > 0, got {getattr(self, key)}"
        for key in ("speed_limit_m_per_s", "angular_speed_limit_rad_per_s", "force_rate_limit_N_per_s",
                    "torque_rate_limit_Nm_per_s"):
            if getattr(self, key) is not None and not getattr(self, key) > 0:
                yield key, f"must be > 0 or null (none), got {getattr(self, key)}"
        for key in ("safety_margin_m", "io_weight"):
            if not getattr(self, key) >= 0:
                yield key, f"must be >= 0, got {getattr(self, key)}"
        for key, positive in (("Q_s", False), ("Q_i", True)):
            values = getattr(self, key)
            if len(values) != 6:
                yield key, f"expected 6 numbers, got {len(values)}"
            elif not all(v > 0 if positive else v >= 0 for v in values):
                yield key, ("must be > 0 (Q_i is positive definite)" if positive
                            else "must be >= 0 (Q_s is positive semidefinite)")

    def _rate_limit(self, Ts: float):
        """The planned wrench's largest change in one Ts, (6,), or None for none."""
        if self.force_rate_limit_N_per_s is None or self.torque_rate_limit_Nm_per_s is None:
            return None
        return Ts * np.repeat([self.force_rate_limit_N_per_s, self.torque_rate_limit_Nm_per_s], 3)

    def settings(self, task: "TransportTask") -> "MpcSettings":
        """Problem (2) for a task, in SI units, with its terminal cost and the
        route from the start."""
        Ts, half = task.time_step_s, task.half_size
        lower, upper = task.obstacles.workspace_lower, task.obstacles.workspace_upper
        driven = task.params if self.model == "object" or task.driven_params is None else task.driven_params
        settings = MpcSettings(
            params=driven, time_step_s=Ts, horizon=self.horizon,
            Q_s=np.asarray(self.Q_s, float) / np.repeat(
                [self.Q_s_position_unit_m ** 2, np.radians(self.Q_s_angle_unit_deg) ** 2], 3),
            Q_i=np.asarray(self.Q_i, float), target=task.target, u_max=task.u_r_max + task.u_h_max,
            obstacles=task.robot_known(with_workspace=True), half_size=half, safety_margin=self.safety_margin_m,
            human_grasp_O=np.asarray(task.human_grasp_O, float), io_weight=self.io_weight,
            speed_limit=_or_inf(self.speed_limit_m_per_s), angular_speed_limit=_or_inf(self.angular_speed_limit_rad_per_s),
            max_tilt=min(self.max_tilt_rad, _MAX_PLANNED_TILT_RAD),
            rate_limit=self._rate_limit(Ts),
            route_margin=self.safety_margin_m + _ROUTE_EXTRA_CLEARANCE_M,
            route_z_range=(lower[2] + half[2] + _ROUTE_HEIGHT_CLEARANCE_M,
                           upper[2] - half[2] - _ROUTE_HEIGHT_CLEARANCE_M))
        if self.terminal_cost == "lqr":
            settings = dc.replace(settings, terminal_P=lqr_terminal_cost(settings))
        return dc.replace(settings, route=settings.route_from(task.start[0:3]))


@dc.dataclass(frozen=True)
class MpcSettings:
    """Everything problem (2) needs, in SI units."""

    params: RigidBodyParameters
    time_step_s: float  # Ts, the planner's period and the plan's step, s
    horizon: int
    Q_s: np.ndarray  # (6,) on x, y, z (per m²), roll, pitch, yaw (per rad²)
    Q_i: np.ndarray  # (6,) on F (per N²), tau (per (N·m)²)
    target: np.ndarray  # (12,) S_tar
    u_max: np.ndarray  # (6,) half-widths of U^r (+) U^h
    obstacles: ObstacleSet  # C_r and the workspace faces, as boxes and walls
    half_size: np.ndarray  # (3,) of the object
    safety_margin: float  # clearance kept from every obstacle, m
    human_grasp_O: np.ndarray  # (3,) the human's grasp point in O, m
    io_weight: float  # weight of the I_O term
    speed_limit: float  # |v_W,i| <= this on every predicted state, m/s (soft; inf: none)
    angular_speed_limit: float  # |w_B,i| <= this, rad/s (soft; inf: none)
    max_tilt: float  # |roll|, |pitch| <= this on every predicted state, rad (soft)
    rate_limit: np.ndarray | None  # (6,) |u_k - u_{k-1}| per step, N and N·m; None: free
    rows_per_stage: int = 8
    activation_distance_m: float = 0.30
    slack_weight: float = 1e8
    points_O: np.ndarray | None = None  # sample points in O; default: 26 surface points
    terminal_P: np.ndarray | None = None  # (12, 12) terminal cost S_N' P S_N, or None
    route: np.ndarray | None = None  # (k, 3) waypoints over robot-known boxes, ending at the target
    route_margin: float = 0.05  # the route's clearance from the boxes, m
    route_z_range: tuple = (-np.inf, np.inf)  # heights the route's detours may use, m

    @property
    def time_step(self) -> float:
        """``time_step_s`` by its former name, which studies/bench.py and
        studies/peers.py still read (to go when they read ``time_step_s``)."""
        return self.time_step_s

    def route_from(self, position) -> np.ndarray | None:
        """Waypoints from ``position`` over (or under) the boxes of C_r to the
        target (:func:`route_over_boxes`), the position itself left out; None
        without boxes."""
        if not self.boxes:
            return None
        return route_over_boxes(position, self.target[0:3], self.boxes, self.half_size,
                                margin=self.route_margin, z_range=self.route_z_range, shrink_near_goal=True)[1:]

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
        """The box obstacles of C_r: ``BOX_ROWS`` separating-axis rows per stage each."""
        return [o for o in self.obstacles.all if o.kind == "box"]

    @functools.cached_property
    def half_spaces(self) -> ObstacleSet:
        """The walls of C_r and the workspace faces: rows on the sample points."""
        return ObstacleSet([o for o in self.obstacles.all if o.kind != "box"])

    @property
    def obstacle_rows_per_stage(self) -> int:
        return self.rows_per_stage + BOX_ROWS * len(self.boxes)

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
    # Wall time of each part of the update, s (FastMpc: see FAST_UPDATE_PARTS).
    timings: dict = dc.field(default_factory=dict)
    # FastMpc: the QP's multipliers per kind of row, which the next update's
    # QP starts from (shifted by one stage, as the plan); None: none.
    duals: dict | None = None
    # The soft constraints' slacks, summed (m, m/s, rad: their excess over
    # the horizon); 0 where every one is met, nan where not known.
    slack: float = np.nan


class Planner(typing.Protocol):
    """What :class:`~cotransport.systems.mpc.system.MpcPlanner` calls: one
    solve of problem (2) per tick. ``FastMpc``, ``SparseMpc`` and
    ``ReferencePlanner`` implement it; so does the planner any registered
    planner config (``controller.planner``) makes."""

    settings: MpcSettings

    def solve(self, S: np.ndarray, previous: Plan | None = None,
              inferred_points: np.ndarray | None = None, target: np.ndarray | None = None,
              u_previous: np.ndarray | None = None) -> Plan:
        """Plan from state S: ``previous`` is the last plan (the warm start, kept
        by the caller in its Context), ``inferred_points`` the (k, 3) virtual
        obstacle points of equation (6), ``target`` the S_tar to track (a route
        waypoint; None: ``settings.target``), ``u_previous`` the wrench applied
        last (for the rate limit; None: free)."""
        ...


def lqr_terminal_cost(settings: MpcSettings) -> np.ndarray:
    """P of the discrete-time LQR for the model linearised at rest at the target.

    Q is Qs (zero on the velocities: detectable through the positions), R is Q_i.
    """
    from pydrake.systems.controllers import DiscreteTimeLinearQuadraticRegulator
    _, A, B = discrete_step_with_jacobians(settings.target[None], np.zeros((1, 6)),
                                           settings.time_step_s, settings.params)
    _, P = DiscreteTimeLinearQuadraticRegulator(A[0], B[0], settings.Qs_full, np.diag(settings.Q_i))
    return 0.5 * (P + P.T)


def wrapped_target(settings: MpcSettings, S: np.ndarray, target=None) -> np.ndarray:
    target = (settings.target if target is None else target).copy()
    target[3:6] = S[3:6] + (target[3:6] - S[3:6] + np.pi) % (2 * np.pi) - np.pi
    return target


def plan_cost(settings: MpcSettings, S0, u, x, inferred_points=None, target=None) -> float:
    """The true (nonlinear) cost of problem (2) of a plan, for comparisons."""
    target = wrapped_target(settings, S0, target)
    e = x[1:] - target
    cost = float(np.einsum("ki,ij,kj->", e, settings.Qs_full, e)
                 + np.einsum("ki,i,ki->", u, settings.Q_i, u))
    if settings.terminal_P is not None:
        cost += float(e[-1] @ settings.terminal_P @ e[-1])
    if inferred_points is not None and len(inferred_points):
        H = human_points(settings, x[1:])
        d = np.linalg.norm(H[:, None, :] - inferred_points[None, :, :], axis=2)
        cost += settings.io_weight * float(np.sum(1.0 / np.maximum(d, 1e-6)))
    return cost


def plan_violation(settings: MpcSettings, x: np.ndarray) -> float:
    """Largest penetration (m) of any sample point into any robot-known obstacle
    or out of the workspace along the plan (<= 0: none); the margin is not counted."""
    P = points_W(settings, x)  # (K, m, 3)
    d, _, _ = settings.obstacles.distances(P.reshape(-1, 3))
    return float(-np.min(d)) if d.size else -np.inf


def plan_overlap(settings: MpcSettings, x: np.ndarray) -> float:
    """The deepest overlap (m; <= 0: none) of the object at the states x with
    any obstacle of problem (2): a box by its separating-axis depth, a wall
    or workspace face by the deepest corner (exact for the object's box,
    where :func:`plan_violation`'s sample points miss an edge cutting a thin
    box); the margin not counted."""
    return max(float(np.max(object_box_penetrations(x, settings.half_size, o))) for o in settings.obstacles.all)


def points_W(settings: MpcSettings, x: np.ndarray) -> np.ndarray:
    R, _ = rotation_matrices_and_partials(x[:, 3:6])
    return x[:, None, 0:3] + np.einsum("kij,mj->kmi", R, settings.sample_points_O)


def human_points(settings: MpcSettings, x: np.ndarray) -> np.ndarray:
    R, _ = rotation_matrices_and_partials(x[:, 3:6])
    return x[:, 0:3] + R @ settings.human_grasp_O

