"""Simulated humans: LeafSystems that output the human's wrench u^h on the object.

Every human outputs ``human_wrench`` (6): force in world axes (N) and torque
in the object's axes (N·m), referred to the object's centre of mass (the
paper's u^h), held over each period Ts.

:class:`BlendedHuman` is the model of the project's studies, a homotopy blend
of two roles (Evrard & Kheddar, "Homotopy switching model for dyad haptic
interaction in physical collaborative tasks", 2009)::

    u^h = (1 - lambda) u_follow + lambda u_lead + noise,   clipped to U^h

* follower (the human of the paper's Assumption 1): supplies the share
  ``follower_share`` of the input that the motion it perceives needs, u_follow
  = share [M a_W; J dw/dt], from the object's perceived acceleration (finite
  differences of the delayed perceived velocity). It follows the motion the
  robot induces and keeps its felt force small; with share = p it converges to
  u^h = p u*, Assumption 1, without ever reading u*. Its response is
  low-passed with a 0.1 s time constant (voluntary force control is slow).
  The default share is 0.3, below the robot's p = 0.5: with a robot that
  mirrors the human (alpha = 0) a delayed follower supplying half of the
  acceleration it perceives is unstable (set ``human.follower_share: 0.5``
  for the human of Assumption 1 exactly). Less the viscous part of
  the arm's impedance, ``follower_damping`` times the velocity: a person
  walking with the object does not feed its motion without limit (without
  it, a robot that mirrors the human, alpha = 0, and a human that supplies
  half of the acceleration it feels sustain any acceleration forever).
* leader: a saturated spring-damper (impedance) pulling the object along the
  human's own plan, a minimum-jerk path (Flash & Hogan 1985) from the start
  to its own goal, over (or under) each box it sees that the straight path
  would cross (via points where it enters and leaves the box's shadow), at
  ``plan_speed_m_per_s``; and, within ``obstacle_influence_m`` of an
  obstacle it sees, steering along that route: the same spring-damper toward
  a point 0.15 m ahead of the object on the route (pure pursuit, so that it
  acts from wherever the object is, not from where a clock says it should
  be), plus, at close range, bracing: the arm co-contracts and pushes away
  from the obstacle as a spring of ``obstacle_brace_stiffness_N_per_m``
  (1000 N/m, the top of the endpoint stiffness a co-contracting arm reaches,
  Burdet et al. 2001) within ``obstacle_brace_distance_m`` (7 cm: the force
  limit at contact), so that it intervenes near obstacles the robot may not
  know. Which obstacle, which route point and which way to push come from
  the perceived (delayed) state; the spring-dampers are the arm's impedance
  and act on the current state, as the plan-following one does. In either
  role the wrist holds the object's attitude (the rotational spring-damper
  toward the goal orientation): a person steering around an obstacle does
  not let the box spin.

  ``obstacle_reaction: khatib`` replaces the bracing by Khatib's repulsive
  potential (1986), eta (1/d - 1/d0) / d² on the perceived gap (the model of
  earlier versions). Its stiffness near contact, ~5000 N/m at 3 cm, behind
  the 150 ms perception delay, is an unstable loop: a start 2 cm from a wall
  the human sees throws the 10 kg object 0.4 m away in 0.5 s and back
  through the wall, and with a robot that mirrors the human (alpha = 0) Fig.
  3 diverges. It is kept to measure how much the study's numbers depend on
  the human (README, *Reproducing the paper*).
* blend: lambda relaxes (time constant ``blend_time_constant_s``) toward
  min(1, leadership + proximity), proximity rising from 0 at the influence
  distance to 1 at contact with an obstacle the human sees. A leader whose
  pull meets sustained resistance (its spring force above half of U^h while
  the object does not move its way, for ``yield_after_s``) yields: it drops
  its own plan and follows, as a person does when the partner brakes against
  them (the "signal a required change in the human's intent" of the paper).

  With ``change_intent`` (the default) the human changes its mind the way a
  person does after a haptic "no": a push along its own route or plan
  (steering near an obstacle it sees included) that is held, the object not
  moving its way, for ``yield_after_s`` makes it yield: it drops its route,
  follows its partner and only braces at contact range, and it remembers
  that something it cannot see stopped it there: a *felt* box just ahead of
  the object's bounding box along its push, 5 cm deep, twice the object's
  cross-section (it feels that something is there, not how far it reaches;
  the last four are kept). Once the object has been carried
  ``replan_distance_m`` from where it yielded, it plans its route again
  from there to its goal, over or under what it sees and what it has felt
  (so the other way around the place it was stopped, not through it again;
  a felt box within its route clearance of the goal is left out: stopped
  just short of its goal, it does not take the goal itself for blocked),
  and leads along it at its preferred pace (pure pursuit; the clock of the
  first plan no longer applies). A push is *held* when it exceeds half the push its
  damper makes against a stopped object (0.5 x damping x plan speed, 4 N by
  default) and the object moves its way slower than 2 cm/s. 1.5 s is a
  deliberate decision, an order above the 70-320 ms of triggered reactions
  (Crago, Houk & Hasan 1976); no measured figure for re-planning in
  co-manipulation is known to us. The change is deterministic (a person who
  is held tries again from where the pair now is); ``change_intent: false``
  is the human of earlier versions (yields only from its clock plan, above
  half of U^h, and never plans again).

It perceives only what a person could: the object's pose and motion (with a
reaction delay ``reaction_delay_s``, 150 ms by default: haptic reaction
times are 100-200 ms), its own obstacles (C_h) and its own goal. It never
reads the robot's plan or u*. Its noise (tremor and drift) is an
Ornstein-Uhlenbeck process (time constant 0.2 s) driven by the standard
normal samples of its ``noise`` input port, so randomness comes through the
Context (seed it with ``diagram.SetRandomContext``).

Default parameters (:class:`BlendedHumanConfig`; U^h is ``human.force_limit_N``): U^h 70 N per axis and 10 N·m (the
60-80 N per axis of co-manipulation studies), stiffness 200 N/m and damping
40 N·s/m (the range reported for human arm endpoint impedance in
co-manipulation, ~100-500 N/m), 1 N·m/rad and 0.2 N·m·s/rad in rotation
(softer than a wrist, ~5 N·m/rad, because a 20 Hz sampled impedance on the
object's small roll inertia, 0.025 kg·m², is unstable above ~3 N·m/rad),
plan speed 0.2 m/s (a careful carry; people walk objects at 0.2-0.5 m/s),
influence distance 0.25 m, bracing 1000 N/m within 7 cm, follower damping
10 N·s/m, blend time constant 0.3 s, yield after 1.5 s, plan again 0.15 m
from where it yielded, force noise 0.1 N and 0.002 N·m.

Other humans (:mod:`cotransport.systems.humans`): ``ReplayHuman`` (a recorded CSV
profile), ``LiveHuman`` (Meshcat sliders and gamepad) and the test fixture
``OracleFollowerFixture``, which reads u* and so is not a human.
"""
import dataclasses as dc
import math
import typing

import numpy as np
from pydrake.systems.framework import LeafSystem

from cotransport.systems.humans.base import HumanTask
from cotransport.systems.humans.minimum_jerk import MinimumJerkPath
from cotransport.systems.obstacles import Obstacle, object_surface_points, route_over_boxes
from cotransport.systems.rotations import rotation_matrix_WB

_NOISE_TIME_CONSTANT_S = 0.2

_CONTACT_DISTANCE_M = 0.03

_LOOKAHEAD_M = 0.15

_ROUTE_CLEARANCE_M = 0.08  # the clearance a person keeps from what they see

_FOLLOWER_TIME_CONSTANT_S = 0.1

_FELT_CAPACITY = 4  # felt boxes remembered (the oldest is forgotten first)

_FELT_DEPTH_M = 0.05

_FELT_SCALE = 2.0  # the felt box's cross-section, in the object's


@dc.dataclass
class BlendedHumanConfig:
    """``human.model: !BlendedHumanConfig {...}`` (the default; shorthand ``blended``)."""

    # Baseline leadership: 0 a pure follower (Assumption 1), 1 a leader that
    # pulls along its own minimum-jerk plan. Obstacles it sees raise it.
    leadership: float = 0.0
    # Follower: the share of the needed input the human supplies (0.3, below
    # p = 0.5: see the module doc), and the viscous part of its arm's
    # impedance that it does not compensate, N·s/m.
    follower_share: float = 0.3
    follower_damping_Ns_per_m: float = 10.0
    # Reaction delay of the human's perception, s.
    reaction_delay_s: float = 0.15
    # Leader impedance: stiffness N/m and damping N·s/m on position,
    # N·m/rad and N·m·s/rad on orientation.
    stiffness_N_per_m: float = 200.0
    damping_Ns_per_m: float = 40.0
    rot_stiffness_Nm_per_rad: float = 1.0
    rot_damping_Nms_per_rad: float = 0.2
    # Average speed of the leader's minimum-jerk plan to its goal, m/s.
    plan_speed_m_per_s: float = 0.2
    # Obstacle the human sees: distance at which it starts to react (steering
    # along its route), m; and its bracing at close range, a spring of this
    # stiffness, N/m, within this distance of the obstacle, m (1000 N/m, the
    # top of the arm endpoint stiffness a co-contracting person reaches; 70 N,
    # the force limit, at contact).
    obstacle_influence_m: float = 0.25
    # How it pushes away at close range: "brace" (the default) or "khatib",
    # Khatib's potential eta (1/d - 1/d0) / d² on the perceived (150 ms old)
    # gap, with eta = obstacle_repulsion_Nm2 (0.002: 70 N at 3 cm). The
    # latter is the model of earlier versions; its effective stiffness near
    # contact (~5000 N/m) behind the perception delay makes the pair
    # oscillate (see the module doc).
    obstacle_reaction: str = "brace"
    obstacle_brace_stiffness_N_per_m: float = 1000.0
    obstacle_brace_distance_m: float = 0.07
    obstacle_repulsion_Nm2: float = 0.002
    # Time constant of the leadership blend, s.
    blend_time_constant_s: float = 0.3
    # A leader that feels sustained resistance (pushing, object not moving
    # its way) for this long yields and becomes a follower; 0 disables.
    yield_after_s: float = 1.5
    # After yielding, plan the route again once the object is this far from
    # where it yielded, and lead along it (see the module doc); false: the
    # human of earlier versions (yields only from its clock plan, never
    # plans again).
    change_intent: bool = True
    replan_distance_m: float = 0.15
    # Standard deviation of the human's force noise (tremor/drift), N and N·m.
    force_noise_N: float = 0.1
    torque_noise_Nm: float = 0.002

    name: typing.ClassVar[str] = "blended"

    @property
    def bracing_distance_m(self) -> float:
        """How close to an obstacle it sees this human braces, m."""
        return self.obstacle_brace_distance_m

    def problems(self):
        """(field, problem) pairs for every value out of range."""
        for key in ("stiffness_N_per_m", "plan_speed_m_per_s", "obstacle_influence_m", "blend_time_constant_s"):
            if not getattr(self, key) > 0:
                yield key, f"must be > 0, got {getattr(self, key)}"
        for key in ("damping_Ns_per_m", "rot_stiffness_Nm_per_rad", "rot_damping_Nms_per_rad",
                    "obstacle_brace_stiffness_N_per_m", "obstacle_brace_distance_m", "obstacle_repulsion_Nm2",
                    "follower_damping_Ns_per_m", "yield_after_s", "force_noise_N", "torque_noise_Nm",
                    "reaction_delay_s", "replan_distance_m"):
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


def plan_waypoints(task: HumanTask, start=None, felt=()) -> np.ndarray:
    """The human's route: ``start`` (default: the task's), over or under each
    seen box in the way and each ``felt`` box (Obstacle), its goal. A felt box
    within the route's clearance of the goal is left out: being stopped just
    short of its goal does not tell a person that the goal itself is blocked
    (else its route would lead away from it)."""
    goal = np.asarray(task.goal_xyz, float)
    reach = np.asarray(task.half_size, float) + _ROUTE_CLEARANCE_M
    felt = [o for o in felt if not np.all(np.abs(goal - o.center) < o.half_size + reach)]
    return route_over_boxes(task.start[0:3] if start is None else start, task.goal_xyz,
                            [o for o in task.seen.all if o.kind == "box"] + felt, task.half_size,
                            margin=_ROUTE_CLEARANCE_M)


def felt_box(S, half_size, push) -> Obstacle:
    """What stopped a push ``push`` (N, W) of the object at S: a box just
    ahead of its world-aligned bounding box along the push's main axis,
    ``_FELT_SCALE`` times the bounding box's cross-section and
    ``_FELT_DEPTH_M`` deep."""
    R = rotation_matrix_WB(S[3:6])
    extent = np.abs(R) @ np.asarray(half_size, float)
    axis = int(np.argmax(np.abs(push)))
    sign = 1.0 if push[axis] >= 0 else -1.0
    center, half = np.array(S[0:3], float), _FELT_SCALE * extent
    center[axis] += sign * (extent[axis] + 0.5 * _FELT_DEPTH_M)
    half[axis] = 0.5 * _FELT_DEPTH_M
    return Obstacle(name="felt", kind="box", known_by="human", center=center, half_size=half)


def _route_summary(points: np.ndarray):
    """(waypoints, segments, lengths, arc length at each waypoint)."""
    segments = np.diff(points, axis=0)
    lengths = np.linalg.norm(segments, axis=1)
    return points, segments, lengths, np.concatenate([[0.0], np.cumsum(lengths)])


def _wrap(angle):
    return (angle + np.pi) % (2 * np.pi) - np.pi


class BlendedHuman(LeafSystem):
    """A leader/follower human (see module doc).

    Input ports:
        object_state (12): S, the object's true state (perceived with delay).
        noise (6): standard normal samples, one per Ts (a RandomSource).
    Output ports:
        human_wrench (6): u^h, force W N, torque O N·m, at the centre of mass.
        intent (5): leadership lambda, resolve (1 while it keeps its own plan,
            0 once it has yielded), resistance felt (s), distance to the
            nearest obstacle it sees (m), route changes (count).

    Its route, where it last yielded and its intent are discrete state.
    """

    def __init__(self, config: "BlendedHumanConfig", task: HumanTask):
        super().__init__()
        self._config, self._task = c, t = config, task
        self._delay_steps = int(round(c.reaction_delay_s / t.time_step))
        self._path = MinimumJerkPath(plan_waypoints(t), c.plan_speed_m_per_s)
        # Room for every route over the seen and felt boxes: two via points a box.
        self._route_capacity = 2 + 2 * (sum(o.kind == "box" for o in t.seen.all) + _FELT_CAPACITY)
        self._points_O = object_surface_points(t.half_size)
        self._state_port = self.DeclareVectorInputPort("object_state", 12)
        self._noise_port = self.DeclareVectorInputPort("noise", 6)
        self._wrench_index = self.DeclareDiscreteState(6)
        self._intent_index = self.DeclareDiscreteState(np.array([c.leadership, 1.0, 0.0, np.inf, 0.0]))
        self._route_index = self.DeclareDiscreteState(self._pack_route(self._path.waypoints))
        self._yield_index = self.DeclareDiscreteState(t.start[0:3].copy())
        # The felt boxes: count, then (centre, half size) each.
        self._felt_index = self.DeclareDiscreteState(np.zeros(1 + 6 * _FELT_CAPACITY))
        self._noise_index = self.DeclareDiscreteState(6)
        self._follow_index = self.DeclareDiscreteState(6)
        self._history_index = self.DeclareDiscreteState(np.tile(t.start, self._delay_steps + 2))
        self.DeclarePeriodicDiscreteUpdateEvent(t.time_step, 0.0, self._update)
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
        packed = np.zeros(1 + 6 * _FELT_CAPACITY)
        boxes = boxes[-_FELT_CAPACITY:]
        packed[0] = len(boxes)
        for i, o in enumerate(boxes):
            packed[1 + 6 * i:7 + 6 * i] = np.concatenate([o.center, o.half_size])
        return packed

    def _pack_route(self, points: np.ndarray) -> np.ndarray:
        packed = np.zeros(1 + 3 * self._route_capacity)
        packed[0] = len(points)
        packed[1:1 + 3 * len(points)] = np.asarray(points, float).ravel()
        return packed

    def _update(self, context, discrete_state):
        c, t = self._config, self._task
        Ts = t.time_step
        history = context.get_discrete_state(self._history_index).CopyToVector().reshape(-1, 12)
        history = np.vstack([self._state_port.Eval(context), history[:-1]])
        S_p, S_pp = history[self._delay_steps], history[self._delay_steps + 1]
        R_p = rotation_matrix_WB(S_p[3:6])
        v_p = R_p @ S_p[6:9]
        a_W = (v_p - rotation_matrix_WB(S_pp[3:6]) @ S_pp[6:9]) / Ts
        alpha_B = (S_p[9:12] - S_pp[9:12]) / Ts
        u_follow = c.follower_share * np.concatenate([t.mass * a_W, np.asarray(t.inertia_diagonal) * alpha_B])
        u_follow[0:3] -= c.follower_damping_Ns_per_m * v_p
        # Voluntary force control is slow (~1 Hz): the follower's response is
        # low-passed, which also keeps it from chasing the finite-difference
        # noise of a sampled acceleration.
        previous_follow = context.get_discrete_state(self._follow_index).CopyToVector()
        u_follow = previous_follow + (Ts / _FOLLOWER_TIME_CONSTANT_S) * (u_follow - previous_follow)

        leadership, resolve, resistance, _, changes = context.get_discrete_state(self._intent_index).CopyToVector()
        route = _route_summary(self.route(context))
        yielded = c.change_intent and resolve == 0.0
        # The arm's impedance is mechanical (muscle and grip, short-latency
        # reflexes): it acts on the current state. Deciding and perceiving
        # (acceleration, obstacles, resistance) goes through the reaction delay.
        S_now = history[0]
        v_now = rotation_matrix_WB(S_now[3:6]) @ S_now[6:9]
        wrist = self._wrist(S_now)
        if changes > 0:  # a route planned again: led along it at its pace
            pull = self._route_pull(S_p, S_now, v_now, route)
        else:
            p_plan, v_plan = self._path(context.get_time())
            pull = c.stiffness_N_per_m * (p_plan - S_now[0:3]) + c.damping_Ns_per_m * (v_plan - v_now)
        u_plan = np.concatenate([pull, wrist])
        brace, steer, nearest = self._avoidance(S_p, S_now, v_now, route)
        if yielded:  # it has let its partner lead: it only braces
            steer = np.zeros(3)
            reach = c.obstacle_brace_distance_m
        else:
            reach = c.obstacle_influence_m
        u_avoid = np.concatenate([brace + steer, wrist])
        proximity = float(np.clip((reach - nearest) / max(reach - _CONTACT_DISTANCE_M, 1e-9), 0.0, 1.0))

        plan_weight = c.leadership * resolve
        target = min(1.0, plan_weight + proximity)
        leadership += (Ts / max(c.blend_time_constant_s, Ts)) * (target - leadership)
        if plan_weight + proximity > 1e-9:
            u_lead = (plan_weight * u_plan + proximity * u_avoid) / (plan_weight + proximity)
        else:
            u_lead = np.zeros(6)

        if c.change_intent:
            # Its own push along its route (plan or steering), not its bracing.
            weight = plan_weight + (0.0 if yielded else proximity)
            push = (plan_weight * pull + (0.0 if yielded else proximity) * steer) / weight if weight > 1e-9 \
                else np.zeros(3)
            threshold = 0.5 * c.damping_Ns_per_m * c.plan_speed_m_per_s
            held = not yielded
        else:
            push, threshold, held = pull, 0.5 * t.force_limit, plan_weight > 0.5
        push_norm = np.linalg.norm(push)
        if held and push_norm > threshold and v_p @ push / max(push_norm, 1e-9) < 0.02:
            resistance += Ts
        else:
            resistance = max(0.0, resistance - Ts)
        yield_point = context.get_discrete_state(self._yield_index).CopyToVector()
        if c.yield_after_s > 0 and resistance >= c.yield_after_s and resolve > 0:
            resolve, yield_point = 0.0, S_p[0:3].copy()
            if c.change_intent:
                resistance = 0.0
                discrete_state.set_value(self._felt_index, self._pack_felt(
                    self.felt(context) + [felt_box(S_p, t.half_size, push)]))
        if (yielded and c.replan_distance_m > 0
                and np.linalg.norm(S_p[0:3] - yield_point) > c.replan_distance_m):
            route = plan_waypoints(t, S_p[0:3], self.felt(context))
            discrete_state.set_value(self._route_index, self._pack_route(route))
            resolve, changes = 1.0, changes + 1

        noise = context.get_discrete_state(self._noise_index).CopyToVector()
        decay = Ts / _NOISE_TIME_CONSTANT_S
        sigma = np.array([c.force_noise_N] * 3 + [c.torque_noise_Nm] * 3)
        noise = (1.0 - decay) * noise + sigma * math.sqrt(2.0 * decay) * self._noise_port.Eval(context)

        u = (1.0 - leadership) * u_follow + leadership * u_lead + noise
        discrete_state.set_value(self._wrench_index, np.clip(u, -t.u_max, t.u_max))
        discrete_state.set_value(self._intent_index, [leadership, resolve, resistance, nearest, changes])
        discrete_state.set_value(self._yield_index, yield_point)
        discrete_state.set_value(self._noise_index, noise)
        discrete_state.set_value(self._follow_index, u_follow)
        discrete_state.set_value(self._history_index, history.ravel())

    def _wrist(self, S_now):
        """The wrist's rotational impedance toward the goal orientation, N·m:
        a person keeps the object's attitude whether it follows its plan or
        steers around an obstacle."""
        c, t = self._config, self._task
        return c.rot_stiffness_Nm_per_rad * _wrap(t.goal_rpy - S_now[3:6]) - c.rot_damping_Nms_per_rad * S_now[9:12]

    def _avoidance(self, S_p, S_now, v_now, route):
        """The bracing force, the steering force (N, W) and the distance to the
        nearest seen obstacle.

        Near what it sees the human steers the object along its own route
        (over or under the boxes in the way): a spring-damper toward a point
        ``_LOOKAHEAD_M`` ahead of the object's projection on the route, at its
        preferred speed (pure pursuit), plus bracing (or Khatib's repulsion)
        at close range. What it decides (the obstacle, the route point, the
        direction of the push) comes from the perceived, delayed state S_p;
        the spring-dampers are the arm's impedance and act on the current
        position and velocity, as the plan-following impedance does.
        """
        c, t = self._config, self._task
        if len(t.seen) == 0:
            return np.zeros(3), np.zeros(3), np.inf
        R = rotation_matrix_WB(S_p[3:6])
        P = S_p[0:3] + self._points_O @ R.T
        d, _, n = t.seen.distances(P)
        i, j = np.unravel_index(np.argmin(d), d.shape)
        nearest = float(d[i, j])
        force, steer = np.zeros(3), np.zeros(3)
        if nearest < c.obstacle_influence_m:
            if c.obstacle_reaction == "brace":
                # The arm stiffens against the obstacle: the push follows the
                # gap as the arm has it now (which obstacle and which way come
                # from what it perceived).
                P_now = S_now[0:3] + self._points_O[i] @ rotation_matrix_WB(S_now[3:6]).T
                gap = float(t.seen.distances(P_now[None, :])[0][0, j])
                force += c.obstacle_brace_stiffness_N_per_m * max(0.0, c.obstacle_brace_distance_m - gap) * n[i, j]
            else:  # "khatib": the potential field on the perceived, delayed gap
                dist = max(nearest, 0.01)
                force += c.obstacle_repulsion_Nm2 * (1.0 / dist - 1.0 / c.obstacle_influence_m) / dist**2 * n[i, j]
            steer = self._route_pull(S_p, S_now, v_now, route)
        return force, steer, nearest

    def _route_pull(self, S_p, S_now, v_now, route):
        """Pure pursuit along the route, N, W: a spring across the route toward
        the point ``_LOOKAHEAD_M`` ahead, and along it the damper at the
        preferred pace (a spring to a point always 0.15 m ahead would be a
        constant pull that runs away with the object)."""
        c = self._config
        carrot, tangent, remaining = self._pursuit(S_p[0:3], route)
        speed = c.plan_speed_m_per_s * min(1.0, remaining / _LOOKAHEAD_M)
        offset = carrot - S_now[0:3]
        across = offset - (offset @ tangent) * tangent
        return c.stiffness_N_per_m * across + c.damping_Ns_per_m * (speed * tangent - v_now)

    def _pursuit(self, p, route):
        """The point _LOOKAHEAD_M ahead of p's projection on the route, the
        route's direction there, and the route length left after p."""
        points, seg, lengths, along = route
        best = (np.inf, 0, 0.0)
        for k, (a, v, L) in enumerate(zip(points[:-1], seg, lengths)):
            t = 0.0 if L < 1e-12 else float(np.clip((p - a) @ v / L**2, 0.0, 1.0))
            dist = np.linalg.norm(a + t * v - p)
            if dist < best[0]:
                best = (dist, k, t)
        _, k, t = best
        s_here = along[k] + t * lengths[k]
        s_carrot = min(s_here + _LOOKAHEAD_M, along[-1])
        m = int(np.clip(np.searchsorted(along, s_carrot, side="right") - 1, 0, len(lengths) - 1))
        frac = 0.0 if lengths[m] < 1e-12 else (s_carrot - along[m]) / lengths[m]
        carrot = points[m] + frac * seg[m]
        tangent = seg[m] / max(lengths[m], 1e-12)
        return carrot, tangent, along[-1] - s_here

