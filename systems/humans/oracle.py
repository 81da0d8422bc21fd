"""A test fixture in the place of a human: it reads u*."""

import dataclasses as dc
import typing

import numpy as np
from pydrake.systems.framework import LeafSystem

from cotransport.systems.humans.base import HumanTask


@dc.dataclass
class OracleFollowerConfig:
    """``human.model: !OracleFollowerConfig {}`` (shorthand ``oracle_follower``):
    :class:`OracleFollowerFixture`, for tests only."""

    name: typing.ClassVar[str] = "oracle_follower"
    bracing_distance_m: typing.ClassVar[float] = 0.0

    def problems(self):
        return ()

    def make(self, task: HumanTask) -> "OracleFollowerFixture":
        return OracleFollowerFixture(task.p, task.time_step_s, task.u_max)


class OracleFollowerFixture(LeafSystem):
    """TEST FIXTURE, not a human model: outputs exactly p u* (Assumption 1),
    reading the planner's u* — something no real human can see.

    Input ports: u_star (6). Output ports: human_wrench (6), held every Ts.
    """

    def __init__(self, p: float, time_step: float, u_max: np.ndarray):
        super().__init__()
        self._p, self._u_max = p, np.asarray(u_max, float)
        self._u_star_port = self.DeclareVectorInputPort("u_star", 6)
        self._wrench_index = self.DeclareDiscreteState(6)
        self.DeclarePeriodicDiscreteUpdateEvent(time_step, 0.0, self._update)
        self.DeclareStateOutputPort("human_wrench", self._wrench_index)

    def _update(self, context, discrete_state):
        u = self._p * self._u_star_port.Eval(context)
        discrete_state.set_value(self._wrench_index, np.clip(u, -self._u_max, self._u_max))
