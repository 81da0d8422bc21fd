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
10 N·s/m, blend time constant 0.3 s, yield after 1.5 s, force
noise 0.1 N and 0.002 N·m.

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
from cotransport.systems.obstacles import object_surface_points, route_over_boxes
from cotransport.systems.rotations import rotation_matrix_WB

_NOISE_TIME_CONSTANT_S = 0.2

_CONTACT_DISTANCE_M = 0.03

_LOOKAHEAD_M = 0.15

_ROUTE_CLEARANCE_M = 0.08  # the clearance a person keeps from what they see

_FOLLOWER_TIME_CONSTANT_S = 0.1


@dc.dataclass
class BlendedHumanConfig:
    """``human.model: !BlendedHumanConfig {...}`` (the default; files of the
    earlier schema: ``human.model: blended`` with these fields under ``human``)."""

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
    # A leader that feels sustained resistance (pushing hard, object not
    # moving its way) for this long yields and becomes a follower; 0 disables.
    yield_after_s: float = 1.5
    # Standard deviation of the human's force noise (tremor/drift), N and N·m.
    force_noise_N: float = 0.1
    torque_noise_Nm: float = 0.002

    name: typing.ClassVar[str] = "blended"

    def problems(self):
        """(field, problem) pairs for every value out of range."""
        for key in ("stiffness_N_per_m", "plan_speed_m_per_s", "obstacle_influence_m", "blend_time_constant_s"):
            if not getattr(self, key) > 0:
                yield key, f"must be > 0, got {getattr(self, key)}"
        for key in ("damping_Ns_per_m", "rot_stiffness_Nm_per_rad", "rot_damping_Nms_per_rad",
                    "obstacle_brace_stiffness_N_per_m", "obstacle_brace_distance_m", "obstacle_repulsion_Nm2",
                    "follower_damping_Ns_per_m", "yield_after_s", "force_noise_N", "torque_noise_Nm",
                    "reaction_delay_s"):
            if not getattr(self, key) >= 0:
                yield key, f"must be >= 0, got {getattr(self, key)}"
        if not 0 <= self.leadership <= 1:
            yield "leadership", f"must be in [0, 1], got {self.leadership}"
        if not 0 <= self.follower_share < 1:
            yield "follower_share", f"must be in [0, 1), got {self.follower_share}"
        if self.obstacle_reaction not in ("brace", "khatib"):
            yield "obstacle_reaction", f"must be 'brace' or 'khatib', got {self.obstacle_reaction!r}"

    def make(self, task: HumanTask) -> "BlendedHuman":
        return BlendedHuman(self, task)


def plan_waypoints(task: HumanTask) -> np.ndarray:
    """The human's route: start, over or under each seen box in the way, its goal."""
    return route_over_boxes(task.start[0:3], task.goal_xyz,
                            [o for o in task.seen.all if o.kind == "box"], task.half_size,
                            margin=_ROUTE_CLEARANCE_M)


def _wrap(angle):
    return (angle + np.pi) % (2 * np.pi) - np.pi


class BlendedHuman(LeafSystem):
    """A leader/follower human (see module doc).

    Input ports:
        object_state (12): S, the object's true state (perceived with delay).
        noise (6): standard normal samples, one per Ts (a RandomSource).
    Output ports:
        human_wrench (6): u^h, force W N, torque O N·m, at the centre of mass.
        intent (4): leadership lambda, resolve (1 while it keeps its own plan,
            0 once it has yielded), resistance felt (s), distance to the
            nearest obstacle it sees (m).
    """

    def __init__(self, config: "BlendedHumanConfig", task: HumanTask):
        super().__init__()
        self._config, self._task = c, t = config, task
        self._delay_steps = int(round(c.reaction_delay_s / t.time_step))
        self._path = MinimumJerkPath(plan_waypoints(t), c.plan_speed_m_per_s)
        waypoints = self._path.waypoints
        segments = np.diff(waypoints, axis=0)
        lengths = np.linalg.norm(segments, axis=1)
        # The route as (waypoints, segments, lengths, arc length at each waypoint).
        self._route = (waypoints, segments, lengths, np.concatenate([[0.0], np.cumsum(lengths)]))
        self._points_O = object_surface_points(t.half_size)
        self._state_port = self.DeclareVectorInputPort("object_state", 12)
        self._noise_port = self.DeclareVectorInputPort("noise", 6)
        self._wrench_index = self.DeclareDiscreteState(6)
        self._intent_index = self.DeclareDiscreteState(np.array([c.leadership, 1.0, 0.0, np.inf]))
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

        leadership, resolve, resistance, _ = context.get_discrete_state(self._intent_index).CopyToVector()
        # The arm's impedance is mechanical (muscle and grip, short-latency
        # reflexes): it acts on the current state. Deciding and perceiving
        # (acceleration, obstacles, resistance) goes through the reaction delay.
        S_now = history[0]
        v_now = rotation_matrix_WB(S_now[3:6]) @ S_now[6:9]
        p_plan, v_plan = self._path(context.get_time())
        wrist = self._wrist(S_now)
        u_plan = np.concatenate([c.stiffness_N_per_m * (p_plan - S_now[0:3]) + c.damping_Ns_per_m * (v_plan - v_now), wrist])
        u_avoid, nearest = self._avoidance(S_p, S_now, v_now, wrist)
        proximity = float(np.clip((c.obstacle_influence_m - nearest) / (c.obstacle_influence_m - _CONTACT_DISTANCE_M), 0.0, 1.0))

        plan_weight = c.leadership * resolve
        target = min(1.0, plan_weight + proximity)
        leadership += (Ts / max(c.blend_time_constant_s, Ts)) * (target - leadership)
        if plan_weight + proximity > 1e-9:
            u_lead = (plan_weight * u_plan + proximity * u_avoid) / (plan_weight + proximity)
        else:
            u_lead = np.zeros(6)

        pull = u_plan[0:3]
        pull_norm = np.linalg.norm(pull)
        if (plan_weight > 0.5 and pull_norm > 0.5 * t.force_limit
                and v_p @ pull / max(pull_norm, 1e-9) < 0.02):
            resistance += Ts
        else:
            resistance = max(0.0, resistance - Ts)
        if c.yield_after_s > 0 and resistance >= c.yield_after_s:
            resolve = 0.0

        noise = context.get_discrete_state(self._noise_index).CopyToVector()
        decay = Ts / _NOISE_TIME_CONSTANT_S
        sigma = np.array([c.force_noise_N] * 3 + [c.torque_noise_Nm] * 3)
        noise = (1.0 - decay) * noise + sigma * math.sqrt(2.0 * decay) * self._noise_port.Eval(context)

        u = (1.0 - leadership) * u_follow + leadership * u_lead + noise
        discrete_state.set_value(self._wrench_index, np.clip(u, -t.u_max, t.u_max))
        discrete_state.set_value(self._intent_index, [leadership, resolve, resistance, nearest])
        discrete_state.set_value(self._noise_index, noise)
        discrete_state.set_value(self._follow_index, u_follow)
        discrete_state.set_value(self._history_index, history.ravel())

    def _wrist(self, S_now):
        """The wrist's rotational impedance toward the goal orientation, N·m:
        a person keeps the object's attitude whether it follows its plan or
        steers around an obstacle."""
        c, t = self._config, self._task
        return c.rot_stiffness_Nm_per_rad * _wrap(t.goal_rpy - S_now[3:6]) - c.rot_damping_Nms_per_rad * S_now[9:12]

    def _avoidance(self, S_p, S_now, v_now, wrist):
        """The avoidance wrench and the distance to the nearest seen obstacle.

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
            return np.zeros(6), np.inf
        R = rotation_matrix_WB(S_p[3:6])
        P = S_p[0:3] + self._points_O @ R.T
        d, _, n = t.seen.distances(P)
        i, j = np.unravel_index(np.argmin(d), d.shape)
        nearest = float(d[i, j])
        force = np.zeros(3)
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
            carrot, tangent, remaining = self._pursuit(S_p[0:3])
            speed = c.plan_speed_m_per_s * min(1.0, remaining / _LOOKAHEAD_M)
            # The spring pulls across the route only; along it the human sets
            # the pace through the damper (otherwise a spring to a point always
            # 0.15 m ahead is a constant pull that runs away with the object).
            offset = carrot - S_now[0:3]
            across = offset - (offset @ tangent) * tangent
            force += c.stiffness_N_per_m * across + c.damping_Ns_per_m * (speed * tangent - v_now)
        return np.concatenate([force, wrist]), nearest

    def _pursuit(self, p):
        """The point _LOOKAHEAD_M ahead of p's projection on the route, the
        route's direction there, and the route length left after p."""
        points, seg, lengths, along = self._route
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

