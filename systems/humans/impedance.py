"""ImpedanceHuman: a person's arm as an impedance about the way it intends, with
an effort that builds while it disagrees.

Ports: ``object_state`` (12, S) and ``noise`` (6, standard normal, one sample
per Ts) in; ``human_wrench`` (6, u^h: force in W N, torque in O N·m, at the
centre of mass) and ``intent`` (6, :data:`HumanIntent`) out.

Two parts, as in a person (``docs/human.md``, *ImpedanceHuman*):

* the **hand** is physics: its wrench is the arm's impedance on the *present*
  state, ``F = F_e + w [K (x_ref + v_ref (t - t_k) - x) + B (v_ref - v)]``,
  ``tau`` the wrist's about the goal attitude, clipped to U^h
  (:func:`hand_wrench`, compiled). It reads the state at every tick of
  ``hand_period_s`` (the object's step: 2 ms, the UR5e's loop) and holds its
  wrench until the next, as every other input of the object is held;
* the **intent** is decided every Ts on the state perceived a reaction delay
  ago (:func:`think`): where it wants the object to go (its route around what
  it sees and has felt, at its pace), whether it disagrees with where the
  object is going (time to contact with what it sees), the effort F_e it adds
  while it disagrees (an integral of its impedance force, slewed, bounded by
  a capacity that fatigue lowers), and whether it yields (to a held push it
  sees no reason for). The hand's command :data:`HandCommand` is discrete
  state, and so is every memory.
"""


import dataclasses as dc
import math
import typing

import numba
import numpy as np
from pydrake.common.containers import namedview
from pydrake.systems.framework import LeafSystem

from cotransport.systems.humans.base import HumanTask
from cotransport.systems.humans.blended import FOLLOWER_TIME_CONSTANT_S, perceive, perceived_acceleration, tremor
from cotransport.systems.humans.route import FELT_CAPACITY, felt_box, plan_waypoints, pursuit, route_summary
from cotransport.systems.model import Obstacle, object_surface_points, rotation_matrix, segment_box_interval

HAND_NAMES = ("x_ref_x", "x_ref_y", "x_ref_z", "v_ref_x", "v_ref_y", "v_ref_z", "effort_x", "effort_y", "effort_z",
              "stiffness", "damping", "weight", "wrist_stiffness", "wrist_damping", "goal_roll", "goal_pitch",
              "goal_yaw", "tremor_Fx", "tremor_Fy", "tremor_Fz", "tremor_tx", "tremor_ty", "tremor_tz", "tick_s",
              "assist_x", "assist_y", "assist_z")
HandCommand = namedview("HandCommand", HAND_NAMES)
"""The intent's command to the hand: the reference (m, W) and its velocity
(m/s, W), the effort (N, W), the impedance (N/m, N·s/m) and the weight w of
the reference (1 leading, 0 following), the wrist's impedance (N·m/rad,
N·m·s/rad) and goal attitude (rad), the tremor (N, N·m), the tick (s) and
the follower's assist (N, W: its share of what the perceived motion needs
on its load; :func:`assist_after`)."""

MEMORY_NAMES = ("engaged", "engaged_obstacle", "capacity_N", "still_s", "resolve", "resistance_s",
                "route_changes", "nearest_m", "idle_s", "initiative")
_Memory = namedview("ImpedanceMemory", MEMORY_NAMES)

_LOOKAHEAD_M = 0.15  # the route's carrot ahead of the object (route.pursuit)
_HELD_FRACTION = 0.3  # slower than this share of its pace its way, a push is held
_IDLE_FRACTION = 0.2  # slower than this share of its pace, the pair is idle
_STILL_M_PER_S = 0.005  # slower than this the object is at rest, for replanning
_IN_WAY_CLEARANCE_M = 0.03


MIN_HAND_PERIOD_S = 1e-4  # 10 kHz: far faster than a hand, and a run of T = 100 s stays at 1e6 steps


@dc.dataclass
class ImpedanceHumanConfig:
    """``human.model: !ImpedanceHumanConfig {...}`` (shorthand ``impedance``):
    the person of the paper's experiment. Each field's meaning and source:
    ``docs/human.md`` (*ImpedanceHuman*)."""

    # Weight of its own route when nothing it sees is in the way: 0 a
    # follower (its hand goes with the object), 1 a leader.
    leadership: float = 0.0
    # Assumption 1's follower: while it follows (weight 1 - w) it supplies
    # this share of the force the motion it perceives needs on the body it
    # feels (the load's mass times the acceleration plus its damper times the
    # velocity); below 1 / (1 + K1) = 0.5 with the paper's K1 (docs/human.md).
    follower_share: float = 0.35
    # Perception delay, s.
    reaction_delay_s: float = 0.2
    # Its pace along its own route, m/s.
    plan_speed_m_per_s: float = 0.08
    # Hand endpoint impedance: stiffness at rest N/m, its rise with the force
    # it exerts (N/m per N), damping N·s/m; the wrist's, N·m/rad and N·m·s/rad.
    stiffness_N_per_m: float = 300.0
    stiffness_per_force_per_m: float = 10.0
    damping_Ns_per_m: float = 40.0
    rot_stiffness_Nm_per_rad: float = 1.0
    rot_damping_Nms_per_rad: float = 0.2
    # It disagrees when the object would reach an obstacle it sees within
    # this time at its perceived approach speed, s, or comes closer than
    # react_distance_m; it agrees again once that obstacle is out of the way.
    ttc_react_s: float = 2.0
    react_distance_m: float = 0.05
    release_distance_m: float = 0.15
    # Effort while it disagrees or leads: the integral of its impedance force
    # over effort_time_constant_s, slewed at effort_rate_N_per_s, at most its
    # capacity; the capacity starts at max_push_N and fatigues toward
    # sustained_fraction of it with fatigue_time_constant_s while it strains,
    # recovering at the same rate. It relaxes with effort_relax_s otherwise.
    max_push_N: float = 60.0
    sustained_fraction: float = 0.55
    fatigue_time_constant_s: float = 5.0
    effort_time_constant_s: float = 1.0
    effort_rate_N_per_s: float = 150.0
    effort_relax_s: float = 1.0
    # A follower whose pair has not moved its way (slower than a fifth of its
    # pace) for this long takes the lead for the rest of the task, s (0: never).
    initiative_after_s: float = 2.0
    # A push held this long without a reason it sees makes it yield, s (0:
    # never); it plans again once carried replan_distance_m from there, or
    # once the object has stood still replan_after_s.
    yield_after_s: float = 2.7
    replan_distance_m: float = 0.15
    replan_after_s: float = 2.0
    # Tremor: standard deviation, N and N·m.
    force_noise_N: float = 0.1
    torque_noise_Nm: float = 0.002
    # How often the hand reads the state and sets its wrench, s (a numerical
    # choice: fast against the hand's impedance, the UR5e's 500 Hz loop).
    hand_period_s: float = 0.002

    name: typing.ClassVar[str] = "impedance"

    @property
    def bracing_distance_m(self) -> float:
        """How close to an obstacle it sees it reacts whatever the speed, m."""
        return self.react_distance_m

    def problems(self):
        if not self.hand_period_s >= MIN_HAND_PERIOD_S:
            yield "hand_period_s", f"must be >= {MIN_HAND_PERIOD_S} s (the object steps this often), got {self.hand_period_s}"
        for key in ("plan_speed_m_per_s", "stiffness_N_per_m", "ttc_react_s", "release_distance_m",
                    "fatigue_time_constant_s", "effort_time_constant_s", "effort_rate_N_per_s", "effort_relax_s"):
            if not getattr(self, key) > 0:
                yield key, f"must be > 0, got {getattr(self, key)}"
        for key in ("reaction_delay_s", "stiffness_per_force_per_m", "damping_Ns_per_m", "rot_stiffness_Nm_per_rad",
                    "rot_damping_Nms_per_rad", "react_distance_m", "max_push_N", "yield_after_s",
                    "replan_distance_m", "replan_after_s", "initiative_after_s", "force_noise_N", "torque_noise_Nm"):
            if not getattr(self, key) >= 0:
                yield key, f"must be >= 0, got {getattr(self, key)}"
        for key in ("leadership", "sustained_fraction"):
            if not 0 <= getattr(self, key) <= 1:
                yield key, f"must be in [0, 1], got {getattr(self, key)}"
        if not 0 <= self.follower_share < 1:
            yield "follower_share", f"must be in [0, 1), got {self.follower_share}"

    def wrench_period_s(self, Ts: float) -> float:
        """How long its wrench on the object is held, s (the object steps at least this often)."""
        return min(Ts, self.hand_period_s)

    def make(self, task: HumanTask) -> "ImpedanceHuman":
        return ImpedanceHuman(self, task)


@numba.njit(cache=True)
def hand_wrench(command, S, t, u_max):
    """u^h (6) of the hand on the present state S at time t from the held
    :data:`HandCommand` ``command``: force in W, torque in O, clipped to U^h."""
    R = rotation_matrix(S[3], S[4], S[5])
    v = R @ S[6:9]
    dt = t - command[23]
    K, B, w = command[9], command[10], command[11]
    u = np.empty(6)
    for i in range(3):
        x_ref = command[i] + command[3 + i] * dt
        u[i] = command[6 + i] + w * (K * (x_ref - S[i]) + B * (command[3 + i] - v[i])) + command[17 + i] + \
            command[24 + i]
        wrapped = (command[14 + i] - S[3 + i] + np.pi) % (2.0 * np.pi) - np.pi
        u[3 + i] = command[12] * wrapped - command[13] * S[9 + i] + command[20 + i]
    for i in range(6):
        u[i] = min(max(u[i], -u_max[i]), u_max[i])
    return u


@dc.dataclass
class Sight:
    """What it sees of the obstacles at the perceived state: the gap to the
    nearest (m), which one, and the time to contact at the approach speed (s)."""

    gap: float = math.inf
    obstacle: int = -1
    ttc: float = math.inf


def look(task: HumanTask, points_O, S_p, v_p) -> Sight:
    """The nearest obstacle it sees from the perceived state and velocity (W)."""
    if len(task.seen) == 0:
        return Sight()
    R = rotation_matrix(S_p[3], S_p[4], S_p[5])
    d, _, n = task.seen.distances(S_p[0:3] + points_O @ R.T)
    i, j = np.unravel_index(np.argmin(d), d.shape)
    approach = -float(v_p @ n[i, j])
    return Sight(gap=float(d[i, j]), obstacle=int(j), ttc=float(d[i, j]) / approach if approach > 1e-4 else math.inf)


def in_the_way(task: HumanTask, obstacle: int, position) -> bool:
    """Whether a seen box still stands between ``position`` and its goal: the
    object's bounding box swept straight there would meet it."""
    o = task.seen.all[obstacle]
    if o.kind != "box":
        return False
    reach = o.half_size + np.asarray(task.half_size) + _IN_WAY_CLEARANCE_M
    return segment_box_interval(np.asarray(position, float), np.asarray(task.goal_xyz, float),
                                o.center - reach, o.center + reach) is not None


def _at_most(force, capacity: float) -> np.ndarray:
    """``force`` scaled down to the magnitude ``capacity`` if it is larger."""
    magnitude = float(np.linalg.norm(force))
    return force * (capacity / magnitude) if magnitude > capacity else force


def capacity_after(c: ImpedanceHumanConfig, capacity: float, straining: bool, Ts: float) -> float:
    """The push it can make after a period: fatiguing toward its sustained
    force while it strains, recovering toward its maximum otherwise, N."""
    goal = c.sustained_fraction * c.max_push_N if straining else c.max_push_N
    return goal + (capacity - goal) * math.exp(-Ts / c.fatigue_time_constant_s)


def effort_after(c: ImpedanceHumanConfig, effort, force, weight: float, capacity: float, Ts: float) -> np.ndarray:
    """The effort after a period, N, W: the integral of its impedance force
    ``force`` weighted by its lead ``weight``, relaxing by the rest, slewed at
    ``effort_rate_N_per_s``, at most ``capacity``."""
    if c.max_push_N <= 0:
        return np.zeros(3)
    rate = weight * np.asarray(force) / c.effort_time_constant_s - (1.0 - weight) * effort / c.effort_relax_s
    speed = float(np.linalg.norm(rate))
    if speed > c.effort_rate_N_per_s:
        rate = rate * (c.effort_rate_N_per_s / speed)
    return _at_most(effort + Ts * rate, capacity)


def assist_after(c: ImpedanceHumanConfig, task: HumanTask, seen, previous, weight: float,
                 capacity: float) -> np.ndarray:
    """The follower's assist after a period, N, W: ``follower_share`` of the
    force the perceived motion needs on the load it feels (M_L a + D_L v,
    the acceleration by finite differences of the delayed velocity), times
    its following weight 1 - ``weight``, low-passed as BlendedHuman's, at
    most its ``capacity``."""
    Ts = task.time_step_s
    need = task.load_mass * perceived_acceleration(seen, Ts) + task.load_damping_N_s_per_m * seen.v_p
    return _at_most(previous + (Ts / FOLLOWER_TIME_CONSTANT_S) * ((1.0 - weight) * c.follower_share * need - previous),
                    capacity)


@dc.dataclass
class Mind:
    """The intent's memory (discrete state, unpacked)."""

    memory: np.ndarray  # :data:`MEMORY_NAMES`
    command: np.ndarray  # :data:`HandCommand`, the last one
    route: np.ndarray  # (k, 3) waypoints, m, W
    yield_point: np.ndarray  # (3,) where it last yielded, m, W
    felt: list  # Obstacle, oldest first
    history: np.ndarray  # (delay + 2, 12) states, newest first


def think(c: ImpedanceHumanConfig, task: HumanTask, points_O, delay_steps: int, mind: Mind, t: float,
          noise_sample) -> Mind:
    """One tick of the intent: the new :class:`Mind` (its command among it).
    Pure: ``mind`` (with the newest state first in its history) is unchanged."""
    Ts = task.time_step_s
    m = _Memory(mind.memory.copy())
    seen = perceive(mind.history, delay_steps)
    sight = look(task, points_O, seen.S_p, seen.v_p)
    threat = sight.gap < c.react_distance_m or sight.ttc < c.ttc_react_s
    engaged = m.engaged > 0.5
    if threat:
        engaged, m.engaged_obstacle = True, sight.obstacle
    elif engaged and not in_the_way(task, int(m.engaged_obstacle), seen.S_p[0:3]) and \
            (sight.gap > c.release_distance_m or sight.ttc == math.inf):
        engaged = False
    yielded = m.resolve == 0.0
    slow = float(np.linalg.norm(seen.v_p)) < _IDLE_FRACTION * c.plan_speed_m_per_s
    m.idle_s = m.idle_s + Ts if slow and not yielded else 0.0
    if c.initiative_after_s > 0 and m.idle_s > c.initiative_after_s:
        m.initiative = 1.0
    leads = engaged or (m.initiative > 0.5 and not yielded)
    weight = 1.0 if leads else (0.0 if yielded else c.leadership)

    # Its way: along its route at its pace (pure pursuit from the perceived
    # position); the spring across the route, the damper along it.
    route = route_summary(mind.route)
    carrot, tangent, remaining = pursuit(seen.S_p[0:3], route)
    speed = c.plan_speed_m_per_s * min(1.0, remaining / _LOOKAHEAD_M)
    previous = HandCommand(mind.command)
    effort = np.array([previous.effort_x, previous.effort_y, previous.effort_z])
    K = c.stiffness_N_per_m + c.stiffness_per_force_per_m * float(np.linalg.norm(effort))
    offset = carrot - seen.S_now[0:3]
    across = offset - (offset @ tangent) * tangent
    force = K * across + c.damping_Ns_per_m * (speed * tangent - seen.v_now)

    pushed = force + effort + np.asarray(mind.command[24:27])  # all it pushes with, its load model's share too
    held = (weight > 0.5 and not engaged and not yielded
            and float(np.linalg.norm(pushed)) > 0.5 * c.damping_Ns_per_m * c.plan_speed_m_per_s
            and float(seen.v_p @ tangent) < _HELD_FRACTION * c.plan_speed_m_per_s)
    m.capacity_N = capacity_after(c, m.capacity_N, engaged or held, Ts)
    effort = effort_after(c, effort, force, weight, m.capacity_N, Ts)

    route_points, felt, yield_point = mind.route, list(mind.felt), mind.yield_point
    m.resistance_s = m.resistance_s + Ts if held else max(0.0, m.resistance_s - Ts)
    if c.yield_after_s > 0 and m.resistance_s >= c.yield_after_s and not yielded:  # it yields
        m.resolve, m.resistance_s, yield_point = 0.0, 0.0, seen.S_p[0:3].copy()
        felt = (felt + [felt_box(seen.S_p, task.half_size, pushed)])[-FELT_CAPACITY:]
        effort = np.zeros(3)
    m.still_s = m.still_s + Ts if float(np.linalg.norm(seen.v_p)) < _STILL_M_PER_S else 0.0
    moved_on = c.replan_distance_m > 0 and np.linalg.norm(seen.S_p[0:3] - yield_point) > c.replan_distance_m
    if yielded and (moved_on or m.still_s > c.replan_after_s):  # and tries again, its own way
        route_points = plan_waypoints(task, seen.S_p[0:3], felt)
        m.resolve, m.route_changes = 1.0, m.route_changes + 1

    m.engaged, m.nearest_m = float(engaged), sight.gap
    noise = tremor(c, np.asarray(mind.command[17:23]), noise_sample, Ts)
    assist = assist_after(c, task, seen, np.asarray(mind.command[24:27]), weight, m.capacity_N)
    command = np.concatenate([seen.S_now[0:3] + across, speed * tangent, effort,
                              [K, c.damping_Ns_per_m, weight, c.rot_stiffness_Nm_per_rad, c.rot_damping_Nms_per_rad],
                              task.goal_rpy, noise, [t], assist])
    return Mind(memory=m[:], command=command, route=route_points, yield_point=yield_point, felt=felt,
                history=mind.history)


def intent_of(mind: Mind) -> np.ndarray:
    """The ``intent`` port's vector (:data:`HumanIntent`)."""
    m, h = _Memory(mind.memory), HandCommand(mind.command)
    return np.array([h.weight, m.resolve, m.resistance_s, m.nearest_m, m.route_changes,
                     math.hypot(h.effort_x, h.effort_y, h.effort_z)])


class ImpedanceHuman(LeafSystem):
    """A person's arm as an impedance about the way it intends (module doc,
    ``docs/human.md``).

    Input ports:
        object_state (12): S, the object's true state (the hand acts on it
            at once; the intent perceives it with delay).
        noise (6): standard normal samples, one per Ts (a RandomSource).
    Output ports:
        human_wrench (6): u^h, force W N, torque O N·m, at the centre of
            mass: the hand's impedance on the present state (feedthrough).
        intent (6): :data:`HumanIntent`.
    """

    def __init__(self, config: ImpedanceHumanConfig, task: HumanTask):
        super().__init__()
        self._config, self._task = c, t = config, task
        self._delay_steps = int(round(c.reaction_delay_s / t.time_step_s))
        self._points_O = object_surface_points(t.half_size)
        self._u_max = t.u_max
        self._route_capacity = 2 + 2 * (sum(o.kind == "box" for o in t.seen.all) + FELT_CAPACITY)
        self._state_port = self.DeclareVectorInputPort("object_state", 12)
        self._noise_port = self.DeclareVectorInputPort("noise", 6)
        command = np.zeros(len(HAND_NAMES))
        command[0:3], command[9:12] = t.start[0:3], (c.stiffness_N_per_m, c.damping_Ns_per_m, c.leadership)
        command[12:17] = (c.rot_stiffness_Nm_per_rad, c.rot_damping_Nms_per_rad, *t.goal_rpy)
        memory = _Memory(np.zeros(len(MEMORY_NAMES)))
        memory.capacity_N, memory.resolve, memory.nearest_m = c.max_push_N, 1.0, math.inf
        self._command_index = self.DeclareDiscreteState(command)
        self._memory_index = self.DeclareDiscreteState(memory[:])
        self._intent_index = self.DeclareDiscreteState(np.array([c.leadership, 1.0, 0.0, math.inf, 0.0, 0.0]))
        self._route_index = self.DeclareDiscreteState(self._pack_route(plan_waypoints(t)))
        self._yield_index = self.DeclareDiscreteState(t.start[0:3].copy())
        self._felt_index = self.DeclareDiscreteState(np.zeros(1 + 6 * FELT_CAPACITY))
        self._history_index = self.DeclareDiscreteState(np.tile(t.start, self._delay_steps + 2))
        self._hand_index = self.DeclareDiscreteState(6)
        self.DeclarePeriodicDiscreteUpdateEvent(t.time_step_s, 0.0, self._update)
        self.DeclarePeriodicDiscreteUpdateEvent(c.wrench_period_s(t.time_step_s), 0.0, self._hold)
        self.DeclareStateOutputPort("human_wrench", self._hand_index)
        self.DeclareStateOutputPort("intent", self._intent_index)

    @property
    def config(self) -> ImpedanceHumanConfig:
        return self._config

    def route(self, context) -> np.ndarray:
        """The route it follows now, (k, 3) waypoints, m, W."""
        packed = context.get_discrete_state(self._route_index).CopyToVector()
        return packed[1:1 + 3 * int(packed[0])].reshape(-1, 3)

    def felt(self, context) -> list:
        """The boxes it has felt (Obstacle, oldest first)."""
        packed = context.get_discrete_state(self._felt_index).CopyToVector()
        rows = packed[1:1 + 6 * int(packed[0])].reshape(-1, 6)
        return [Obstacle(name="felt", kind="box", known_by="human", center=r[0:3], half_size=r[3:6]) for r in rows]

    def command(self, context) -> HandCommand:
        """The hand's command held now."""
        return HandCommand(context.get_discrete_state(self._command_index).CopyToVector())

    def _pack_route(self, points) -> np.ndarray:
        packed = np.zeros(1 + 3 * self._route_capacity)
        packed[0] = len(points)
        packed[1:1 + 3 * len(points)] = np.asarray(points, float).ravel()
        return packed

    def _hold(self, context, discrete_state) -> None:
        """The hand's wrench on the state at this tick, held until the next."""
        command = context.get_discrete_state(self._command_index).get_value()
        discrete_state.set_value(self._hand_index, hand_wrench(command, self._state_port.Eval(context),
                                                               context.get_time(), self._u_max))

    def _update(self, context, discrete_state) -> None:
        state = context.get_discrete_state
        history = state(self._history_index).CopyToVector().reshape(-1, 12)
        history = np.vstack([self._state_port.Eval(context), history[:-1]])
        mind = Mind(memory=state(self._memory_index).CopyToVector(),
                    command=state(self._command_index).CopyToVector(), route=self.route(context),
                    yield_point=state(self._yield_index).CopyToVector(), felt=self.felt(context), history=history)
        mind = think(self._config, self._task, self._points_O, self._delay_steps, mind, context.get_time(),
                     self._noise_port.Eval(context))
        discrete_state.set_value(self._command_index, mind.command)
        discrete_state.set_value(self._memory_index, mind.memory)
        discrete_state.set_value(self._intent_index, intent_of(mind))
        discrete_state.set_value(self._route_index, self._pack_route(mind.route))
        discrete_state.set_value(self._yield_index, mind.yield_point)
        felt = np.zeros(1 + 6 * FELT_CAPACITY)
        felt[0] = len(mind.felt)
        for i, o in enumerate(mind.felt):
            felt[1 + 6 * i:7 + 6 * i] = np.concatenate([o.center, o.half_size])
        discrete_state.set_value(self._felt_index, felt)
        discrete_state.set_value(self._history_index, history.ravel())
