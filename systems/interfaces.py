"""What the two kinds of variant that build part of the diagram implement
and hand each other: the arm (:class:`ArmVariant`) and the safety filter
(:class:`SafetyFilterVariant`), both given the :class:`TransportTask`.

The builder (``diagrams/builder.py``) decides once, in this order:

1. the arm says what it can deliver: ``limits = arm.limits(task, capabilities)``
   (:class:`ArmLimits`: nothing of its own for the idealised arm, or what its
   joints certify and the loop it runs a filter in);
2. the filter's settings are made from the task and those limits:
   ``safety = safety_filter.make(task, limits)`` (a :class:`Filter`);
3. the arm adds itself with the filter it is given:
   ``ports = arm.add_to(builder, task, safety)`` (:class:`ArmPorts`), running
   its :class:`FilterStep` in its own loop, or adding the filter's system
   after its input (``Filter.add_to``).

Each returns ports (hardware_sim's ``ApplyDriverConfigs`` shape); the run's
log and summary are the diagram's (``diagrams/run.py``, ``diagrams/metrics.py``),
read by the names of each output's namedview. Frames and units are the
diagram's: forces in W (N), torques in the object frame O (N·m), at the
centre of mass; S is the object's 12-state.
"""

from __future__ import annotations

import dataclasses as dc
import typing

import numpy as np
from pydrake.systems.framework import DiagramBuilder, InputPort, OutputPort

from cotransport.systems.model import ObstacleSet, RigidBodyParameters

if typing.TYPE_CHECKING:
    from cotransport.systems.arm import Ur5eMount


@dc.dataclass(frozen=True)
class TransportTask:
    """The carrying task as the robot's systems know it: SI units, world frame W."""

    time_step_s: float  # Ts, the controllers' period, s
    params: RigidBodyParameters  # the object's mass, principal inertia, gravity
    start: np.ndarray  # S_0 (12)
    target: np.ndarray  # S_tar (12)
    half_size: np.ndarray  # (3,) the object's half side lengths in O, m
    u_r_max: np.ndarray  # (6,) half-widths of the box U^r, N and N·m
    u_h_max: np.ndarray  # (6,) half-widths of the box U^h
    obstacles: ObstacleSet  # every obstacle (known_to("robot") is C_r), with the workspace X
    mount: "Ur5eMount"  # where the UR5e stands and how it holds the object
    human_grasp_O: np.ndarray  # (3,) the human's grasp point in O, m
    simulate_arm: bool = True  # run the kinematic arm (the dynamic arm always runs)
    # The fastest controller's period, s (a whole fraction of Ts; None: Ts):
    # the wrenches on the object are held over it, and the object steps at it.
    fine_period_s: float | None = None
    max_step_s: float = 0.002  # the object's integration steps, s, at most (its step's accuracy: docs/architecture.md)
    # What the robot's wrench moves (``robot.arm.driven``): the object, or the
    # object under the arm's admittance (None: params).
    driven_params: RigidBodyParameters | None = None

    @property
    def step_period_s(self) -> float:
        """How often the object's inputs may change, s (``fine_period_s``, else Ts)."""
        return self.time_step_s if self.fine_period_s is None else self.fine_period_s

    def robot_known(self, with_workspace: bool) -> ObstacleSet:
        """C_r, and the faces of the workspace X as walls if ``with_workspace``."""
        known = self.obstacles.known_to("robot")
        return ObstacleSet(known.all + known.workspace_walls()) if with_workspace else known

    def within(self, workspace) -> "TransportTask":
        """The task with its workspace X narrowed to ``workspace`` ((lower,
        upper) of the whole object, W m; None or X itself: this task)."""
        ws = self.obstacles
        if workspace is None or (ws.workspace_lower is not None and np.array_equal(workspace[0], ws.workspace_lower)
                                 and np.array_equal(workspace[1], ws.workspace_upper)):
            return self
        return dc.replace(self, obstacles=ObstacleSet(ws.all, workspace[0], workspace[1]))


# --------------------------------------------------------------------------
# The arm: what it can deliver, and the ports it adds
# --------------------------------------------------------------------------

@dc.dataclass(frozen=True)
class Capability:
    """What an arm's joints certify for a task (``JointCapability.along_the_way``)."""

    scale: float  # the least certified scale lam of U^h over the postures checked
    joint: int  # the joint that sets it
    where: np.ndarray  # (3,) the centre where it is set, m
    poses: int  # postures checked
    region: tuple  # (lower, upper) (3,) W m: where the object's centre may go (its filter keeps it there)
    reason: str  # "" when every posture checked is held by the grasp's IK, else why not
    yaw_band: tuple | None = None  # (lower, upper) rad: the yaw its filter keeps the object within (None: any)
    at_start: float | None = None  # the certified scale at the start posture


class JointCapability(typing.Protocol):
    """What an arm's joints can brake: the largest lam such that, with the
    filter's net wrench in (``brake_ratio`` - 1) lam U^h (the robot's
    command then within ``brake_ratio`` lam U^h, at most U^r), they hold it
    against every human in lam U^h within their rated torques."""

    brake_ratio: float

    def along_the_way(self) -> Capability:
        """The least lam over the task's routes and the region around them."""

    def at_postures(self, q: np.ndarray, S: np.ndarray) -> float:
        """The least lam over the postures (q (n, 6), S (n, 12)) given."""


@dc.dataclass(frozen=True)
class ArmLimits:
    """What an arm can deliver to a safety filter (``ArmVariant.limits``). The
    defaults are the idealised arm's: the task's U^r wherever the object goes,
    and no loop of its own (a filter runs after the policy, at its own period
    and bounds)."""

    joints: JointCapability | None = None  # what its joints certify (None: U^r everywhere)
    loop_period_s: float | None = None  # the period of its own loop, which runs the filter it is given
    max_angular_speed_rad_per_s: float | None = None  # its bound on the attitude's rate there (None: the filter's)
    max_tilt_rad: float | None = None  # its bound on the tilt there (None: the filter's)
    max_speed_m_per_s: float | None = None  # its bound on the speed there (None: the filter's; else the lower)
    # Its loop knows the human's wrench d that drives the object over each
    # period (the admittance's held estimate, clipped to the certified U^h):
    # the filter there decides the net wrench w and the arm commands
    # u^r = w - d (``FilterStep.decide``'s ``disturbance``), against no unknown push.
    net_wrench: bool = False
    # Why the filter's model of the object (equation (1)) does not hold for
    # this arm's loop, or None: a filter certifies nothing for it.
    unmodelled: str | None = None

    def wrench_limits(self, task: TransportTask, scale: float) -> tuple:
        """(the robot's box, the unknown push's box, the human) a filter
        certifies with at ``scale``, the human scale U^h: with ``net_wrench``
        the net box (``brake_ratio`` - 1) scale U^h (the command within
        ``brake_ratio`` scale U^h, at most U^r) and no unknown push; else the
        joints' brake of ``brake_ratio`` times the human (at most U^r)
        against it."""
        u_h = scale * np.asarray(task.u_h_max, float)
        u_r = np.minimum(np.asarray(task.u_r_max, float), self.joints.brake_ratio * u_h)
        if self.net_wrench:
            return u_r - u_h, np.zeros(6), u_h
        return u_r, u_h, u_h


@dc.dataclass(frozen=True)
class ArmPorts:
    """What an arm's ``add_to`` returns: the ports the diagram connects."""

    object_state: OutputPort  # S (12) of the object, as measured
    human_wrench: InputPort  # u^h on the object
    robot_wrench: tuple  # InputPorts that take the policy's u^r (the filter's, when the arm was given one)
    # u^r after the filter, as it acts (None: no filter, the policy's acts).
    applied_robot_wrench: OutputPort | None = None
    safety_status: OutputPort | None = None  # the filter's SafetyStatus (None: no status)
    held_object_state: tuple = ()  # InputPorts that take S held at the ticks
    # What the wrist sensor model reads: the arm's own estimate of u^h, or
    # None for the true u^h (an arm without a wrist reading).
    sensed_human_wrench: OutputPort | None = None
    joint_state: OutputPort | None = None  # q (rad), v (rad/s) (12)
    joint_positions: OutputPort | None = None  # q (6, rad), for the drawing
    outputs: dict = dc.field(default_factory=dict)  # exported name -> OutputPort


class ArmVariant(typing.Protocol):
    """``robot.arm``: builds the object and the arm that holds it."""

    name: str

    def problems(self) -> typing.Iterable[tuple]:
        """(field, problem) for every bad value."""

    def limits(self, task: TransportTask, capabilities) -> ArmLimits:
        """What the arm can deliver; ``capabilities`` caches what joints
        certify (``cotransport.systems.arm.CapabilityCache``)."""

    def add_to(self, builder: DiagramBuilder, task: TransportTask, safety: "Filter") -> ArmPorts:
        """Add the object and the arm (the system named ``object`` among them)
        with the filter ``safety``: its step in the arm's own loop, or its
        system between ``ArmPorts.robot_wrench`` and the arm."""

    # Optional: ``driven(params) -> RigidBodyParameters``, what the robot's
    # wrench moves (the object under the arm's loop; the planner predicts
    # with it). Without it, the object itself.


# --------------------------------------------------------------------------
# The safety filter: made for a task and an arm
# --------------------------------------------------------------------------

class FilterPorts(typing.NamedTuple):
    """What ``Filter.add_to`` returns."""

    nominal_robot_wrench: tuple  # InputPorts that take the policy's u^r
    robot_wrench: OutputPort | None  # u^r after the filter (None: the policy's, unchanged)
    status: OutputPort | None  # its SafetyStatus, exported as ``safety_status`` (None: no status)


class FilterStep(typing.Protocol):
    """A filter's decision for an arm that runs it in its own loop, at the
    period it was made for (``ArmLimits.loop_period_s``)."""

    u_h_max: np.ndarray  # (6,) the human wrench it certifies against: the arm drives its model with no more
    status_size: int  # entries of its status (SafetyStatus)
    period_s: float  # the period it decides at, s

    def initial_memory(self) -> np.ndarray:
        """What it keeps from period to period, before the first (a vector)."""

    def decide(self, S, nominal, memory, disturbance=None) -> tuple:
        """(u^r (6,), status, memory) at state S for the policy's u^r
        ``nominal``; ``disturbance``, the human's wrench that drives the object
        over this period, where the arm's loop knows it (``ArmLimits.net_wrench``)."""


class Filter(typing.Protocol):
    """A safety filter made for a task and an arm (``SafetyFilterVariant.make``):
    what the arm is given."""

    # (lower, upper) of the whole object, W m, that it keeps the object in
    # (the planner plans within it), or None.
    workspace: tuple | None
    step: FilterStep | None  # its decision for an arm's own loop (None: it runs only as a system)

    def add_to(self, builder: DiagramBuilder, object_state: OutputPort, robot_wrench: tuple) -> FilterPorts:
        """Add its systems on S (not held: it samples at its own period),
        feeding the InputPorts ``robot_wrench`` (the object's and the arm's)."""


class SafetyFilterVariant(typing.Protocol):
    """``controller.safety_filter``: the layer between the policy and the robot."""

    name: str

    def problems(self) -> typing.Iterable[tuple]:
        """(field, problem) for every bad value."""

    def task_problems(self, task: TransportTask) -> typing.Iterable[tuple]:
        """(field, problem) for values that are bad for this task."""

    def period_s(self, time_step: float) -> float:
        """How often the filter acts, s (a whole fraction of Ts); the run is
        judged at these ticks."""

    def certified_scale(self, task: TransportTask, limits: ArmLimits) -> float:
        """The largest lam such that, with what the arm delivers, the filter
        keeps the object safe against every human in lam U^h (0: none)."""

    def make(self, task: TransportTask, limits: ArmLimits) -> Filter:
        """The filter for this task and arm."""
