"""A person in the Meshcat page pushes the object."""

import dataclasses as dc
import typing

import numpy as np
from pydrake.systems.framework import LeafSystem

from cotransport.systems.humans.base import HumanTask


@dc.dataclass
class LiveHumanConfig:
    """``human.model: !LiveHumanConfig {}`` (old files: ``live``; the command
    line's ``--live``): :class:`LiveHuman`."""

    name: typing.ClassVar[str] = "live"

    def problems(self):
        return ()

    def make(self, task: HumanTask) -> "LiveHuman":
        if task.meshcat is None:
            raise ValueError("human.model 'live' needs a Meshcat (run with --live)")
        return LiveHuman(task.meshcat, task.time_step, task.u_max)


class LiveHuman(LeafSystem):
    """A person's wrench from the Meshcat page: six sliders (Fx, Fy, Fz in N,
    tx, ty, tz in N·m) plus, where the browser reports a gamepad, its left
    stick on Fx/Fy and right stick on Fz, scaled to U^h. Sampled every Ts.

    Run it with the simulator paced to real time (``cotransport run --live``).
    Output ports: human_wrench (6).
    """

    SLIDERS = ("human Fx [N]", "human Fy [N]", "human Fz [N]",
               "human tx [Nm]", "human ty [Nm]", "human tz [Nm]")

    def __init__(self, meshcat, time_step: float, u_max: np.ndarray):
        super().__init__()
        self._meshcat, self._u_max = meshcat, np.asarray(u_max, float)
        for name, limit in zip(self.SLIDERS, self._u_max):
            meshcat.AddSlider(name, -limit, limit, limit / 100.0, 0.0)
        self._wrench_index = self.DeclareDiscreteState(6)
        self.DeclarePeriodicDiscreteUpdateEvent(time_step, 0.0, self._update)
        self.DeclareStateOutputPort("human_wrench", self._wrench_index)

    def _update(self, context, discrete_state):
        u = np.array([self._meshcat.GetSliderValue(name) for name in self.SLIDERS])
        pad = self._meshcat.GetGamepad()
        if pad.index is not None and len(pad.axes) >= 4:
            u[0] += -pad.axes[1] * self._u_max[0]
            u[1] += -pad.axes[0] * self._u_max[1]
            u[2] += -pad.axes[3] * self._u_max[2]
        discrete_state.set_value(self._wrench_index, np.clip(u, -self._u_max, self._u_max))
