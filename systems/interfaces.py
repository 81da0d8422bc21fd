"""The interfaces of the two kinds of variant that build part of the diagram:
the arm (:class:`ArmVariant`) and the safety filter (:class:`SafetyFilterVariant`),
and what both are given (:class:`TransportTask`).

A variant's ``add_to(builder, ...)`` adds its systems to the diagram's
builder and returns the ports the rest of the wiring needs (hardware_sim's
``ApplyDriverConfigs`` shape); ``logged_outputs(task)`` names the outputs the
run logs (exported under those names), and ``summary(log, task)`` is
the variant's entry of the run's summary, computed from those columns.
Frames and units are the diagram's: forces in W (N), torques in the object
frame O (N·m), at the centre of mass; S is the object's 12-state.
"""

from __future__ import annotations

import dataclasses as dc
import math
import typing

import numpy as np
from pydrake.systems.framework import DiagramBuilder, InputPort, OutputPort

from cotransport.systems.model import ObstacleSet, RigidBodyParameters

if typing.TYPE_CHECKING:
    from cotransport.systems.arm import Ur5eMount


@dc.dataclass(frozen=True)
class TransportTask:
    """The carrying task as the robot's systems know it: SI units, world frame W."""

    time_step: float  # Ts, the controllers' period, s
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

    def robot_known(self, with_workspace: bool) -> ObstacleSet:
        """C_r, and the faces of the workspace X as walls if ``with_workspace``."""
        known = self.obstacles.known_to("robot")
        return ObstacleSet(known.all + known.workspace_walls()) if with_workspace else known


class LoggedOutput(typing.NamedTuple):
    """An exported output the run logs: its columns are ``prefix + name``."""

    port: str
    prefix: str
    names: tuple


@dc.dataclass(frozen=True)
class ArmPorts:
    """What an arm's ``add_to`` returns: the ports the diagram connects."""

    object_state: OutputPort  # S (12) of the object, as measured
    human_wrench: InputPort  # u^h on the object
    robot_wrench: tuple  # InputPorts that take u^r (after the safety filter)
    held_object_state: tuple = ()  # InputPorts that take S held at the ticks
    # What the wrist sensor model reads: the arm's own estimate of u^h, or
    # None for the true u^h (an arm without a wrist reading).
    sensed_human_wrench: OutputPort | None = None
    joint_state: OutputPort | None = None  # q (rad), v (rad/s) (12), for a filter that needs the posture
    joint_positions: OutputPort | None = None  # q (6, rad), for the drawing
    outputs: dict = dc.field(default_factory=dict)  # exported name -> OutputPort
    # The safety filter's ports when the arm runs it in its own loop (the
    # dynamic arm, on its admittance's virtual object): its robot_wrench
    # inputs then take the policy's wrench, and this is the filtered one.
    filter: "FilterPorts | None" = None
    # The task the planner plans in, when it must differ from the scenario's
    # (the dynamic arm: the workspace narrowed to where its capability was
    # certified, so that the plan's route stays where the filter lets the
    # object go); None: the scenario's task.
    planning_task: "TransportTask | None" = None


class ArmVariant(typing.Protocol):
    """``robot.arm``: builds the object and the arm that holds it."""

    name: str

    def problems(self) -> typing.Iterable[tuple]:
        """(field, problem) for every bad value."""

    def add_to(self, builder: DiagramBuilder, task: TransportTask, safety_filter: "SafetyFilterVariant") -> ArmPorts:
        """Add the object and the arm (the system named ``object`` among them);
        an arm that runs ``safety_filter`` in its own loop returns its ports
        in ``ArmPorts.filter``."""

    def logged_outputs(self, task: TransportTask) -> tuple:
        """The LoggedOutputs among ``ArmPorts.outputs``."""

    def summary(self, log: dict, task: TransportTask) -> dict | None:
        """The summary's ``arm`` entry (None: none)."""


@dc.dataclass(frozen=True)
class FilterInputs:
    """What a safety filter's ``add_to`` is given."""

    object_state: OutputPort  # S (12), not held: the filter samples it at its own period
    policy_wrench: OutputPort  # u^r of the policy (the arbiter), held over Ts
    measured_human_wrench: OutputPort  # the wrist sensor's u^h_{t-Ts}
    joint_state: OutputPort | None = None  # the arm's q, v (12), if the arm has joints of its own


class FilterPorts(typing.NamedTuple):
    """What a safety filter's ``add_to`` returns."""

    robot_wrench: OutputPort  # u^r to the object and the arm
    status: OutputPort | None  # exported as ``safety_status`` (None: no status)


class SafetyFilterVariant(typing.Protocol):
    """``controller.safety_filter``: the layer between the policy and the robot."""

    name: str

    def problems(self) -> typing.Iterable[tuple]:
        """(field, problem) for every bad value."""

    def period_s(self, time_step: float) -> float:
        """How often the filter acts, s (a whole fraction of Ts); the run is
        judged at these ticks."""

    def add_to(self, builder: DiagramBuilder, task: TransportTask, inputs: FilterInputs) -> FilterPorts:
        """Add the filter's systems."""

    def task_problems(self, task: TransportTask) -> typing.Iterable[tuple]:
        """(field, problem) for values that are bad for this task."""

    def certified_scale(self, task: TransportTask) -> float:
        """The largest lam such that, with the task's U^r acting on the object,
        the filter keeps it safe against every human in lam U^h (0: none)."""

    def embedded_settings(self, task: TransportTask, u_r_max, u_h_max, period_s: float, max_angular_speed: float,
                          max_tilt: float, region=None):
        """The filter's settings for an arm that runs it in its own loop, with
        the arm's wrench boxes, period, rate and tilt bounds and certified
        region ((lower, upper) of the centre, W m, or None); None without a filter."""

    def logged_outputs(self, task: TransportTask) -> tuple:
        """The LoggedOutputs (of ``safety_status``)."""

    def summary(self, log: dict, task: TransportTask) -> dict | None:
        """The summary's ``safety`` entry (None: none)."""

    def active(self, log: dict) -> np.ndarray:
        """Per log row, whether the filter changed the policy's wrench."""


def finite_or_none(x):
    """A float, or None for None, NaN and infinities (JSON has neither)."""
    if x is None:
        return None
    x = float(x)
    return x if math.isfinite(x) else None


def intervals(times, mask, step) -> list:
    """The [start, end] times (s, 3 decimals) of the runs of true ``mask``
    rows, a row standing for the period ``step`` after its time."""
    out, start = [], None
    for t, m in zip(times, mask):
        if m and start is None:
            start = t
        if not m and start is not None:
            out.append([round(float(start), 3), round(float(t), 3)])
            start = None
    if start is not None:
        out.append([round(float(start), 3), round(float(times[-1] + step), 3)])
    return out
