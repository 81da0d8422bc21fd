"""A person in the Meshcat page pushes the object."""

import dataclasses as dc
import typing

import numpy as np
from pydrake.systems.framework import LeafSystem

from cotransport.systems.humans.base import HumanTask

# (button label, key code, wrench axis, sign): W/S along x, A/D along y, R/F
# along z, Q/E about the yaw axis.
KEYS = (("push +x (W)", "KeyW", 0, 1.0), ("push -x (S)", "KeyS", 0, -1.0),
        ("push +y (A)", "KeyA", 1, 1.0), ("push -y (D)", "KeyD", 1, -1.0),
        ("push +z (R)", "KeyR", 2, 1.0), ("push -z (F)", "KeyF", 2, -1.0),
        ("turn +yaw (Q)", "KeyQ", 5, 1.0), ("turn -yaw (E)", "KeyE", 5, -1.0))

_NEVER = -1e9


@dc.dataclass
class LiveHumanConfig:
    """``human.model: !LiveHumanConfig {...}`` (shorthand ``live``; the command
    line's ``--live``): :class:`LiveHuman`."""

    # A held key pushes this hard along its axis (N) or turns this hard (N·m);
    # both are clipped to U^h with the sliders and the gamepad.
    key_force_N: float = 30.0
    key_torque_Nm: float = 3.0
    # A key counts as held this long after its last key-down: the browser
    # repeats a held key only after ~0.5 s, then ~30 times a second.
    key_hold_s: float = 0.6
    # The wrench changes at most this fast (a hand's force rises over ~0.1-0.3
    # s, not in one 50 ms period): 200 N/s reaches 30 N in 0.15 s.
    force_rate_N_per_s: float = 200.0
    torque_rate_Nm_per_s: float = 20.0

    name: typing.ClassVar[str] = "live"
    bracing_distance_m: typing.ClassVar[float] = 0.0
    played_in_page: typing.ClassVar[bool] = True  # a person plays it in the Meshcat page: the page shows gauges

    def problems(self):
        for key in ("key_force_N", "key_torque_Nm", "key_hold_s", "force_rate_N_per_s", "torque_rate_Nm_per_s"):
            if not getattr(self, key) > 0:
                yield key, f"must be > 0, got {getattr(self, key)}"

    def make(self, task: HumanTask) -> "LiveHuman":
        if task.meshcat is None:
            raise ValueError("human.model 'live' needs a Meshcat (run with --live)")
        return LiveHuman(task.meshcat, task.time_step_s, task.u_max, self)


class LiveHuman(LeafSystem):
    """A person's wrench from the Meshcat page: six sliders (Fx, Fy, Fz in N,
    tx, ty, tz in N·m), the keys of :data:`KEYS` (Meshcat buttons bound to
    W/S, A/D, R/F, Q/E: a force along world x, y, z or a torque about the
    object's yaw axis while held) and, where the browser reports a gamepad,
    its left stick on Fx/Fy and right stick on Fz, scaled to U^h. Their sum,
    clipped to U^h, is approached at most at the config's rates, like a hand.
    Sampled every Ts.

    Run it with the simulator paced to real time (``cotransport run --live``).
    Output ports: human_wrench (6). State: the wrench, and per key the click
    count last seen and the time of its last click (s).
    """

    SLIDERS = ("human Fx [N]", "human Fy [N]", "human Fz [N]",
               "human tx [Nm]", "human ty [Nm]", "human tz [Nm]")

    def __init__(self, meshcat, time_step: float, u_max: np.ndarray, config: LiveHumanConfig | None = None):
        super().__init__()
        self._meshcat, self._u_max = meshcat, np.asarray(u_max, float)
        self._config = config or LiveHumanConfig()
        self._time_step = time_step
        for name, limit in zip(self.SLIDERS, self._u_max):
            meshcat.AddSlider(name, -limit, limit, limit / 100.0, 0.0)
        for name, code, _, _ in KEYS:
            meshcat.AddButton(name, code)
        self._wrench_index = self.DeclareDiscreteState(6)
        self._clicks_index = self.DeclareDiscreteState(len(KEYS))
        self._last_index = self.DeclareDiscreteState(np.full(len(KEYS), _NEVER))
        self.DeclarePeriodicDiscreteUpdateEvent(time_step, 0.0, self._update)
        self.DeclareStateOutputPort("human_wrench", self._wrench_index)

    def key_clicks(self) -> np.ndarray:
        """The page's click counts of the keys' buttons, now."""
        return np.array([self._meshcat.GetButtonClicks(name) for name, _, _, _ in KEYS], float)

    def sync_keys(self, context) -> None:
        """Take the page's click counts as seen (after a reset of the Context,
        so that earlier clicks do not read as new ones)."""
        context.SetDiscreteState(self._clicks_index, self.key_clicks())

    def _update(self, context, discrete_state):
        c, t = self._config, context.get_time()
        clicks = self.key_clicks()
        last = context.get_discrete_state(self._last_index).CopyToVector()
        last = np.where(clicks > context.get_discrete_state(self._clicks_index).CopyToVector(), t, last)
        held = t - last < c.key_hold_s
        target = np.array([self._meshcat.GetSliderValue(name) for name in self.SLIDERS])
        for (_, _, axis, sign), down in zip(KEYS, held):
            if down:
                target[axis] += sign * (c.key_force_N if axis < 3 else c.key_torque_Nm)
        pad = self._meshcat.GetGamepad()
        if pad.index is not None and len(pad.axes) >= 4:
            target[0] += -pad.axes[1] * self._u_max[0]
            target[1] += -pad.axes[0] * self._u_max[1]
            target[2] += -pad.axes[3] * self._u_max[2]
        target = np.clip(target, -self._u_max, self._u_max)
        u = context.get_discrete_state(self._wrench_index).CopyToVector()
        step = self._time_step * np.array([c.force_rate_N_per_s] * 3 + [c.torque_rate_Nm_per_s] * 3)
        discrete_state.set_value(self._wrench_index, u + np.clip(target - u, -step, step))
        discrete_state.set_value(self._clicks_index, clicks)
        discrete_state.set_value(self._last_index, last)
