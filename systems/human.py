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

Default parameters (scenario ``human.*``): U^h 70 N per axis and 10 N·m (the
60-80 N per axis of co-manipulation studies), stiffness 200 N/m and damping
40 N·s/m (the range reported for human arm endpoint impedance in
co-manipulation, ~100-500 N/m), 1 N·m/rad and 0.2 N·m·s/rad in rotation
(softer than a wrist, ~5 N·m/rad, because a 20 Hz sampled impedance on the
object's small roll inertia, 0.025 kg·m², is unstable above ~3 N·m/rad),
plan speed 0.2 m/s (a careful carry; people walk objects at 0.2-0.5 m/s),
influence distance 0.25 m, bracing 1000 N/m within 7 cm, follower damping
10 N·s/m, blend time constant 0.3 s, yield after 1.5 s, force
noise 0.5 N and 0.05 N·m.

Other humans here: :class:`ReplayHuman` (a recorded CSV profile),
:class:`LiveHuman` (Meshcat sliders and gamepad) and the test fixture
:class:`OracleFollowerFixture`, which reads u* and so is not a human.
"""

from __future__ import annotations

import csv
import dataclasses as dc
import math
from pathlib import Path

import numpy as np
from pydrake.systems.framework import LeafSystem

from cotransport.systems.object_dynamics import rotation_matrix_WB
from cotransport.systems.obstacles import ObstacleSet, object_surface_points, route_over_boxes

INTENT_NAMES = ("leadership", "resolve", "resistance_s", "nearest_seen_obstacle_m")
_NOISE_TIME_CONSTANT_S = 0.2
_CONTACT_DISTANCE_M = 0.03
_LOOKAHEAD_M = 0.15
_ROUTE_CLEARANCE_M = 0.08  # the clearance a person keeps from what they see
_FOLLOWER_TIME_CONSTANT_S = 0.1


@dc.dataclass(frozen=True)
class HumanSettings:
    time_step: float
    mass: float
    inertia_diagonal: tuple
    start: np.ndarray  # S_0
    goal_xyz: np.ndarray
    goal_rpy: np.ndarray
    seen: ObstacleSet  # C_h
    half_size: np.ndarray
    force_limit: float = 70.0
    torque_limit: float = 10.0
    leadership: float = 0.0
    follower_share: float = 0.3
    follower_damping: float = 10.0
    reaction_delay_s: float = 0.15
    stiffness: float = 200.0
    damping: float = 40.0
    rot_stiffness: float = 1.0
    rot_damping: float = 0.2
    plan_speed: float = 0.2
    influence: float = 0.25
    obstacle_reaction: str = "brace"
    brace_stiffness: float = 1000.0
    brace_distance: float = 0.07
    repulsion: float = 0.002
    blend_time_constant: float = 0.3
    yield_after_s: float = 1.5
    force_noise: float = 0.5
    torque_noise: float = 0.05

    @staticmethod
    def from_scenario(scenario) -> "HumanSettings":
        h = scenario.human
        goal = np.asarray(h.goal_xyz if h.goal_xyz else scenario.target.xyz, float)
        return HumanSettings(
            time_step=scenario.controller.time_step, mass=scenario.object.mass,
            inertia_diagonal=scenario.object.inertia_diagonal(), start=scenario.start_state,
            goal_xyz=goal, goal_rpy=np.radians(scenario.target.rpy_deg),
            seen=ObstacleSet.from_scenario(scenario).known_to("human"),
            half_size=0.5 * np.asarray(scenario.object.size, float),
            force_limit=h.force_limit_N, torque_limit=h.torque_limit_Nm, leadership=h.leadership,
            follower_share=h.follower_share, follower_damping=h.follower_damping_Ns_per_m,
            reaction_delay_s=h.reaction_delay_s,
            stiffness=h.stiffness_N_per_m, damping=h.damping_Ns_per_m,
            rot_stiffness=h.rot_stiffness_Nm_per_rad, rot_damping=h.rot_damping_Nms_per_rad,
            plan_speed=h.plan_speed_m_per_s, influence=h.obstacle_influence_m,
            obstacle_reaction=h.obstacle_reaction,
            brace_stiffness=h.obstacle_brace_stiffness_N_per_m, brace_distance=h.obstacle_brace_distance_m,
            repulsion=h.obstacle_repulsion_Nm2,
            blend_time_constant=h.blend_time_constant_s,
            yield_after_s=h.yield_after_s, force_noise=h.force_noise_N, torque_noise=h.torque_noise_Nm)

    @property
    def u_max(self) -> np.ndarray:
        return np.array([self.force_limit] * 3 + [self.torque_limit] * 3)


class MinimumJerkPath:
    """Minimum-jerk motion through waypoints, each segment at rest at its ends
    (Flash & Hogan 1985), segment durations from an average speed."""

    def __init__(self, waypoints: np.ndarray, speed: float, min_duration_s: float = 1.0):
        self.waypoints = np.asarray(waypoints, float)
        lengths = np.linalg.norm(np.diff(self.waypoints, axis=0), axis=1)
        self.durations = np.maximum(lengths / speed, min_duration_s)
        self.starts = np.concatenate([[0.0], np.cumsum(self.durations)])

    def __call__(self, t: float):
        """(position, velocity) at time t (held at the last waypoint after the end)."""
        k = int(np.searchsorted(self.starts, t, side="right") - 1)
        if k >= len(self.durations):
            return self.waypoints[-1].copy(), np.zeros(3)
        T = self.durations[k]
        s = (t - self.starts[k]) / T
        p0, p1 = self.waypoints[k], self.waypoints[k + 1]
        shape = 10 * s**3 - 15 * s**4 + 6 * s**5
        rate = (30 * s**2 - 60 * s**3 + 30 * s**4) / T
        return p0 + (p1 - p0) * shape, (p1 - p0) * rate


def plan_waypoints(settings: HumanSettings) -> np.ndarray:
    """The human's route: start, over or under each seen box in the way, its goal."""
    return route_over_boxes(settings.start[0:3], settings.goal_xyz,
                            [o for o in settings.seen.all if o.kind == "box"], settings.half_size,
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

    def __init__(self, settings: HumanSettings):
        super().__init__()
        self._s = s = settings
        self._delay_steps = int(round(s.reaction_delay_s / s.time_step))
        self._path = MinimumJerkPath(plan_waypoints(s), s.plan_speed)
        waypoints = self._path.waypoints
        segments = np.diff(waypoints, axis=0)
        lengths = np.linalg.norm(segments, axis=1)
        # The route as (waypoints, segments, lengths, arc length at each waypoint).
        self._route = (waypoints, segments, lengths, np.concatenate([[0.0], np.cumsum(lengths)]))
        self._points_O = object_surface_points(s.half_size)
        self._state_port = self.DeclareVectorInputPort("object_state", 12)
        self._noise_port = self.DeclareVectorInputPort("noise", 6)
        self._wrench_index = self.DeclareDiscreteState(6)
        self._intent_index = self.DeclareDiscreteState(np.array([s.leadership, 1.0, 0.0, np.inf]))
        self._noise_index = self.DeclareDiscreteState(6)
        self._follow_index = self.DeclareDiscreteState(6)
        self._history_index = self.DeclareDiscreteState(np.tile(s.start, self._delay_steps + 2))
        self.DeclarePeriodicDiscreteUpdateEvent(s.time_step, 0.0, self._update)
        self.DeclareStateOutputPort("human_wrench", self._wrench_index)
        self.DeclareStateOutputPort("intent", self._intent_index)

    @property
    def plan(self) -> MinimumJerkPath:
        return self._path

    def _update(self, context, discrete_state):
        s = self._s
        Ts = s.time_step
        history = context.get_discrete_state(self._history_index).CopyToVector().reshape(-1, 12)
        history = np.vstack([self._state_port.Eval(context), history[:-1]])
        S_p, S_pp = history[self._delay_steps], history[self._delay_steps + 1]
        R_p = rotation_matrix_WB(S_p[3:6])
        v_p = R_p @ S_p[6:9]
        a_W = (v_p - rotation_matrix_WB(S_pp[3:6]) @ S_pp[6:9]) / Ts
        alpha_B = (S_p[9:12] - S_pp[9:12]) / Ts
        u_follow = s.follower_share * np.concatenate([s.mass * a_W, np.asarray(s.inertia_diagonal) * alpha_B])
        u_follow[0:3] -= s.follower_damping * v_p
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
        u_plan = np.concatenate([s.stiffness * (p_plan - S_now[0:3]) + s.damping * (v_plan - v_now), wrist])
        u_avoid, nearest = self._avoidance(S_p, S_now, v_now, wrist)
        proximity = float(np.clip((s.influence - nearest) / (s.influence - _CONTACT_DISTANCE_M), 0.0, 1.0))

        plan_weight = s.leadership * resolve
        target = min(1.0, plan_weight + proximity)
        leadership += (Ts / max(s.blend_time_constant, Ts)) * (target - leadership)
        if plan_weight + proximity > 1e-9:
            u_lead = (plan_weight * u_plan + proximity * u_avoid) / (plan_weight + proximity)
        else:
            u_lead = np.zeros(6)

        pull = u_plan[0:3]
        pull_norm = np.linalg.norm(pull)
        if (plan_weight > 0.5 and pull_norm > 0.5 * s.force_limit
                and v_p @ pull / max(pull_norm, 1e-9) < 0.02):
            resistance += Ts
        else:
            resistance = max(0.0, resistance - Ts)
        if s.yield_after_s > 0 and resistance >= s.yield_after_s:
            resolve = 0.0

        noise = context.get_discrete_state(self._noise_index).CopyToVector()
        decay = Ts / _NOISE_TIME_CONSTANT_S
        sigma = np.array([s.force_noise] * 3 + [s.torque_noise] * 3)
        noise = (1.0 - decay) * noise + sigma * math.sqrt(2.0 * decay) * self._noise_port.Eval(context)

        u = (1.0 - leadership) * u_follow + leadership * u_lead + noise
        discrete_state.set_value(self._wrench_index, np.clip(u, -s.u_max, s.u_max))
        discrete_state.set_value(self._intent_index, [leadership, resolve, resistance, nearest])
        discrete_state.set_value(self._noise_index, noise)
        discrete_state.set_value(self._follow_index, u_follow)
        discrete_state.set_value(self._history_index, history.ravel())

    def _wrist(self, S_now):
        """The wrist's rotational impedance toward the goal orientation, N·m:
        a person keeps the object's attitude whether it follows its plan or
        steers around an obstacle."""
        s = self._s
        return s.rot_stiffness * _wrap(s.goal_rpy - S_now[3:6]) - s.rot_damping * S_now[9:12]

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
        s = self._s
        if len(s.seen) == 0:
            return np.zeros(6), np.inf
        R = rotation_matrix_WB(S_p[3:6])
        P = S_p[0:3] + self._points_O @ R.T
        d, _, n = s.seen.distances(P)
        i, j = np.unravel_index(np.argmin(d), d.shape)
        nearest = float(d[i, j])
        force = np.zeros(3)
        if nearest < s.influence:
            if s.obstacle_reaction == "brace":
                # The arm stiffens against the obstacle: the push follows the
                # gap as the arm has it now (which obstacle and which way come
                # from what it perceived).
                P_now = S_now[0:3] + self._points_O[i] @ rotation_matrix_WB(S_now[3:6]).T
                gap = float(s.seen.distances(P_now[None, :])[0][0, j])
                force += s.brace_stiffness * max(0.0, s.brace_distance - gap) * n[i, j]
            else:  # "khatib": the potential field on the perceived, delayed gap
                dist = max(nearest, 0.01)
                force += s.repulsion * (1.0 / dist - 1.0 / s.influence) / dist**2 * n[i, j]
            carrot, tangent, remaining = self._pursuit(S_p[0:3])
            speed = s.plan_speed * min(1.0, remaining / _LOOKAHEAD_M)
            # The spring pulls across the route only; along it the human sets
            # the pace through the damper (otherwise a spring to a point always
            # 0.15 m ahead is a constant pull that runs away with the object).
            offset = carrot - S_now[0:3]
            across = offset - (offset @ tangent) * tangent
            force += s.stiffness * across + s.damping * (speed * tangent - v_now)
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


REPLAY_COLUMNS = ("t", "Fx", "Fy", "Fz", "tx", "ty", "tz")


class ReplayError(ValueError):
    """A replay CSV is malformed; the message names the file, the row and the problem."""


def load_force_profile(filename) -> np.ndarray:
    """Read a force profile CSV: columns t, Fx, Fy, Fz (N, world axes), tx, ty, tz
    (N·m, object axes), time strictly increasing. Returns a (rows, 7) array."""
    path = Path(filename)
    if not path.is_file():
        raise ReplayError(f"{filename}: no such file")
    with path.open(newline="") as f:
        reader = csv.DictReader(f)
        header = [h.strip() for h in (reader.fieldnames or [])]
        missing = [c for c in REPLAY_COLUMNS if c not in header]
        if missing:
            raise ReplayError(f"{filename}: missing column(s) {', '.join(missing)} "
                              f"(needs {', '.join(REPLAY_COLUMNS)})")
        rows = []
        for line, row in enumerate(reader, start=2):
            row = {k.strip(): v for k, v in row.items() if k is not None}
            try:
                values = [float(row[c]) for c in REPLAY_COLUMNS]
            except (TypeError, ValueError):
                raise ReplayError(f"{filename}: line {line}: every column must be a number") from None
            if not all(math.isfinite(v) for v in values):
                bad = [c for c, v in zip(REPLAY_COLUMNS, values) if not math.isfinite(v)]
                raise ReplayError(f"{filename}: line {line}: column {bad[0]} is not finite ({row[bad[0]]})")
            rows.append(values)
    if not rows:
        raise ReplayError(f"{filename}: no data rows")
    data = np.array(rows)
    steps = np.diff(data[:, 0])
    if np.any(steps <= 0):
        line = int(np.argmax(steps <= 0)) + 3
        raise ReplayError(f"{filename}: line {line}: time must increase strictly "
                          f"({data[line - 3, 0]} then {data[line - 2, 0]})")
    return data


class ReplayHuman(LeafSystem):
    """Plays a recorded human wrench profile (see load_force_profile).

    Linear interpolation between samples, the first sample before it starts
    and the last held after it ends; sampled every Ts.
    Output ports: human_wrench (6).
    """

    def __init__(self, profile: np.ndarray, time_step: float):
        super().__init__()
        self._profile = np.asarray(profile, float)
        self._wrench_index = self.DeclareDiscreteState(self.wrench_at(0.0))
        self.DeclarePeriodicDiscreteUpdateEvent(time_step, 0.0, self._update)
        self.DeclareStateOutputPort("human_wrench", self._wrench_index)

    def wrench_at(self, t: float) -> np.ndarray:
        return np.array([np.interp(t, self._profile[:, 0], self._profile[:, c]) for c in range(1, 7)])

    def _update(self, context, discrete_state):
        discrete_state.set_value(self._wrench_index, self.wrench_at(context.get_time()))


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
