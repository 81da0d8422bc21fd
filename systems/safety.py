"""The safety layer: the smallest change of the robot's wrench that keeps the
object, for ever, out of everything the robot knows and inside the
workspace, whatever the human does within U^h (forces and torques).

``controller.safety_filter`` picks it: :class:`NoSafetyFilterConfig`
(``none``) passes the policy's wrench through, the paper's literal
controller; :class:`BrakingBarrierConfig` (``barrier``, the default) is the
certified filter. Every ``time_step_s`` (2 ms: a UR5e controller's 500 Hz,
a whole fraction of the planner's Ts) it keeps a *certificate*
(:mod:`cotransport.systems.certificate`): a box of the object's centre and a
corridor of its attitude, free of every robot-known box and wall and of the
workspace's outside, inside which the object provably stays against every
wrench of U^h if the robot keeps each of six one-axis intervals
(:mod:`cotransport.systems.corridor`). Of the previous certificate (which
always still holds) and a fresh one built around the object's reach, it
enforces the one that changes the policy's wrench least, by clipping each
axis: the Euclidean projection onto the intervals. The argument, its
assumptions and what lies outside it: ``docs/safety.md``.

Sensing: the filter reads only the object's state (the arm's joints); the
human's wrench enters as the worst case of U^h, so no wrist reading (bias,
noise, delay, dropout, freeze, NaN) changes what it allows.

Ports of :class:`SafetyFilter`: ``object_state`` (12, sampled at its period),
``nominal_robot_wrench`` (6, the policy's u^r: force W N, torque O N·m) in;
``robot_wrench`` (6, in U^r, finite) and ``status`` (``SafetyStatus``) out.
"""

import dataclasses as dc
import math
import typing

import numpy as np
from pydrake.common.containers import namedview
from pydrake.common.value import Value
from pydrake.systems.framework import LeafSystem, ValueProducer

from cotransport.systems import safety_kernels as kernels
from cotransport.systems.certificate import Axes, Certificate, Geometry, make_axes, speed_requirement
from cotransport.systems.obstacles import box_corners, box_separation_and_gradient
from cotransport.systems.rotations import rotation_matrices_and_partials, rotation_matrix_WB

SAFETY_STATUS_NAMES = ("active", "min_barrier_m", "binding_constraint", "feasible", "speed_capped",
                       "correction_N", "preventable", "fresh")
SafetyStatus = namedview("SafetyStatus", SAFETY_STATUS_NAMES)
"""Named entries of the filter's ``status`` port: active (1 when it changed the
policy's wrench), the smallest gap to a robot-known obstacle or the
workspace's boundary left beyond the margin after the worst-case stop (m),
the axis it changed most (0-2 world x, y, z; 3-5 body roll, pitch, yaw; -1
none), feasible (1 while a certificate holds the object: the guarantee
applies from here on), speed_capped (1 when a speed row bound the force),
the size of the force's change (N), preventable (0 when provably no robot
within U^r could keep the object safe from this state: see
:func:`kernels.preventable`), fresh (1 when this period's certificate is new)."""

# The fresh certificate leaves room for where the policy's wrench takes the
# object within this, s (a few planner periods).
LOOKAHEAD_S = 0.3
# The attitude corridor's largest half-width, rad: the disturbance bound's
# kinematic coupling terms are evaluated for it (certificate.rotation_disturbance).
PHI_MAX_RAD = 0.015


@dc.dataclass
class NoSafetyFilterConfig:
    """``controller.safety_filter: !NoSafetyFilterConfig {}`` (shorthand ``none``):
    no safety layer, and the paper's literal policy (7) (its follower branch
    adds K1 u^h; no release detection)."""

    name: typing.ClassVar[str] = "none"

    def problems(self):
        return ()


@dc.dataclass
class BrakingBarrierConfig:
    """``controller.safety_filter: !BrakingBarrierConfig {...}`` (shorthand
    ``barrier``, the default): the braking-distance barrier of the module doc,
    a speed bound, an admittance in the policy's follower branch, the
    detection of a released object and trust that sees persistent
    opposition (:mod:`cotransport.systems.arbitration`)."""

    # The filter's period, s: a whole fraction of controller.time_step. The
    # room it needs near an obstacle grows with its square (docs/safety.md):
    # at 2 ms (a UR5e's 500 Hz) 0.23 mm of corridor and 0.8 mm of rotation
    # allowance against the default U^h; at 12.5 ms 9 mm and 22 mm.
    time_step_s: float = 0.002
    # The object's speed bound, m/s: each world axis within this / sqrt(3).
    # At most 1 m/s; ISO 10218-1's 250 mm/s is what the planner itself keeps.
    max_speed_m_per_s: float = 1.0
    # The clearance the barrier keeps from every obstacle the robot knows, m
    # (the planner keeps controller.safety_margin_m, 20 mm, on its own).
    margin_m: float = 0.005
    # Keep the object inside the workspace X too (its six faces).
    guard_workspace: bool = True
    # The bound on the attitude's rate per body axis, rad/s; at least what the
    # rows can keep against U^h's torque in one period (problems() names it).
    max_angular_speed_rad_per_s: float = 1.0
    # The follower branch of policy (7) renders an admittance: the robot adds
    # K1 u^h minus (1 + K1) times this damping times the object's velocity,
    # so that the pair feels a virtual mass M / (1 + K1) with a damper, and a
    # released object comes to rest (time constant M / ((1 + K1) D), 0.25 s
    # for the defaults). N·s/m and N·m·s/rad. UR's admittance example damps
    # 12.5 N·s/m on an 11 kg virtual mass (1.1 /s); ours, 4 /s, stops a
    # released object within 1.5 s from the speed bound, while the trust
    # policy, whose follower branch carries (1 - alpha) of it, keeps most of
    # its pace (the default scene: 4.35 s to the target against 3.8 s without
    # the layer; 40 N·s/m took 5.35 s).
    follower_damping_Ns_per_m: float = 20.0
    follower_rot_damping_Nms_per_rad: float = 0.5
    # Release: a measured human force below release_force_N for
    # release_after_s while the plan expects a human share p u* of at least
    # release_expected_share_N is a hand that let go, not a disagreeing
    # human (a missing share of 4 N lowers trust (5) by 0.13); the robot
    # then brings it to rest. 1 N is about three times what an empty wrist reads
    # (0.2 N of sensor noise per axis, 0.1 N of tremor), and below what the
    # project's follower supplies while it accelerates (1.3-1.9 N); UR's
    # force-mode dead band, 2 N, would take that follower for a released
    # object. 0.5 s is longer than the slowest triggered reaction (320 ms,
    # Crago, Houk & Hasan 1976) plus the rise of a voluntary force (~0.1 s).
    # Released, the robot brings the object to rest with this time constant
    # (0.25 s: from the speed bound to under 1 mm/s in 1.5 s) and holds it
    # for release_hold_s; still quiet after that, it carries on with all of u*
    # (a partner who follows without pushing reads as quiet too). Release
    # detection is for liveness, not safety: a false release stops the object
    # for a while, still inside the barrier.
    release_force_N: float = 1.0
    release_expected_share_N: float = 4.0
    release_after_s: float = 0.5
    release_rest_time_constant_s: float = 0.25
    release_hold_s: float = 1.5
    # A hand felt this long after a release is a partner again (its next quiet
    # wrist a new release); until then a quiet wrist is a passive hand, which
    # the robot carries on without braking again, s.
    release_rearm_s: float = 2.0
    # Trust that sees persistent opposition (arbitration.OppositionMemory):
    # the human's push against the plan's force, integrated over an
    # exponential window of trust_opposition_window_s, takes alpha to 0 at
    # trust_opposition_impulse_Ns (a steady 3 N against the plan: the
    # deadlocks of the study ended with 3 to 6 N; the sensor's 0.2 N of noise
    # costs 0.07 of alpha). 2 s is four times the release's 0.5 s and well
    # inside the 8 s after which a run is called stalled. 0 switches it off.
    trust_opposition_window_s: float = 2.0
    trust_opposition_impulse_Ns: float = 6.0

    name: typing.ClassVar[str] = "barrier"

    def problems(self):
        if not 0 < self.max_speed_m_per_s <= 1.0:
            yield "max_speed_m_per_s", f"must be in (0, 1] m/s, got {self.max_speed_m_per_s}"
        for key in ("margin_m", "follower_damping_Ns_per_m", "follower_rot_damping_Nms_per_rad",
                    "trust_opposition_window_s"):
            if not getattr(self, key) >= 0:
                yield key, f"must be >= 0, got {getattr(self, key)}"
        for key in ("time_step_s", "max_angular_speed_rad_per_s", "release_force_N", "release_expected_share_N",
                    "release_after_s", "release_rest_time_constant_s", "release_hold_s", "release_rearm_s",
                    "trust_opposition_impulse_Ns"):
            if not getattr(self, key) > 0:
                yield key, f"must be > 0, got {getattr(self, key)}"


@dc.dataclass(frozen=True)
class BarrierSettings:
    """What the filter needs, SI units, world frame W."""

    time_step: float  # Ts, s
    mass: float  # kg
    inertia_diagonal: np.ndarray  # (3,) kg·m²
    gravity_W: np.ndarray  # (3,) m/s²
    u_r_max: np.ndarray  # (6,) U^r half-widths, N and N·m
    u_h_max: np.ndarray  # (6,) U^h half-widths
    half_size: np.ndarray  # (3,) the object's, m
    walls: tuple  # robot-known walls (Obstacle)
    boxes: tuple  # robot-known boxes (Obstacle)
    workspace_lower: np.ndarray | None  # (3,) or None: the workspace is not guarded
    workspace_upper: np.ndarray | None
    margin: float  # m
    max_speed: float  # m/s (norm)
    max_angular_speed: float  # rad/s per body axis

    @property
    def constraint_count(self) -> int:
        return len(self.walls) + len(self.boxes) + (6 if self.workspace_lower is not None else 0)


@dc.dataclass(frozen=True)
class FilterSettings:
    """The certified filter's problem (built once from :class:`BarrierSettings`)."""

    axes: Axes
    geometry: Geometry
    mass: float
    inertia: np.ndarray  # (3,) kg·m²
    gravity_W: np.ndarray  # (3,) m/s²
    u_r_max: np.ndarray  # (6,)
    u_h_max: np.ndarray  # (6,)
    phi_max: float  # rad
    time_step: float  # s


def filter_settings(s: BarrierSettings) -> FilterSettings:
    geometry = Geometry(
        box_centres=np.array([o.center for o in s.boxes], float).reshape(-1, 3),
        box_halves=np.array([o.half_size for o in s.boxes], float).reshape(-1, 3),
        wall_points=np.array([o.point for o in s.walls], float).reshape(-1, 3),
        wall_normals=np.array([o.normal for o in s.walls], float).reshape(-1, 3),
        workspace_lower=None if s.workspace_lower is None else np.asarray(s.workspace_lower, float),
        workspace_upper=None if s.workspace_upper is None else np.asarray(s.workspace_upper, float),
        margin=float(s.margin), half_size=np.asarray(s.half_size, float))
    axes = make_axes(s.mass, s.inertia_diagonal, s.gravity_W, s.u_r_max, s.u_h_max, s.time_step, s.max_speed,
                     s.max_angular_speed, PHI_MAX_RAD)
    return FilterSettings(axes, geometry, float(s.mass), np.asarray(s.inertia_diagonal, float),
                          np.asarray(s.gravity_W, float), np.asarray(s.u_r_max, float), np.asarray(s.u_h_max, float),
                          PHI_MAX_RAD, float(s.time_step))


def settings_problems(settings: FilterSettings):
    """(field, message) for settings under which no certificate can exist:
    a rate bound below what the rows can keep, a human stronger than the robot."""
    needed = speed_requirement(settings.axes)
    names = ("x", "y", "z", "roll", "pitch", "yaw")
    for i in range(3, 6):
        if needed[i] > settings.axes.speed[i]:
            yield ("max_angular_speed_rad_per_s", f"must be >= {needed[i]:.2f} rad/s at time_step_s "
                   f"{settings.time_step} s: in one period U^h's torque changes the {names[i]} rate by that much")
    if needed[0] > settings.axes.speed[0]:
        yield "max_speed_m_per_s", f"must be >= {np.sqrt(3) * needed[0]:.2f} m/s at time_step_s {settings.time_step} s"


@dc.dataclass(frozen=True)
class Decision:
    wrench: np.ndarray  # (6,) the robot's, after the filter
    status: np.ndarray  # SafetyStatus
    certificate: Certificate | None  # the one enforced (kept for the next period)


def decide(settings: FilterSettings, S, nominal, previous: Certificate | None) -> Decision:
    """One period of the filter at state S for the policy's wrench ``nominal``
    (see the module doc), given the certificate of the last period."""
    a, g = settings.axes, settings.geometry
    k = len(g.box_centres)
    if previous is None:
        prev = (np.zeros((2, 3)), np.eye(3), np.zeros((2, 3)), np.zeros((k, 3)), False)
    else:
        prev = (np.array([previous.lower, previous.upper]), previous.R_ref,
                np.array([previous.phi_lower, previous.phi_upper]), previous.separations, True)
    guard = g.workspace_lower is not None
    wrench, status, box, R_ref, phi, sep, held = kernels.decide(
        np.asarray(S, float), np.asarray(nominal, float), *prev, a.lo, a.hi, a.delta, a.speed, a.min_width,
        a.time_step, settings.phi_max, settings.mass, settings.inertia, settings.gravity_W, settings.u_r_max,
        settings.u_h_max, g.workspace_lower if guard else np.zeros(3), g.workspace_upper if guard else np.zeros(3),
        guard, g.wall_points, g.wall_normals, g.box_centres, g.box_halves, g.margin, g.half_size, g.corner_radii,
        LOOKAHEAD_S)
    certificate = Certificate(box[0].copy(), box[1].copy(), R_ref.copy(), phi[0].copy(), phi[1].copy(),
                              sep.copy()) if held else None
    return Decision(wrench, status, certificate)


def pack(certificate: Certificate | None, boxes: int) -> np.ndarray:
    """A certificate as the filter's discrete state: [held, lower (3), upper
    (3), R_ref (9, row-major), phi_lower (3), phi_upper (3), separations (3 k)]."""
    if certificate is None:
        out = np.zeros(22 + 3 * boxes)
        out[7:16] = np.eye(3).ravel()
        return out
    return np.concatenate([[1.0], certificate.lower, certificate.upper, certificate.R_ref.ravel(),
                           certificate.phi_lower, certificate.phi_upper, certificate.separations.ravel()])


def unpack(x: np.ndarray, boxes: int) -> Certificate | None:
    if x[0] < 0.5:
        return None
    return Certificate(x[1:4].copy(), x[4:7].copy(), x[7:16].reshape(3, 3).copy(), x[16:19].copy(),
                       x[19:22].copy(), x[22:22 + 3 * boxes].reshape(boxes, 3).copy())


class SafetyFilter(LeafSystem):
    """The certified safety layer (see the module doc).

    Input ports:
        object_state (12): S sampled at the filter's period (see object_dynamics).
        nominal_robot_wrench (6): the policy's u^r (force W N, torque O N·m).
    Output ports:
        robot_wrench (6): the filtered u^r, in U^r and finite.
        status (8): ``SafetyStatus``.

    Memory (discrete state, :func:`pack`): the certificate kept. The outputs
    are the decision on the inputs and the memory; at each period the memory
    takes the certificate of the decision that acted over the period that
    ends (its inputs are still held then), as the arbiter's memory does.
    """

    def __init__(self, settings: BarrierSettings):
        super().__init__()
        self._barrier = settings
        self._settings = filter_settings(settings)
        self._boxes = len(self._settings.geometry.box_centres)
        self._state_port = self.DeclareVectorInputPort("object_state", 12)
        self._nominal_port = self.DeclareVectorInputPort("nominal_robot_wrench", 6)
        self._memory = self.DeclareDiscreteState(pack(None, self._boxes))
        empty = Decision(np.zeros(6), np.zeros(len(SAFETY_STATUS_NAMES)), None)
        self._decision = self.DeclareCacheEntry(
            "decision", ValueProducer(allocate=Value(empty).Clone, calc=lambda c, v: v.set_value(self._decide(c))),
            {self.all_input_ports_ticket(), self.discrete_state_ticket(self._memory)})
        decided = {self._decision.ticket()}
        self.DeclareVectorOutputPort("robot_wrench", 6, lambda c, o: o.SetFromVector(self._decision.Eval(c).wrench),
                                     prerequisites_of_calc=decided)
        self.DeclareVectorOutputPort("status", len(SAFETY_STATUS_NAMES),
                                     lambda c, o: o.SetFromVector(self._decision.Eval(c).status),
                                     prerequisites_of_calc=decided)
        self.DeclarePeriodicDiscreteUpdateEvent(self._settings.time_step, 0.0, self._remember)

    @property
    def settings(self) -> BarrierSettings:
        return self._barrier

    @property
    def filter_settings(self) -> FilterSettings:
        return self._settings

    def certificate(self, context) -> Certificate | None:
        """The certificate the filter keeps in ``context``."""
        return unpack(context.get_discrete_state(self._memory).get_value(), self._boxes)

    def _decide(self, context) -> Decision:
        return decide(self._settings, self._state_port.Eval(context), self._nominal_port.Eval(context),
                      self.certificate(context))

    def _remember(self, context, discrete_state):
        if context.get_time() <= 0.0:
            return  # no decision has acted yet
        discrete_state.set_value(self._memory, pack(self._decision.Eval(context).certificate, self._boxes))


# ----------------------------------------------------------------------------
# One constraint at a time (the campaign's targets and its judge)
# ----------------------------------------------------------------------------

@dc.dataclass(frozen=True)
class Constraint:
    """One robot-known constraint seen alone along a direction n."""

    label: str
    n: np.ndarray  # (3,) unit, W, from the object toward the obstacle
    gap: float  # the object's gap along n, m
    barrier: float  # the gap less the margin and the stop against the worst push along n, m
    preventable: bool  # U^r can out-brake U^h along n


def barrier_constraints(settings: BarrierSettings, S: np.ndarray) -> list:
    """Each workspace face, robot-known wall and robot-known box alone (a box
    along its best separating axis), with the braking barrier along n of a
    robot that brakes along n as hard as U^r allows against U^h's worst push
    along it. The filter does not use these (it keeps all at once): they
    name the campaign's push directions and judge whether a single
    violated constraint was preventable."""
    s = settings
    R = rotation_matrix_WB(S[3:6])
    corners = S[0:3] + box_corners(s.half_size) @ R.T
    lo, hi = corners.min(axis=0), corners.max(axis=0)
    eye = np.eye(3)
    directions = []
    if s.workspace_lower is not None:
        for i in range(3):
            directions.append((f"workspace_{'xyz'[i]}+", eye[i], float(s.workspace_upper[i] - hi[i])))
            directions.append((f"workspace_{'xyz'[i]}-", -eye[i], float(lo[i] - s.workspace_lower[i])))
    for o in s.walls:
        directions.append((o.name, o.normal, -float(np.max((corners - o.point) @ o.normal))))
    if s.boxes:
        Rb, dRb = rotation_matrices_and_partials(S[None, 3:6])
    for o in s.boxes:
        gap, _, axis = box_separation_and_gradient(S[None], s.half_size, o, dRb, Rb)
        n = -axis[0] / max(np.linalg.norm(axis[0]), 1e-12)
        directions.append((o.name, n, float(gap[0])))
    v_W = R @ S[6:9]
    out = []
    for label, n, gap in directions:
        n_abs = np.abs(n)
        a_b = (float(n_abs @ (s.u_r_max[0:3] - s.u_h_max[0:3])) - s.mass * float(s.gravity_W @ n)) / s.mass
        approach = max(float(n @ v_W), 0.0)
        if a_b <= 0:
            barrier = -np.inf if approach > 0 else gap - s.margin
        else:
            barrier = gap - s.margin - approach ** 2 / (2 * a_b)
        out.append(Constraint(label, np.asarray(n, float), gap, barrier, a_b > 0))
    return out
