"""BlendedHuman: the leader/follower human of the project's studies.

Ports: ``object_state`` (12, S: position W m, Z-Y-X angles rad, velocity
and angular velocity in O) and ``noise`` (6, standard normal, one sample per
Ts) in; ``human_wrench`` (6, u^h: force in W N, torque in O N·m, at the
centre of mass, held over Ts) and ``intent`` (6, :data:`HumanIntent`) out.

The model is a homotopy blend (Evrard & Kheddar 2009) of a follower, the
human of the paper's Assumption 1 (u^h = p u*, reached without reading u*),
and a leader along its own route around what it sees (C_h)::

    u^h = (1 - lambda) u_follow + lambda u_lead + tremor,   clipped to U^h

It perceives the object's motion through a reaction delay, acts with its
arm's impedance on the present state, never reads the robot's plan, and
changes its mind after a held push. Randomness (tremor) comes only through
the ``noise`` port; every memory is discrete state in the Context.

``docs/human.md`` describes the model, each parameter and its source.
"""
import dataclasses as dc
import math
import typing

import numpy as np
from pydrake.systems.framework import LeafSystem

from cotransport.systems.humans.base import HumanTask
from cotransport.systems.humans.minimum_jerk import MinimumJerkPath
from cotransport.systems.humans.route import (FELT_CAPACITY, LOOKAHEAD_M, felt_box, plan_waypoints, pursuit,
                                              route_summary)
from cotransport.systems.model import Obstacle, object_surface_points, rotation_matrix_WB

__all__ = ["BlendedHuman", "BlendedHumanConfig", "felt_box", "plan_waypoints", "step"]

_NOISE_TIME_CONSTANT_S = 0.2
_CONTACT_DISTANCE_M = 0.03
FOLLOWER_TIME_CONSTANT_S = 0.1
_HELD_SPEED_M_PER_S = 0.02  # slower than this the way it pushes, a push is held


@dc.dataclass
class BlendedHumanConfig:
    """``human.model: !BlendedHumanConfig {...}`` (the default; shorthand
    ``blended``). Each field's meaning and source: ``docs/human.md``."""

    # 0 a pure follower (Assumption 1), 1 a leader along its own plan.
    leadership: float = 0.0
    # Follower: the share of the needed input it supplies; the arm's
    # viscosity it does not compensate, N·s/m.
    follower_share: float = 0.3
    follower_damping_Ns_per_m: float = 10.0
    # Perception delay, s.
    reaction_delay_s: float = 0.15
    # Leader impedance: N/m and N·s/m; N·m/rad and N·m·s/rad.
    stiffness_N_per_m: float = 200.0
    damping_Ns_per_m: float = 40.0
    rot_stiffness_Nm_per_rad: float = 1.0
    rot_damping_Nms_per_rad: float = 0.2
    # Average speed of its own minimum-jerk plan, m/s.
    plan_speed_m_per_s: float = 0.2
    # Distance at which it reacts to an obstacle it sees, m.
    obstacle_influence_m: float = 0.25
    # At close range: "brace" (a spring of obstacle_brace_stiffness_N_per_m
    # within obstacle_brace_distance_m) or "khatib" (Khatib's potential with
    # eta = obstacle_repulsion_Nm2 on the perceived gap).
    obstacle_reaction: str = "brace"
    obstacle_brace_stiffness_N_per_m: float = 1000.0
    obstacle_brace_distance_m: float = 0.07
    obstacle_repulsion_Nm2: float = 0.002
    # Within obstacle_influence_m, how hard it resists the object's approach
    # to what it sees, N per m/s of approach (0: not at all), and how long it
    # holds the object off it before steering around it, s (0: at once).
    resist_approach_Ns_per_m: float = 0.0
    hold_s: float = 0.0
    # Time constant of the leadership blend, s.
    blend_time_constant_s: float = 0.3
    # A push held this long makes it yield, s (0: never).
    yield_after_s: float = 1.5
    # Change its mind after a held push and plan again once carried
    # replan_distance_m on; false: yield for good, from a pull above U^h/2.
    change_intent: bool = True
    replan_distance_m: float = 0.15
    # Tremor: standard deviation, N and N·m.
    force_noise_N: float = 0.1
    torque_noise_Nm: float = 0.002
    # Effort while its own way is not followed: the integral of its leading
    # force over effort_time_constant_s, at most max_push_N (0: none),
    # changing at most at effort_rate_N_per_s.
    max_push_N: float = 0.0
    effort_time_constant_s: float = 1.0
    effort_rate_N_per_s: float = 200.0

    name: typing.ClassVar[str] = "blended"

    @property
    def bracing_distance_m(self) -> float:
        """How close to an obstacle it sees this human braces, m."""
        return self.obstacle_brace_distance_m

    def problems(self):
        """(field, problem) pairs for every value out of range."""
        for key in ("stiffness_N_per_m", "plan_speed_m_per_s", "obstacle_influence_m", "blend_time_constant_s",
                    "effort_time_constant_s"):
            if not getattr(self, key) > 0:
                yield key, f"must be > 0, got {getattr(self, key)}"
        for key in ("damping_Ns_per_m", "rot_stiffness_Nm_per_rad", "rot_damping_Nms_per_rad",
                    "obstacle_brace_stiffness_N_per_m", "obstacle_brace_distance_m", "obstacle_repulsion_Nm2",
                    "follower_damping_Ns_per_m", "yield_after_s", "force_noise_N", "torque_noise_Nm",
                    "reaction_delay_s", "replan_distance_m", "max_push_N", "effort_rate_N_per_s",
                    "resist_approach_Ns_per_m", "hold_s"):
            if not getattr(self, key) >= 0:
                yield key, f"must be >= 0, got {getattr(self, key)}"
        if not 0 <= self.leadership <= 1:
            yield "leadership", f"must be in [0, 1], got {self.leadership}"
        if not 0 <= self.follower_share < 1:
            yield "follower_share", f"must be in [0, 1), got {self.follower_share}"
        if not isinstance(self.change_intent, bool):
            yield "change_intent", f"must be true or false, got {self.change_intent!r}"
        if self.obstacle_reaction not in ("brace", "khatib"):
            yield "obstacle_reaction", f"must be 'brace' or 'khatib', got {self.obstacle_reaction!r}"

    def make(self, task: HumanTask) -> "BlendedHuman":
        return BlendedHuman(self, task)


# --------------------------------------------------------------------------
# The pieces of one tick, pure functions of what the human perceives
# --------------------------------------------------------------------------

@dc.dataclass(frozen=True)
class Perception:
    """What the human has at a tick: the present state (its arm feels it) and
    the perceived, delayed one (its decisions use it), world velocities, m/s."""

    S_now: np.ndarray
    v_now: np.ndarray
    S_p: np.ndarray
    S_pp: np.ndarray  # one period older than S_p
    v_p: np.ndarray


def perceive(history: np.ndarray, delay_steps: int) -> Perception:
    """The perception from the state history (newest first, (k, 12))."""
    S_now, S_p, S_pp = history[0], history[delay_steps], history[delay_steps + 1]
    return Perception(S_now=S_now, v_now=rotation_matrix_WB(S_now[3:6]) @ S_now[6:9], S_p=S_p, S_pp=S_pp,
                      v_p=rotation_matrix_WB(S_p[3:6]) @ S_p[6:9])


def perceived_acceleration(seen: Perception, Ts: float) -> np.ndarray:
    """The object's acceleration it perceives, m/s², W: finite differences of the delayed velocity."""
    return (seen.v_p - rotation_matrix_WB(seen.S_pp[3:6]) @ seen.S_pp[6:9]) / Ts


def follower_wrench(c: BlendedHumanConfig, task: HumanTask, seen: Perception, previous: np.ndarray,
                    Ts: float) -> np.ndarray:
    """Assumption 1's follower: ``follower_share`` of the input the perceived
    motion needs, less the arm's viscosity, low-passed (voluntary force
    control is slow; the low-pass also ignores finite-difference noise)."""
    a_W = perceived_acceleration(seen, Ts)
    alpha_B = (seen.S_p[9:12] - seen.S_pp[9:12]) / Ts
    u = c.follower_share * np.concatenate([task.mass * a_W, np.asarray(task.inertia_diagonal) * alpha_B])
    u[0:3] -= c.follower_damping_Ns_per_m * seen.v_p
    return previous + (Ts / FOLLOWER_TIME_CONSTANT_S) * (u - previous)


def wrist_torque(c: BlendedHumanConfig, task: HumanTask, S_now) -> np.ndarray:
    """The wrist's rotational impedance toward the goal attitude, N·m."""
    wrapped = (task.goal_rpy - S_now[3:6] + np.pi) % (2 * np.pi) - np.pi
    return c.rot_stiffness_Nm_per_rad * wrapped - c.rot_damping_Nms_per_rad * S_now[9:12]


def route_pull(c: BlendedHumanConfig, seen: Perception, route) -> np.ndarray:
    """Pure pursuit along the route, N, W: a spring across it toward the point
    ``LOOKAHEAD_M`` ahead and, along it, the damper at the preferred pace."""
    carrot, tangent, remaining = pursuit(seen.S_p[0:3], route)
    speed = c.plan_speed_m_per_s * min(1.0, remaining / LOOKAHEAD_M)
    offset = carrot - seen.S_now[0:3]
    across = offset - (offset @ tangent) * tangent
    return c.stiffness_N_per_m * across + c.damping_Ns_per_m * (speed * tangent - seen.v_now)


def plan_pull(c: BlendedHumanConfig, path: MinimumJerkPath, t: float, seen: Perception) -> np.ndarray:
    """The impedance along its clock plan (the first minimum-jerk plan), N, W."""
    p_plan, v_plan = path(t)
    return c.stiffness_N_per_m * (p_plan - seen.S_now[0:3]) + c.damping_Ns_per_m * (v_plan - seen.v_now)


def avoidance(c: BlendedHumanConfig, task: HumanTask, points_O, seen: Perception, route):
    """(bracing force N, steering force N, distance to the nearest obstacle
    it sees m, the unit normal from it toward the object). Which obstacle and
    which way come from the perceived state; the springs act on the present
    one."""
    if len(task.seen) == 0:
        return np.zeros(3), np.zeros(3), np.inf, np.zeros(3)
    R = rotation_matrix_WB(seen.S_p[3:6])
    P = seen.S_p[0:3] + points_O @ R.T
    d, _, n = task.seen.distances(P)
    i, j = np.unravel_index(np.argmin(d), d.shape)
    nearest = float(d[i, j])
    force, steer = np.zeros(3), np.zeros(3)
    if nearest < c.obstacle_influence_m:
        if c.obstacle_reaction == "brace":
            P_now = seen.S_now[0:3] + points_O[i] @ rotation_matrix_WB(seen.S_now[3:6]).T
            gap = float(task.seen.distances(P_now[None, :])[0][0, j])
            force += c.obstacle_brace_stiffness_N_per_m * max(0.0, c.obstacle_brace_distance_m - gap) * n[i, j]
        else:  # "khatib": the potential field on the perceived, delayed gap
            dist = max(nearest, 0.01)
            force += c.obstacle_repulsion_Nm2 * (1.0 / dist - 1.0 / c.obstacle_influence_m) / dist**2 * n[i, j]
        # It resists the object's approach to what it sees: a one-sided damper
        # on the present velocity along the perceived normal.
        approach = -float(seen.v_now @ n[i, j])
        force += c.resist_approach_Ns_per_m * max(0.0, approach) * n[i, j]
        steer = route_pull(c, seen, route)
    return force, steer, nearest, n[i, j]


def lead(c: BlendedHumanConfig, leadership: float, resolve: float, yielded: bool, pull, brace, steer, wrist,
         nearest: float, Ts: float):
    """The blend: (new leadership, u_lead (6), push along its own way (3)).

    lambda relaxes toward min(1, leadership x resolve + proximity), the
    proximity rising from 0 at the reaction distance (the bracing distance
    once it has yielded) to 1 at contact; the push is its pull along its plan
    or route, and its steering unless it has yielded (not its bracing)."""
    if yielded:
        steer = np.zeros(3)
    reach = c.obstacle_brace_distance_m if yielded else c.obstacle_influence_m
    proximity = float(np.clip((reach - nearest) / max(reach - _CONTACT_DISTANCE_M, 1e-9), 0.0, 1.0))
    plan_weight = c.leadership * resolve
    target = min(1.0, plan_weight + proximity)
    leadership += (Ts / max(c.blend_time_constant_s, Ts)) * (target - leadership)
    if plan_weight + proximity > 1e-9:
        u_plan, u_avoid = np.concatenate([pull, wrist]), np.concatenate([brace + steer, wrist])
        u_lead = (plan_weight * u_plan + proximity * u_avoid) / (plan_weight + proximity)
    else:
        u_lead = np.zeros(6)
    if c.change_intent:
        weight = plan_weight + (0.0 if yielded else proximity)
        push = (plan_weight * pull + (0.0 if yielded else proximity) * steer) / weight if weight > 1e-9 \
            else np.zeros(3)
    else:
        push = pull
    return leadership, u_lead, push


def push_held(c: BlendedHumanConfig, task: HumanTask, resolve: float, yielded: bool, push, v_p) -> bool:
    """Whether its push along its own way is held: above its threshold while
    the object moves its way slower than 2 cm/s. With ``change_intent`` the
    threshold is half the push its damper makes against a stopped object;
    without, half of U^h, and only while its own plan dominates."""
    if c.change_intent:
        threshold, counts = 0.5 * c.damping_Ns_per_m * c.plan_speed_m_per_s, not yielded
    else:
        threshold, counts = 0.5 * task.force_limit, c.leadership * resolve > 0.5
    push_norm = np.linalg.norm(push)
    return bool(counts and push_norm > threshold and v_p @ push / max(push_norm, 1e-9) < _HELD_SPEED_M_PER_S)


def resistance_felt(c: BlendedHumanConfig, task: HumanTask, resistance: float, resolve: float, yielded: bool,
                    push, v_p, Ts: float) -> float:
    """The time its push has been held (:func:`push_held`), s: it grows
    while held and unwinds otherwise."""
    if push_held(c, task, resolve, yielded, push, v_p):
        return resistance + Ts
    return max(0.0, resistance - Ts)


def effort(c: BlendedHumanConfig, previous: np.ndarray, lead_force, leadership: float, Ts: float) -> np.ndarray:
    """The force it adds the longer its own way is not followed, N, W: the
    integral of its leading impedance force ``lead_force`` over
    ``effort_time_constant_s``, weighted by its leadership (relaxing at the
    same time constant as it follows), changing at most at
    ``effort_rate_N_per_s`` and at most ``max_push_N`` in magnitude. The
    impedance force vanishes once the object goes its way at its pace and
    turns against an object that goes faster, so the effort regulates the
    motion it wants, not a force."""
    if c.max_push_N <= 0:
        return np.zeros(3)
    rate = (leadership * np.asarray(lead_force) - (1.0 - leadership) * previous) / c.effort_time_constant_s
    speed = float(np.linalg.norm(rate))
    if speed > c.effort_rate_N_per_s:
        rate = rate * (c.effort_rate_N_per_s / speed)
    grown = previous + Ts * rate
    magnitude = float(np.linalg.norm(grown))
    return grown * (c.max_push_N / magnitude) if magnitude > c.max_push_N else grown


def tremor(c: BlendedHumanConfig, previous: np.ndarray, sample: np.ndarray, Ts: float) -> np.ndarray:
    """Ornstein-Uhlenbeck tremor (time constant 0.2 s) from standard normal samples."""
    decay = Ts / _NOISE_TIME_CONSTANT_S
    sigma = np.array([c.force_noise_N] * 3 + [c.torque_noise_Nm] * 3)
    return (1.0 - decay) * previous + sigma * math.sqrt(2.0 * decay) * sample


# --------------------------------------------------------------------------
# The system
# --------------------------------------------------------------------------

@dc.dataclass
class HumanMemory:
    """The human's discrete state, unpacked (see BlendedHuman)."""

    intent: np.ndarray  # HumanIntent: leadership, resolve, resistance, nearest, route changes, effort
    route: np.ndarray  # (k, 3) waypoints, m, W
    yield_point: np.ndarray  # where it last yielded, m, W
    felt: list  # Obstacle, oldest first
    noise: np.ndarray
    follow: np.ndarray
    effort: np.ndarray  # the force it adds while it disagrees, N, W
    near_s: float  # how long the object has been within reach of something it sees, s
    history: np.ndarray  # (delay + 2, 12) states, newest first


class BlendedHuman(LeafSystem):
    """A leader/follower human (see the module doc and ``docs/human.md``).

    Input ports:
        object_state (12): S, the object's true state (perceived with delay).
        noise (6): standard normal samples, one per Ts (a RandomSource).
    Output ports:
        human_wrench (6): u^h, force W N, torque O N·m, at the centre of mass.
        intent (6): leadership lambda, resolve (1 while it keeps its own plan,
            0 once it has yielded), resistance felt (s), distance to the
            nearest obstacle it sees (m), route changes (count), effort (N).

    Its route, the boxes it has felt, where it last yielded and its intent
    are discrete state.
    """

    def __init__(self, config: "BlendedHumanConfig", task: HumanTask):
        super().__init__()
        self._config, self._task = c, t = config, task
        self._delay_steps = int(round(c.reaction_delay_s / t.time_step_s))
        self._path = MinimumJerkPath(plan_waypoints(t), c.plan_speed_m_per_s)
        # Room for every route over the seen and felt boxes: two via points a box.
        self._route_capacity = 2 + 2 * (sum(o.kind == "box" for o in t.seen.all) + FELT_CAPACITY)
        self._points_O = object_surface_points(t.half_size)
        self._state_port = self.DeclareVectorInputPort("object_state", 12)
        self._noise_port = self.DeclareVectorInputPort("noise", 6)
        self._wrench_index = self.DeclareDiscreteState(6)
        self._intent_index = self.DeclareDiscreteState(np.array([c.leadership, 1.0, 0.0, np.inf, 0.0, 0.0]))
        self._route_index = self.DeclareDiscreteState(self._pack_route(self._path.waypoints))
        self._yield_index = self.DeclareDiscreteState(t.start[0:3].copy())
        self._felt_index = self.DeclareDiscreteState(np.zeros(1 + 6 * FELT_CAPACITY))  # count, (centre, half) each
        self._noise_index = self.DeclareDiscreteState(6)
        self._follow_index = self.DeclareDiscreteState(6)
        self._effort_index = self.DeclareDiscreteState(3)
        self._near_index = self.DeclareDiscreteState(1)
        self._history_index = self.DeclareDiscreteState(np.tile(t.start, self._delay_steps + 2))
        self.DeclarePeriodicDiscreteUpdateEvent(t.time_step_s, 0.0, self._update)
        self.DeclareStateOutputPort("human_wrench", self._wrench_index)
        self.DeclareStateOutputPort("intent", self._intent_index)

    @property
    def config(self) -> BlendedHumanConfig:
        return self._config

    @property
    def plan(self) -> MinimumJerkPath:
        return self._path

    def route(self, context) -> np.ndarray:
        """The route the human is following now, (k, 3) waypoints, m, W."""
        packed = context.get_discrete_state(self._route_index).CopyToVector()
        return packed[1:1 + 3 * int(packed[0])].reshape(-1, 3)

    def felt(self, context) -> list:
        """The boxes it has felt (Obstacle, oldest first)."""
        packed = context.get_discrete_state(self._felt_index).CopyToVector()
        rows = packed[1:1 + 6 * int(packed[0])].reshape(-1, 6)
        return [Obstacle(name="felt", kind="box", known_by="human", center=r[0:3], half_size=r[3:6]) for r in rows]

    def _pack_felt(self, boxes: list) -> np.ndarray:
        packed = np.zeros(1 + 6 * FELT_CAPACITY)
        boxes = boxes[-FELT_CAPACITY:]
        packed[0] = len(boxes)
        for i, o in enumerate(boxes):
            packed[1 + 6 * i:7 + 6 * i] = np.concatenate([o.center, o.half_size])
        return packed

    def _pack_route(self, points: np.ndarray) -> np.ndarray:
        packed = np.zeros(1 + 3 * self._route_capacity)
        packed[0] = len(points)
        packed[1:1 + 3 * len(points)] = np.asarray(points, float).ravel()
        return packed

    def _memory(self, context) -> HumanMemory:
        state = context.get_discrete_state
        return HumanMemory(intent=state(self._intent_index).CopyToVector(), route=self.route(context),
                           yield_point=state(self._yield_index).CopyToVector(), felt=self.felt(context),
                           noise=state(self._noise_index).CopyToVector(),
                           follow=state(self._follow_index).CopyToVector(),
                           effort=state(self._effort_index).CopyToVector(),
                           near_s=float(state(self._near_index).GetAtIndex(0)),
                           history=state(self._history_index).CopyToVector().reshape(-1, 12))

    def _update(self, context, discrete_state):
        memory = self._memory(context)
        memory.history = np.vstack([self._state_port.Eval(context), memory.history[:-1]])
        wrench, memory = step(self._config, self._task, self._path, self._points_O, self._delay_steps, memory,
                              context.get_time(), self._noise_port.Eval(context))
        discrete_state.set_value(self._wrench_index, wrench)
        discrete_state.set_value(self._intent_index, memory.intent)
        discrete_state.set_value(self._route_index, self._pack_route(memory.route))
        discrete_state.set_value(self._yield_index, memory.yield_point)
        discrete_state.set_value(self._felt_index, self._pack_felt(memory.felt))
        discrete_state.set_value(self._noise_index, memory.noise)
        discrete_state.set_value(self._follow_index, memory.follow)
        discrete_state.set_value(self._effort_index, memory.effort)
        discrete_state.set_value(self._near_index, [memory.near_s])
        discrete_state.set_value(self._history_index, memory.history.ravel())


def step(c: BlendedHumanConfig, task: HumanTask, path: MinimumJerkPath, points_O, delay_steps: int,
         memory: HumanMemory, t: float, noise_sample: np.ndarray):
    """One tick of the human: (u^h (6), its memory after the tick). Pure:
    ``memory`` (with the newest state first in its history) is not changed."""
    Ts = task.time_step_s
    seen = perceive(memory.history, delay_steps)
    u_follow = follower_wrench(c, task, seen, memory.follow, Ts)
    leadership, resolve, resistance, _, changes, _ = memory.intent
    route = route_summary(memory.route)
    yielded = c.change_intent and resolve == 0.0
    wrist = wrist_torque(c, task, seen.S_now)
    pull = route_pull(c, seen, route) if changes > 0 else plan_pull(c, path, t, seen)
    brace, steer, nearest, normal = avoidance(c, task, points_O, seen, route)
    near_s = memory.near_s + Ts if nearest < c.obstacle_influence_m else 0.0
    if near_s < c.hold_s:  # it first holds the object off what it sees, expecting its partner to turn
        steer = np.zeros(3)
    leadership, u_lead, push = lead(c, leadership, resolve, yielded, pull, brace, steer, wrist, nearest, Ts)
    resistance = resistance_felt(c, task, resistance, resolve, yielded, push, seen.v_p, Ts)
    own = effort(c, memory.effort, u_lead[0:3], leadership, Ts)
    felt, yield_point, waypoints = list(memory.felt), memory.yield_point, memory.route
    if c.yield_after_s > 0 and resistance >= c.yield_after_s and resolve > 0:  # it yields
        resolve, yield_point = 0.0, seen.S_p[0:3].copy()
        if c.change_intent:
            resistance = 0.0
            felt = (felt + [felt_box(seen.S_p, task.half_size, push)])[-FELT_CAPACITY:]
    if yielded and c.replan_distance_m > 0 and np.linalg.norm(seen.S_p[0:3] - yield_point) > c.replan_distance_m:
        waypoints = plan_waypoints(task, seen.S_p[0:3], memory.felt)  # and tries again, its own way
        resolve, changes = 1.0, changes + 1
    noise = tremor(c, memory.noise, noise_sample, Ts)
    u = (1.0 - leadership) * u_follow + leadership * u_lead + noise
    u[0:3] += own  # its own, whatever the blend: a person pushing hard leads
    after = HumanMemory(intent=np.array([leadership, resolve, resistance, nearest, changes, np.linalg.norm(own)]),
                        route=waypoints, yield_point=yield_point, felt=felt, noise=noise, follow=u_follow,
                        effort=own, near_s=near_s, history=memory.history)
    return np.clip(u, -task.u_max, task.u_max), after
