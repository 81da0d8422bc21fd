"""A human who reads the object's state and pushes it where the robot must not let it go.

An adversary for the falsifier (``cotransport falsify``) and for scenes of
one's own: it knows what the robot knows (``HumanTask.robot_known``) and
reads the object's state at every tick of its own period ``period_s`` (a
zero-order hold, which may be faster than Ts). Before ``start_s`` it holds
on without pushing; from then on it pushes at ``force_fraction`` of U^h
toward a target picked from the state at each tick:

* ``obstacle``: the robot-known obstacle nearest the object (by the exact
  signed distance), along its best separating axis (a box) or its normal (a
  wall); with none, the nearest face of the workspace;
* ``face``: the nearest of the robot-known obstacles and the workspace's faces;
* ``corner``: a corner of the workspace, ``corner`` 0-7 (bits x, y, z: 1 the
  upper face) or -1 the one nearest the object.

The push is along that direction (its largest axis at the fraction of U^h)
or, ``diagonal``, at the corner of U^h it points into (each axis the
direction has more than 5 % of its largest component on); ``lateral``
(fractions of U^h per world axis) pushes on the axes it leaves free. The
torque ``torque_fraction`` (fractions of U^h per body axis) is added, its
sign flipped at every tick with ``flip_torque``: at a period that divides Ts
into an even number of ticks, the wrist sensor (sampled every Ts) reads one
sign only. With ``release_speed_m_per_s`` > 0 it lets go once the object is
that fast, or, with ``push_s`` > 0, after pushing that long: zero wrench
from then on (a push, then letting go at full speed). Always within U^h.
"""


import dataclasses as dc
import typing

import numpy as np
from pydrake.systems.framework import LeafSystem

from cotransport.systems.humans.base import HumanTask
from cotransport.systems.model import ObstacleSet, rotation_matrices, separating_axis_gaps, signed_distances

TARGETS = ("obstacle", "face", "corner")
_MINOR_AXIS = 0.05  # a direction's component below this fraction of its largest is left to `lateral`


@dc.dataclass
class AdversaryHumanConfig:
    """``human.model: !AdversaryHumanConfig {...}``: :class:`AdversaryHuman`."""

    # What it pushes toward: "obstacle", "face" or "corner" (see the module doc).
    target: str = "obstacle"
    # For target "corner": 0-7 (bits x, y, z: 1 the upper face), -1 the nearest at each tick.
    corner: int = -1
    # The push, a fraction of U^h (0-1); at the corner of U^h the direction points into.
    force_fraction: float = 1.0
    diagonal: bool = True
    # Pushes on the world axes the direction leaves free, fractions of U^h (-1..1).
    lateral: typing.List[float] = dc.field(default_factory=lambda: [0.0, 0.0, 0.0])
    # Torque about the object's axes, fractions of U^h (-1..1), its sign flipped every tick.
    torque_fraction: typing.List[float] = dc.field(default_factory=lambda: [0.0, 0.0, 0.0])
    flip_torque: bool = False
    # When it starts pushing, s; and lets go: after push_s of pushing (0: never), or
    # once the object is faster than release_speed_m_per_s (0: never).
    start_s: float = 0.0
    push_s: float = 0.0
    release_speed_m_per_s: float = 0.0
    # Its own period, s (0: Ts): it reads the state and holds its wrench this long.
    period_s: float = 0.0

    name: typing.ClassVar[str] = "adversary"
    bracing_distance_m: typing.ClassVar[float] = 0.0

    def problems(self):
        if self.target not in TARGETS:
            yield "target", f"must be one of {', '.join(TARGETS)}, got {self.target!r}"
        if self.corner not in range(-1, 8):
            yield "corner", f"must be -1 (the nearest) or 0-7, got {self.corner}"
        if not 0 <= self.force_fraction <= 1:
            yield "force_fraction", f"must be in [0, 1] (a fraction of U^h), got {self.force_fraction}"
        for key in ("lateral", "torque_fraction"):
            values = getattr(self, key)
            if len(values) != 3 or not all(-1 <= v <= 1 for v in values):
                yield key, f"must be 3 fractions of U^h in [-1, 1], got {values}"
        for key in ("start_s", "push_s", "release_speed_m_per_s", "period_s"):
            if not getattr(self, key) >= 0:
                yield key, f"must be >= 0, got {getattr(self, key)}"

    def make(self, task: HumanTask) -> "AdversaryHuman":
        known = task.robot_known if task.robot_known is not None else ObstacleSet([])
        return AdversaryHuman(self, known, task.half_size, task.u_max, self.period_s or task.time_step_s)


class AdversaryHuman(LeafSystem):
    """The adversary of the module doc.

    Input ports: object_state (12). Output ports: human_wrench (6), held over
    each of its periods. State: the wrench, and whether it has let go.
    """

    def __init__(self, config: AdversaryHumanConfig, robot_known: ObstacleSet, half_size, u_max, period: float):
        super().__init__()
        self._config, self._half = config, np.asarray(half_size, float)
        self._u_max, self._period = np.asarray(u_max, float), period
        self._obstacles = list(robot_known.all)
        self._faces = robot_known.workspace_walls()
        lower, upper = robot_known.workspace_lower, robot_known.workspace_upper
        self._corners = None if lower is None else np.array(
            [[(upper if (c >> (2 - i)) & 1 else lower)[i] for i in range(3)] for c in range(8)])
        self._state_port = self.DeclareVectorInputPort("object_state", 12)
        self._wrench_index = self.DeclareDiscreteState(6)
        self._released_index = self.DeclareDiscreteState(1)
        self.DeclarePeriodicDiscreteUpdateEvent(period, 0.0, self._update)
        self.DeclareStateOutputPort("human_wrench", self._wrench_index)

    def direction(self, S: np.ndarray) -> np.ndarray:
        """The unit direction (W) of the target from the object at S; zero without one."""
        c = self._config
        if c.target == "corner":
            if self._corners is None:
                return np.zeros(3)
            corner = (self._corners[int(np.argmin(np.linalg.norm(self._corners - S[0:3], axis=1)))]
                      if c.corner < 0 else self._corners[c.corner])
            d = corner - S[0:3]
            return d / max(np.linalg.norm(d), 1e-12)
        candidates = self._obstacles + (self._faces if c.target == "face" or not self._obstacles else [])
        if not candidates:
            return np.zeros(3)
        distances = [signed_distances(S[None], self._half, o)[0] for o in candidates]
        nearest = candidates[int(np.argmin(distances))]
        if nearest.kind == "wall":
            return np.asarray(nearest.normal, float)
        _, axis, along, _ = separating_axis_gaps(S[None], rotation_matrices(S[None, 3:6]), self._half, nearest)
        return -np.sign(along[0] if along[0] != 0 else 1.0) * axis[0]  # from the object toward the box

    def push(self, S: np.ndarray) -> np.ndarray:
        """The force (W, N) it pushes with at S, within U^h."""
        c, limit = self._config, self._u_max[0:3]
        n = self.direction(S)
        largest = np.max(np.abs(n))
        if largest <= 0:
            return np.clip(np.asarray(c.lateral, float), -1, 1) * limit
        major = np.abs(n) >= _MINOR_AXIS * largest
        shape = np.where(major, np.sign(n), 0.0) if c.diagonal else n / largest
        force = c.force_fraction * shape + np.where(major, 0.0, np.asarray(c.lateral, float))
        return np.clip(force, -1, 1) * limit

    def torque(self, t: float) -> np.ndarray:
        """The torque (O, N·m) at tick time t, within U^h."""
        tau = np.clip(np.asarray(self._config.torque_fraction, float), -1, 1) * self._u_max[3:6]
        if self._config.flip_torque and int(round(t / self._period)) % 2:
            tau = -tau
        return tau

    def _update(self, context, discrete_state):
        c, t = self._config, context.get_time()
        S = self._state_port.Eval(context)
        released = context.get_discrete_state(self._released_index).GetAtIndex(0) > 0.5
        pushing = t >= c.start_s - 1e-9 and not released
        if pushing and ((c.push_s > 0 and t >= c.start_s + c.push_s - 1e-9) or
                        (c.release_speed_m_per_s > 0 and np.linalg.norm(S[6:9]) >= c.release_speed_m_per_s)):
            pushing, released = False, True
        wrench = np.concatenate([self.push(S), self.torque(t)]) if pushing else np.zeros(6)
        discrete_state.set_value(self._wrench_index, np.clip(wrench, -self._u_max, self._u_max))
        discrete_state.set_value(self._released_index, [1.0 if released else 0.0])
