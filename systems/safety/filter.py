"""The safety layer: the smallest change of the robot's wrench that keeps the
object, for ever, out of everything the robot knows and inside the
workspace, whatever the human does within U^h (forces and torques).

``controller.safety_filter`` picks it: :class:`NoSafetyFilterConfig`
(``none``) passes the policy's wrench through, the paper's literal
controller; :class:`BrakingBarrierConfig` (``barrier``, the default) is the
certified filter. Every ``time_step_s`` (2 ms: a UR5e controller's 500 Hz,
a whole fraction of the planner's Ts) it keeps a *certificate*
(:mod:`cotransport.systems.safety.certificate`): a box of the object's centre and a
corridor of its attitude, free of every robot-known box and wall and of the
workspace's outside, inside which the object provably stays against every
wrench of U^h if the robot keeps each of six one-axis intervals
(:mod:`cotransport.systems.safety.corridor`). Of the previous certificate (which
always still holds) and a fresh one built around the object's reach, it
enforces the one that changes the policy's wrench least, by clipping each
axis: the Euclidean projection onto the intervals. The argument, its
assumptions and what lies outside it: ``docs/safety.md``.

Sensing: the filter reads only the object's state (the arm's joints); the
human's wrench enters as the worst case of U^h, so no wrist reading (bias,
noise, delay, dropout, freeze, NaN) changes what it allows.

Ports of :class:`SafetyFilter`: ``object_state`` (12, read at its ticks),
``nominal_robot_wrench`` (6, the policy's u^r: force W N, torque O N·m) in;
``robot_wrench`` (6, in U^r, finite) and ``status`` (``SafetyStatus``) out.

The filter is made for a task and an arm (``BrakingBarrierConfig.make(task,
limits)``, :class:`CertifiedFilter`): with the idealised arm it runs as
:class:`SafetyFilter` after the policy; with an arm whose joints certify less
than U^r (the UR5e as a plant) its settings are the arm's certified wrench
boxes, its loop period and bounds, and the region its capability holds in,
and the arm runs its decision (:class:`CertifiedStep`) in its own loop, on
its admittance's virtual object (``docs/safety.md``).
"""

import dataclasses as dc
import functools
import math
import typing

import numpy as np
from pydrake.common.containers import namedview
from pydrake.systems.framework import LeafSystem

from cotransport.systems.interfaces import ArmLimits, FilterPorts, TransportTask
from cotransport.systems.safety import kernels
from cotransport.systems.safety.certificate import Axes, Certificate, Geometry, make_axes, speed_requirement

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
# The filter's shortest period, s (BrakingBarrierConfig.problems).
MIN_TIME_STEP_S = 5e-4
# The attitude corridor's largest half-width, rad: the disturbance bound's
# kinematic coupling terms are evaluated for it (certificate.rotation_disturbance).
PHI_MAX_RAD = 0.015
# The largest tilt bound a scenario may set, rad (cos 1.5 = 0.07, far from the
# simulator's Euler-angle stop at cos(pitch) = 0.01).
MAX_TILT_RAD = 1.5


@dc.dataclass
class NoSafetyFilterConfig:
    """``controller.safety_filter: !NoSafetyFilterConfig {}`` (shorthand ``none``):
    no safety layer, the policy's wrench goes to the robot (with
    ``controller.arbiter: paper``, the paper's literal controller)."""

    name: typing.ClassVar[str] = "none"

    def problems(self):
        return ()

    def period_s(self, time_step: float) -> float:
        return time_step

    def task_problems(self, task: TransportTask):
        return ()

    def certified_scale(self, task: TransportTask, limits: ArmLimits) -> float:
        return 0.0  # the paper's literal controller guarantees nothing against U^h

    def make(self, task: TransportTask, limits: ArmLimits) -> "Unfiltered":
        return Unfiltered()


class Unfiltered:
    """No filter (``NoSafetyFilterConfig.make``): the policy's wrench goes to
    the object and the arm."""

    workspace = None
    step = None

    def add_to(self, builder, object_state, robot_wrench: tuple) -> FilterPorts:
        return FilterPorts(nominal_robot_wrench=tuple(robot_wrench), robot_wrench=None, status=None)


@dc.dataclass
class BrakingBarrierConfig:
    """``controller.safety_filter: !BrakingBarrierConfig {...}`` (shorthand
    ``barrier``, the default): the certified filter of the module doc, at its
    own period on the object's state at its ticks. System: ``safety_filter``."""

    # The filter's period, s: a whole fraction of controller.time_step. The
    # room it needs near an obstacle grows with its square (docs/safety.md):
    # at 2 ms (a UR5e's 500 Hz) 0.23 mm of corridor and 0.8 mm of rotation
    # allowance against the default U^h; at 12.5 ms 9 mm and 31 mm.
    time_step_s: float = 0.002
    # The object's speed bound, m/s: each world axis within this / sqrt(3).
    # At most 1 m/s; ISO 10218-1's 250 mm/s is what the planner itself keeps.
    max_speed_m_per_s: float = 1.0
    # The clearance the barrier keeps from every obstacle the robot knows, m
    # (the planner keeps controller.mpc.safety_margin_m, 20 mm, on its own).
    margin_m: float = 0.005
    # Keep the object inside the workspace X too (its six faces).
    guard_workspace: bool = True
    # The bound on the attitude's rate per body axis, rad/s; at least what the
    # rows can keep against U^h's torque in one period (loading checks it).
    max_angular_speed_rad_per_s: float = 1.0
    # The largest tilt of the object's body z axis from the vertical, rad: a
    # human's steady torque would otherwise tip the object over (and the
    # Z-Y-X angles are singular at a pitch of 90 deg).
    max_tilt_rad: float = 1.0

    name: typing.ClassVar[str] = "barrier"

    def problems(self):
        if not 0 < self.max_speed_m_per_s <= 1.0:
            yield "max_speed_m_per_s", f"must be in (0, 1] m/s, got {self.max_speed_m_per_s}"
        if not self.margin_m >= 0:
            yield "margin_m", f"must be >= 0, got {self.margin_m}"
        for key in ("max_angular_speed_rad_per_s", "max_tilt_rad"):
            if not getattr(self, key) > 0:
                yield key, f"must be > 0, got {getattr(self, key)}"
        if not self.time_step_s >= MIN_TIME_STEP_S:
            yield "time_step_s", (f"must be >= {MIN_TIME_STEP_S} s (below it the rows' 1 um buffer is as wide "
                                  f"as the corridors they keep), got {self.time_step_s}")
        if not self.max_tilt_rad <= MAX_TILT_RAD:
            yield "max_tilt_rad", (f"must be <= {MAX_TILT_RAD} rad: |pitch| <= tilt, and the simulator stops where "
                                   f"cos(pitch) < 0.01 (89.4 deg), got {self.max_tilt_rad}")

    def period_s(self, time_step: float) -> float:
        return self.time_step_s

    def settings(self, task: TransportTask, limits: ArmLimits = ArmLimits()) -> "BarrierSettings":
        """The filter's settings for a task and an arm: C_r's walls and boxes,
        and the workspace's faces if ``guard_workspace``; the arm's loop
        period, rate and tilt bounds where it gives them (``limits``). With an
        arm whose joints certify less than U^r (``limits.joints``), the wrench
        boxes at :meth:`joint_scale` and the workspace narrowed to the region
        where the joints' capability holds (its bounds are the centre's; the
        filter's bound the whole object)."""
        known = task.obstacles.known_to("robot")
        guard = self.guard_workspace
        s = BarrierSettings(
            time_step_s=_given(limits.loop_period_s, self.time_step_s), mass=task.params.mass,
            inertia_diagonal=np.asarray(task.params.inertia_diagonal, float),
            gravity_W=np.asarray(task.params.gravity_W, float), u_r_max=task.u_r_max, u_h_max=task.u_h_max,
            half_size=task.half_size, walls=tuple(o for o in known.all if o.kind == "wall"),
            boxes=tuple(o for o in known.all if o.kind == "box"),
            workspace_lower=task.obstacles.workspace_lower if guard else None,
            workspace_upper=task.obstacles.workspace_upper if guard else None,
            margin=self.margin_m, max_speed=self.max_speed_m_per_s,
            max_angular_speed=_given(limits.max_angular_speed_rad_per_s, self.max_angular_speed_rad_per_s),
            max_tilt=_given(limits.max_tilt_rad, self.max_tilt_rad))
        if limits.joints is None:
            return s
        u_r, u_h, human = limits.wrench_limits(task, self.joint_scale(task, limits))
        capability = limits.joints.along_the_way()
        lower = np.asarray(capability.region[0], float) - task.half_size
        upper = np.asarray(capability.region[1], float) + task.half_size
        if s.workspace_lower is not None:
            lower, upper = np.maximum(lower, s.workspace_lower), np.minimum(upper, s.workspace_upper)
        return dc.replace(s, u_r_max=np.asarray(u_r, float), u_h_max=np.asarray(u_h, float), workspace_lower=lower,
                          workspace_upper=upper, max_speed=self._max_speed(limits), yaw_band=capability.yaw_band,
                          human_max=np.asarray(human, float), net_wrench=limits.net_wrench)

    def _max_speed(self, limits: ArmLimits) -> float:
        """The speed bound with an arm that gives one: the lower of the two."""
        return min(self.max_speed_m_per_s, _given(limits.max_speed_m_per_s, self.max_speed_m_per_s))

    def joint_scale(self, task: TransportTask, limits: ArmLimits) -> float:
        """The scale of U^h the filter runs with on an arm whose joints certify
        less than U^r: their capability (at most 1), lowered in 5 % steps until
        the rows are feasible with the resulting boxes (at the arm's period and
        rate bound); 0 if none is above 1e-3."""
        scale = min(1.0, limits.joints.along_the_way().scale)
        p = task.params
        period = _given(limits.loop_period_s, self.time_step_s)
        rate = _given(limits.max_angular_speed_rad_per_s, self.max_angular_speed_rad_per_s)
        while scale > 1e-3:
            u_r, u_h, _ = limits.wrench_limits(task, scale)
            if axes_feasible(make_axes(p.mass, p.inertia_diagonal, p.gravity_W, u_r, u_h, period,
                                       self._max_speed(limits), rate, PHI_MAX_RAD)):
                return scale
            scale *= 0.95
        return 0.0

    def make(self, task: TransportTask, limits: ArmLimits) -> "CertifiedFilter":
        return CertifiedFilter(self.settings(task, limits))

    def task_problems(self, task: TransportTask):
        """(field, problem) for settings under which the rows cannot keep
        their speed bounds against this task's U^h (:func:`settings_problems`),
        or under which the object at rest at the start or at the target has no
        certificate (the promise starts at a certified state, and the object
        can arrive only where one holds: docs/safety.md)."""
        settings = filter_settings(self.settings(task))
        found = list(settings_problems(settings))
        if found:
            return found
        for name, S in (("start", task.start), ("target", task.target)):
            at_rest = np.concatenate([np.asarray(S, float)[0:6], np.zeros(6)])
            if not decide(settings, at_rest, np.zeros(6), None).status[kernels.CERTIFIED] > 0.5:
                return [("margin_m", f"no certificate holds the object at rest at the {name}: it is within the "
                         f"filter's standoff (margin_m {1000 * self.margin_m:g} mm, the corridors and the rotation "
                         f"allowance, docs/safety.md) of something the robot knows or of the workspace's faces, "
                         f"or tilted beyond max_tilt_rad ({self.max_tilt_rad:g} rad); move the {name} or lower "
                         f"margin_m")]
        return []

    def certified_scale(self, task: TransportTask, limits: ArmLimits) -> float:
        """The largest lam such that the arm out-brakes lam U^h with the rows
        feasible; 0 when the workspace is not guarded (nothing then keeps the
        object inside it). The idealised arm: U^r against lam U^h (bisection to
        0.03 %). An arm whose joints certify less: :meth:`joint_scale`, or
        their capability when both reach 1."""
        if not self.guard_workspace:
            return 0.0
        if limits.joints is not None:
            scale, capability = self.joint_scale(task, limits), limits.joints.along_the_way().scale
            return capability if capability >= 1.0 and scale >= 1.0 else scale
        s = self.settings(task, limits)

        def ok(lam):
            return axes_feasible(make_axes(s.mass, s.inertia_diagonal, s.gravity_W, s.u_r_max, s.u_h_max * lam,
                                           s.time_step_s, s.max_speed, s.max_angular_speed, PHI_MAX_RAD))
        if not ok(1e-6):
            return 0.0
        low, high = 1e-6, 1.0
        while ok(high) and high < 1e3:
            low, high = high, 2 * high
        for _ in range(12):
            middle = 0.5 * (low + high)
            low, high = (middle, high) if ok(middle) else (low, middle)
        return low


def _given(value, default):
    """An arm's bound where it gives one (``ArmLimits``), else the filter's."""
    return default if value is None else value


@dc.dataclass(frozen=True)
class BarrierSettings:
    """What the filter needs, SI units, world frame W."""

    time_step_s: float  # the filter's period (2 ms by default; not the controllers' Ts), s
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
    max_tilt: float = 1.0  # rad, the body z axis from the vertical
    yaw_band: tuple | None = None  # (lower, upper) rad of the Z-Y-X yaw over every attitude (None: any)
    # The human an arm's loop drives its model with, at most (FilterStep.u_h_max; None: u_h_max).
    human_max: np.ndarray | None = None
    # The arm's loop knows the human's wrench over each period (ArmLimits.net_wrench):
    # the rows decide the net wrench, u_r_max its box, u_h_max the push unknown to them.
    net_wrench: bool = False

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
    time_step_s: float  # the filter's period, s
    max_tilt: float = 1.0  # rad: the body z axis from the vertical, at most
    yaw_centre: float = 0.0  # rad: the yaw band's centre
    yaw_half: float = math.inf  # rad: its half width (inf: any yaw)

    @functools.cached_property
    def decide_arguments(self) -> "DecideArguments":
        """What the compiled :func:`kernels.decide` takes after the state,
        the policy's wrench and the previous certificate, in its order."""
        a, g = self.axes, self.geometry
        guard = g.workspace_lower is not None
        return DecideArguments(
            a.lo, a.hi, a.delta, a.speed, a.min_width, a.time_step_s, self.phi_max, self.mass, self.inertia,
            self.gravity_W, self.u_r_max, self.u_h_max, g.workspace_lower if guard else np.zeros(3),
            g.workspace_upper if guard else np.zeros(3), guard, g.wall_points, g.wall_normals, g.box_centres,
            g.box_halves, g.margin, g.half_size, g.corner_radii, LOOKAHEAD_S, self.max_tilt,
            bool(np.all(a.certified())), self.yaw_centre, self.yaw_half)


class DecideArguments(typing.NamedTuple):
    """The compiled decision's settings, named as :func:`kernels.decide`'s
    parameters after ``has_previous`` (one place that knows its order)."""

    lo: np.ndarray
    hi: np.ndarray
    delta: np.ndarray
    speed: np.ndarray
    min_width: np.ndarray
    T: float
    phi_max: float
    mass: float
    inertia: np.ndarray
    gravity: np.ndarray
    u_r_max: np.ndarray
    u_h_max: np.ndarray
    ws_lower: np.ndarray
    ws_upper: np.ndarray
    guard_workspace: bool
    wall_points: np.ndarray
    wall_normals: np.ndarray
    box_centres: np.ndarray
    box_halves: np.ndarray
    margin: float
    half: np.ndarray
    radii: np.ndarray
    lookahead: float
    max_tilt: float
    axes_certified: bool
    yaw_centre: float
    yaw_half: float


def filter_settings(s: BarrierSettings) -> FilterSettings:
    geometry = Geometry(
        box_centres=np.array([o.center for o in s.boxes], float).reshape(-1, 3),
        box_halves=np.array([o.half_size for o in s.boxes], float).reshape(-1, 3),
        wall_points=np.array([o.point for o in s.walls], float).reshape(-1, 3),
        wall_normals=np.array([o.normal for o in s.walls], float).reshape(-1, 3),
        workspace_lower=None if s.workspace_lower is None else np.asarray(s.workspace_lower, float),
        workspace_upper=None if s.workspace_upper is None else np.asarray(s.workspace_upper, float),
        margin=float(s.margin), half_size=np.asarray(s.half_size, float))
    axes = make_axes(s.mass, s.inertia_diagonal, s.gravity_W, s.u_r_max, s.u_h_max, s.time_step_s, s.max_speed,
                     s.max_angular_speed, PHI_MAX_RAD)
    band = (-math.inf, math.inf) if s.yaw_band is None else s.yaw_band
    return FilterSettings(axes, geometry, float(s.mass), np.asarray(s.inertia_diagonal, float),
                          np.asarray(s.gravity_W, float), np.asarray(s.u_r_max, float), np.asarray(s.u_h_max, float),
                          PHI_MAX_RAD, float(s.time_step_s), float(s.max_tilt),
                          0.0 if s.yaw_band is None else 0.5 * (band[0] + band[1]), 0.5 * (band[1] - band[0]))


def axes_feasible(axes: Axes) -> bool:
    """Whether certificates can exist on these axes: the robot out-brakes the
    disturbance on every axis, the rows keep their speed bounds, and the
    attitude corridors fit within PHI_MAX_RAD."""
    return bool(np.all(axes.certified()) and np.all(speed_requirement(axes) <= axes.speed + 1e-12)
                and np.all(axes.min_width[3:6] * kernels.WIDTH_PAD / 2 <= PHI_MAX_RAD))


def settings_problems(settings: FilterSettings):
    """(field, message) for settings under which the rows cannot keep their
    speed bounds (Theorem 1's condition on c, on every axis)."""
    needed = speed_requirement(settings.axes)
    names = ("x", "y", "z", "roll", "pitch", "yaw")
    for i in range(6):
        if not needed[i] <= settings.axes.speed[i]:
            if i < 3:
                yield ("max_speed_m_per_s", f"must be >= {math.sqrt(3) * needed[i]:.3f} m/s at time_step_s "
                       f"{settings.time_step_s} s: in one period the worst push changes the {names[i]} speed by that "
                       f"much over sqrt(3)")
            else:
                yield ("max_angular_speed_rad_per_s", f"must be >= {needed[i]:.2f} rad/s at time_step_s "
                       f"{settings.time_step_s} s: in one period U^h's torque changes the {names[i]} rate by that much")
            return


@dc.dataclass(frozen=True)
class Decision:
    wrench: np.ndarray  # (6,) the robot's, after the filter
    status: np.ndarray  # SafetyStatus
    certificate: Certificate | None  # the one enforced (kept for the next period)


# The human's wrench of a step that knows none (kernels.decide_packed's ``known``, unread
# without the net wrench); writable, as every known wrench is: one compiled signature.
_NO_DISTURBANCE = np.zeros(6)


def decide(settings: FilterSettings, S, nominal, previous: Certificate | None) -> Decision:
    """One period of the filter at state S for the policy's wrench ``nominal``
    (see the module doc), given the certificate of the last period."""
    boxes = len(settings.geometry.box_centres)
    memory = pack(previous, boxes)
    memory.flags.writeable = False  # as a Context's state: one compiled signature to load, not two
    wrench, status, memory = kernels.decide_packed(np.asarray(S, float), np.asarray(nominal, float), memory,
                                                   _NO_DISTURBANCE, False, *settings.decide_arguments)
    return Decision(wrench, status, unpack(memory, boxes))


def pack(certificate: Certificate | None, boxes: int) -> np.ndarray:
    """A certificate as the filter's discrete state: [held, lower (3), upper
    (3), R_ref (9, row-major), phi_lower (3), phi_upper (3), separations (3 k)]
    (``kernels.decide_packed`` reads and writes the same)."""
    if certificate is None:
        out = np.zeros(kernels.MEMORY_HEAD + 3 * boxes)
        out[7:16] = np.eye(3).ravel()
        return out
    return np.concatenate([[1.0], certificate.lower, certificate.upper, certificate.R_ref.ravel(),
                           certificate.phi_lower, certificate.phi_upper, certificate.separations.ravel()])


def unpack(x: np.ndarray, boxes: int) -> Certificate | None:
    if x[0] < 0.5:
        return None
    head = kernels.MEMORY_HEAD
    return Certificate(x[1:4].copy(), x[4:7].copy(), x[7:16].reshape(3, 3).copy(), x[16:19].copy(),
                       x[19:22].copy(), x[head:head + 3 * boxes].reshape(boxes, 3).copy())


class CertifiedStep:
    """One period of the certified filter with its certificate as a vector
    (:func:`pack`): the decision an arm runs in its own loop (``FilterStep``),
    and :class:`SafetyFilter`'s update. With ``net_wrench`` its rows decide
    the net wrench w = u^r + d on the object for the human's wrench d the arm
    knows over the period (the policy's net: ``nominal + d``), and it returns
    u^r = w - d; the status's ``active`` and ``correction_N`` then compare
    u^r with the policy's, the box's clip included."""

    status_size = len(SAFETY_STATUS_NAMES)

    def __init__(self, settings: FilterSettings, human_max=None, net_wrench: bool = False):
        self.settings = settings
        self.u_h_max = settings.u_h_max if human_max is None else np.asarray(human_max, float)
        self.period_s = settings.time_step_s
        self._net = bool(net_wrench)
        self._boxes = len(settings.geometry.box_centres)

    def initial_memory(self) -> np.ndarray:
        return pack(None, self._boxes)

    def decide(self, S, nominal, memory, disturbance=None) -> tuple:
        """(u^r, status, memory): :func:`decide`, its certificate packed, in one
        compiled call (with ``net_wrench``, for the human's wrench
        ``disturbance`` the arm's loop holds over the period: ``kernels.decide_packed``)."""
        known = _NO_DISTURBANCE if disturbance is None else np.asarray(disturbance, float)
        return kernels.decide_packed(np.asarray(S, float), np.asarray(nominal, float), np.asarray(memory, float),
                                     known, self._net, *self.settings.decide_arguments)


class CertifiedFilter:
    """The certified filter made for a task and an arm
    (``BrakingBarrierConfig.make``): :class:`SafetyFilter` after an arm's
    input, or its :class:`CertifiedStep` in an arm's own loop."""

    def __init__(self, settings: BarrierSettings):
        self.settings = settings
        guarded = settings.workspace_lower is not None
        self.workspace = (settings.workspace_lower, settings.workspace_upper) if guarded else None

    @functools.cached_property
    def step(self) -> CertifiedStep:
        return CertifiedStep(filter_settings(self.settings), self.settings.human_max, self.settings.net_wrench)

    def add_to(self, builder, object_state, robot_wrench: tuple) -> FilterPorts:
        safety = builder.AddNamedSystem("safety_filter", SafetyFilter(self.settings))
        builder.Connect(object_state, safety.GetInputPort("object_state"))
        for port in robot_wrench:
            builder.Connect(safety.GetOutputPort("robot_wrench"), port)
        return FilterPorts(nominal_robot_wrench=(safety.GetInputPort("nominal_robot_wrench"),),
                           robot_wrench=safety.GetOutputPort("robot_wrench"), status=safety.GetOutputPort("status"))


class SafetyFilter(LeafSystem):
    """The certified safety layer (see the module doc).

    Input ports:
        object_state (12): S (see object_dynamics), read at the filter's ticks.
        nominal_robot_wrench (6): the policy's u^r (force W N, torque O N·m).
    Output ports:
        robot_wrench (6): the filtered u^r, in U^r and finite, held over the period.
        status (8): ``SafetyStatus``, held likewise.

    State (discrete, :func:`pack`): the wrench, the status and the certificate
    of the last decision. Every period a discrete update decides on S at the
    tick and the policy's wrench as it stands then, and stores the three
    together, so the certificate kept is always the one whose action acted.
    """

    def __init__(self, settings: BarrierSettings):
        super().__init__()
        self._barrier = settings
        self._step = CertifiedStep(filter_settings(settings))
        self._settings = self._step.settings
        self._boxes = len(self._settings.geometry.box_centres)
        self._state_port = self.DeclareVectorInputPort("object_state", 12)
        self._nominal_port = self.DeclareVectorInputPort("nominal_robot_wrench", 6)
        self._wrench_index = self.DeclareDiscreteState(6)
        self._status_index = self.DeclareDiscreteState(CertifiedStep.status_size)
        self._memory = self.DeclareDiscreteState(self._step.initial_memory())
        self.DeclareStateOutputPort("robot_wrench", self._wrench_index)
        self.DeclareStateOutputPort("status", self._status_index)
        self.DeclarePeriodicDiscreteUpdateEvent(self._settings.time_step_s, 0.0, self._update)

    @property
    def settings(self) -> BarrierSettings:
        return self._barrier

    @property
    def filter_settings(self) -> FilterSettings:
        return self._settings

    def certificate(self, context) -> Certificate | None:
        """The certificate the filter keeps in ``context``."""
        return unpack(context.get_discrete_state(self._memory).get_value(), self._boxes)

    def decision(self, context) -> Decision:
        """The decision on the inputs in ``context`` and the kept certificate
        (what the next update will store)."""
        return decide(self._settings, self._state_port.Eval(context), self._nominal_port.Eval(context),
                      self.certificate(context))

    def _update(self, context, discrete_state):
        wrench, status, memory = self._step.decide(self._state_port.Eval(context), self._nominal_port.Eval(context),
                                                   context.get_discrete_state(self._memory).get_value())
        discrete_state.set_value(self._wrench_index, wrench)
        discrete_state.set_value(self._status_index, status)
        discrete_state.set_value(self._memory, memory)

