"""Trust and safe stop: the robot's policy, equations (5)-(8) of the paper.

Every Ts the arbiter compares the MPC's estimate of the human's input with the
sensor's measurement, turns the gap into trust alpha (5), and blends the
planner's robot wrench with following the human (7), or brakes before an
obstacle the robot knows (safe stop, (8)); it keeps the inferred obstacle
points of (6). With the safety layer it also renders an admittance follower,
tells a released object from a disagreeing human, and remembers persistent
opposition (each a field of :class:`ArbiterConfig`, off in its ``paper``
preset). What each equation becomes here, the constants the paper leaves
open and where we differ from it: ``docs/arbiter.md``.

Ports of :class:`TrustArbiter`: in ``object_state`` (12, S held at Ts),
``u_star_r`` and ``u_hat_h`` (6 each, the MPC's, N and N·m: force in W,
torque in B), ``measured_human_wrench`` (6, the sensor's u^h one sample
late), ``random_offsets`` (3n, uniform in [-1, 1]: the inferred points'
offsets); out ``robot_wrench`` (6, within U^r), ``status`` (10,
:data:`ArbiterStatus`), ``inferred_obstacle_points`` (abstract (k, 3), W).
Assumes the state and the held inputs are those of the tick (no algebraic
loop: every input is a held value).
"""


import dataclasses as dc

import numpy as np
from pydrake.common.containers import namedview
from pydrake.common.value import Value
from pydrake.systems.framework import LeafSystem, ValueProducer

from cotransport.systems.arbiter.config import ArbiterSettings, opposition
from cotransport.systems.model import rotation_matrix_WB

MODE_NOMINAL, MODE_SAFE_STOP, MODE_RELEASED = 0, 1, 2
STATUS_NAMES = ("alpha", "mode", "R_x", "R_y", "R_z", "closest_obstacle", "clearance_robot_m",
                "approach_speed_m_per_s", "io_condition", "inferred_points")
ArbiterStatus = namedview("ArbiterStatus", STATUS_NAMES)
"""Named entries of the arbiter's ``status`` port (see :class:`TrustArbiter`)."""


def project_box(u: np.ndarray, u_max: np.ndarray) -> np.ndarray:
    """Euclidean projection onto the box |u_i| <= u_max_i (exact: a clip)."""
    return np.clip(u, -u_max, u_max)


@dc.dataclass(frozen=True)
class Decision:
    alpha: float
    mode: int
    u_r: np.ndarray
    R: np.ndarray  # R_t, W, m (NaN if C_r is empty)
    closest_obstacle: int  # index into C_r, -1 if none
    clearance: float  # distance from R_t to it, m (inf if none)
    approach_speed: float  # Rdot · (o - R)/||o - R||, m/s
    io_condition: bool


def closest_point_to_obstacles(settings: ArbiterSettings, S: np.ndarray):
    """R_t, its velocity, and its nearest obstacle point among C_r.

    Returns (R, Rdot, obstacle index, distance, o, approach speed, unit
    direction from R toward the obstacle); index -1 and infinite distance when
    the robot knows no obstacle.
    """
    R_WB = rotation_matrix_WB(S[3:6])
    P = S[0:3] + settings.points_O @ R_WB.T
    if len(settings.obstacles) == 0:
        return np.full(3, np.nan), np.zeros(3), -1, np.inf, np.full(3, np.nan), 0.0, np.zeros(3)
    d, q, n = settings.obstacles.distances(P)
    i, j = np.unravel_index(np.argmin(d), d.shape)
    R = P[i]
    w_W = R_WB @ S[9:12]
    Rdot = R_WB @ S[6:9] + np.cross(w_W, R - S[0:3])
    # Toward the obstacle is against its outward normal (also in contact or inside).
    direction = -n[i, j]
    return R, Rdot, int(j), float(d[i, j]), q[i, j], float(Rdot @ direction), direction


def is_quiet(settings: ArbiterSettings, S, u_hat_h, u_h_measured) -> bool:
    """The wrist reads (almost) nothing, below ``release.force_N``, while the
    plan expects a share of the human, |p u*_F|, of at least
    ``release.expected_share_N``: what a hand that let go looks like, and the
    only case in which a missing hand lowers trust (5) much (a smaller share
    cannot take alpha below 1 - expected_share_N / delta_thr)."""
    r = settings.release
    if r is None:
        return False
    return bool(np.linalg.norm(u_h_measured[0:3]) < r.force_N
                and np.linalg.norm(u_hat_h[0:3]) >= r.expected_share_N)


def follower_wrench(settings: ArbiterSettings, S, u_h_measured) -> np.ndarray:
    """The follower branch of policy (7): K1 u^h, or with ``follower_damping``
    the admittance K1 u^h - (1 + K1) D [v_W; w_B] (virtual mass M / (1 + K1))."""
    follow = settings.K1 * u_h_measured
    if settings.follower_damping is not None:
        twist = np.concatenate([rotation_matrix_WB(S[3:6]) @ S[6:9], S[9:12]])
        follow = follow - (1.0 + settings.K1) * settings.follower_damping * twist
    return follow


def decide(settings: ArbiterSettings, S, u_star_r, u_hat_h, u_h_measured, latched: bool,
           quiet_s: float = 0.0, released_s: float = 0.0, opposition_Ns: float = 0.0,
           served: bool = False) -> Decision:
    """Equations (5), (7), (8) and condition (IO) for one time step.

    ``quiet_s`` is how long the wrist has been quiet before this tick
    (:func:`is_quiet`); with ``settings.release``, once it has been for
    ``release.after_s`` the object is taken as released (mode
    ``MODE_RELEASED``, alpha = 1): the robot brings it to rest and holds it for
    ``release.hold_s`` (``released_s`` is the time released so far), then, if
    the wrist is still quiet, carries on with all of u*, until the wrist feels
    the human again. An episode under way goes on while the wrist is quiet,
    whatever the plan expects; once one has been served (``served``), a quiet
    wrist is a passive hand, carried on without braking again, until the
    wrist has felt the human for ``release.rearm_s``. ``opposition_Ns`` is
    I_t of ``settings.opposition`` before this tick. A non-finite entry of
    the measured wrench (a sensor fault) is read as zero."""
    u_h_measured = np.where(np.isfinite(u_h_measured), u_h_measured, 0.0)
    r = settings.release
    felt = r is not None and bool(np.linalg.norm(u_h_measured[0:3]) >= r.force_N)
    starts = r is not None and is_quiet(settings, S, u_hat_h, u_h_measured) \
        and quiet_s + settings.time_step_s >= r.after_s - 1e-9
    if r is not None and not felt and (starts or released_s > 0.0 or served):
        R, _, j, dist, _, approach, _ = closest_point_to_obstacles(settings, S)
        if not served and released_s < r.hold_s - 1e-9:
            command = -np.concatenate([settings.mass * (rotation_matrix_WB(S[3:6]) @ S[6:9]),
                                       settings.inertia_diagonal * S[9:12]]) / settings.release.rest_time_constant_s
        else:
            command = u_star_r + u_hat_h
        return Decision(alpha=1.0, mode=MODE_RELEASED, u_r=project_box(command, settings.u_r_max),
                        R=R, closest_obstacle=j, clearance=dist, approach_speed=approach, io_condition=False)
    alpha = settings.policy.alpha(u_hat_h, u_h_measured, settings.delta_thr)
    if settings.opposition is not None and settings.policy.uses_trust:
        alpha = min(alpha, 1.0 - min(1.0, opposition_Ns / settings.opposition.impulse_Ns))
    R, Rdot, j, dist, _, approach, direction = closest_point_to_obstacles(settings, S)
    near = alpha < 0.5 and dist <= settings.d_thr
    triggered = near and approach > settings.v_thr
    if settings.safe_stop_latch and latched and near:
        pushing = float(u_h_measured[0:3] @ direction) > 0.0
        triggered = triggered or approach > 0.0 or pushing
    safe_stop = settings.policy.safe_stop and triggered
    u_max = settings.u_r_max
    if safe_stop:
        brake = np.zeros(6)
        brake[0:3] = -settings.K2 * Rdot / settings.time_step_s
        # The same one-period stop for the rotation: K2 is a mass (kg), K2/M
        # scales the inertia alike.
        brake[3:6] = -settings.K2 / settings.mass * settings.inertia_diagonal * S[9:12] / settings.time_step_s
        if settings.safe_stop_cancels_human:
            brake -= u_h_measured
        u_r = project_box(brake, u_max)
    else:
        u_r = project_box(alpha * u_star_r + (1.0 - alpha) * follower_wrench(settings, S, u_h_measured), u_max)
    f_hat, f_meas = u_hat_h[0:3], u_h_measured[0:3]
    denominator = np.linalg.norm(f_hat) * np.linalg.norm(f_meas)
    if denominator > 1e-9:
        angle = np.arccos(np.clip(f_hat @ f_meas / denominator, -1.0, 1.0))
    else:
        angle = 0.0
    io = alpha < 0.5 and abs(angle) > settings.nu_thr
    return Decision(alpha=float(alpha), mode=MODE_SAFE_STOP if safe_stop else MODE_NOMINAL,
                    u_r=u_r, R=R, closest_obstacle=j, clearance=dist, approach_speed=approach,
                    io_condition=bool(io))


def inferred_points_for(settings: ArbiterSettings, S, u_h_measured, unit_offsets) -> np.ndarray:
    """Equation (6): n points H_t - K3 u^h_f,t-Ts + o_i (unit_offsets in [0, 1])."""
    H = S[0:3] + rotation_matrix_WB(S[3:6]) @ settings.human_grasp_O
    o = settings.inferred_offset_m * (2.0 * np.asarray(unit_offsets).reshape(-1, 3)[:settings.n_inferred] - 1.0)
    return H - settings.K3 * u_h_measured[0:3] + o


_NO_DECISION = Decision(alpha=1.0, mode=MODE_NOMINAL, u_r=np.zeros(6), R=np.full(3, np.nan),
                        closest_obstacle=-1, clearance=np.inf, approach_speed=0.0, io_condition=False)


@dc.dataclass
class ArbiterMemory:
    inferred_points: np.ndarray = dc.field(default_factory=lambda: np.zeros((0, 3)))
    safe_stop_latched: bool = False
    quiet_s: float = 0.0  # how long the wrist has read (almost) nothing, s (is_quiet)
    released_s: float = 0.0  # how long the object has been taken for released, s
    served: bool = False  # a release was brought to rest and held; the hand has not come back since
    felt_s: float = 0.0  # how long the wrist has felt the human without a break, s
    opposition_Ns: float = 0.0  # I_t, the windowed opposition (OppositionMemory), N·s


class TrustArbiter(LeafSystem):
    """The robot's policy: trust (5), policy (7), safe stop (8), inferred zone (6).

    Input ports:
        object_state (12): S_t sampled at the tick (hold it with a ZeroOrderHold).
        u_star_r (6): the MPC's robot share u*r_t (force W N, torque O N·m).
        u_hat_h (6): the MPC's estimate of the human input, p u*_t.
        measured_human_wrench (6): u^h_{t-Ts} from the wrist sensor.
        random_offsets (3 n): uniform samples in [0, 1) for the offsets o_i.
    Output ports:
        robot_wrench (6): u^r_t, the wrench the robot applies (same convention).
        status (10): alpha, mode (0 nominal, 1 safe stop, 2 released), R_t (3, W, m), index
            of the closest C_r obstacle (-1 none), its distance from R_t (m),
            approach speed (m/s), (IO) condition (0/1), number of inferred points.
        inferred_obstacle_points (abstract (k, 3) array, W, m): the memory of
            equation (6), for the MPC and the drawing.
    """

    def __init__(self, settings: ArbiterSettings):
        super().__init__()
        self._settings = settings
        self._state_port = self.DeclareVectorInputPort("object_state", 12)
        self._u_star_r_port = self.DeclareVectorInputPort("u_star_r", 6)
        self._u_hat_h_port = self.DeclareVectorInputPort("u_hat_h", 6)
        self._measured_port = self.DeclareVectorInputPort("measured_human_wrench", 6)
        self._offsets_port = self.DeclareVectorInputPort("random_offsets", 3 * max(settings.n_inferred, 1))
        self._memory_index = self.DeclareAbstractState(Value(ArbiterMemory()))
        # One decision per Context, shared by the outputs and the memory update.
        self._decision = self.DeclareCacheEntry(
            "decision", ValueProducer(allocate=Value(_NO_DECISION).Clone, calc=self._calc_decision),
            {self.all_input_ports_ticket(), self.abstract_state_ticket(self._memory_index)})
        self.DeclarePeriodicUnrestrictedUpdateEvent(settings.time_step_s, 0.0, self._remember)
        # Computed from the decision alone (not from time or a continuous
        # state): without these prerequisites Drake recomputes them, and
        # everything downstream, at every integrator stage between ticks.
        decided = {self._decision.ticket()}
        self.DeclareVectorOutputPort("robot_wrench", 6, self._calc_robot_wrench, prerequisites_of_calc=decided)
        self.DeclareVectorOutputPort("status", len(STATUS_NAMES), self._calc_status,
                                     prerequisites_of_calc=decided | {self.abstract_state_ticket(self._memory_index)})
        self.DeclareAbstractOutputPort(
            "inferred_obstacle_points", lambda: Value(np.zeros((0, 3))), self._calc_points,
            prerequisites_of_calc={self.abstract_state_ticket(self._memory_index)})

    @property
    def settings(self) -> ArbiterSettings:
        return self._settings

    def _memory(self, context) -> ArbiterMemory:
        return context.get_abstract_state(self._memory_index).get_value()

    def _calc_decision(self, context, value) -> None:
        value.set_value(decide(self._settings, self._state_port.Eval(context), self._u_star_r_port.Eval(context),
                               self._u_hat_h_port.Eval(context), self._measured_port.Eval(context),
                               self._memory(context).safe_stop_latched, self._memory(context).quiet_s,
                               self._memory(context).released_s, self._memory(context).opposition_Ns,
                               self._memory(context).served))

    def _decide(self, context) -> Decision:
        return self._decision.Eval(context)

    def _remember(self, context, state):
        if context.get_time() <= 0.0:
            return  # no decision has been taken before the first tick
        decision = self._decide(context)
        memory = self._memory(context)
        points = memory.inferred_points
        S, measured = self._state_port.Eval(context), self._measured_port.Eval(context)
        measured = np.where(np.isfinite(measured), measured, 0.0)
        if self._settings.policy.inferred_zone and decision.io_condition and self._settings.n_inferred > 0:
            new = inferred_points_for(self._settings, S, measured, self._offsets_port.Eval(context))
            centre = new.mean(axis=0)
            far_from_known = len(points) == 0 or \
                np.min(np.linalg.norm(points - centre, axis=1)) >= self._settings.inferred_spacing_m
            room = self._settings.max_inferred_points - len(points)
            if far_from_known and room > 0:
                points = np.vstack([points, new[:room]])
        u_hat_h = self._u_hat_h_port.Eval(context)
        quiet = is_quiet(self._settings, S, u_hat_h, measured)
        opposition_Ns = 0.0
        if self._settings.opposition is not None:
            Ts = self._settings.time_step_s
            opposition_Ns = min(self._settings.opposition.impulse_Ns,
                                memory.opposition_Ns * np.exp(-Ts / self._settings.opposition.window_s)
                                + Ts * opposition(u_hat_h, measured, rotation_matrix_WB(S[3:6]) @ S[6:9],
                                                  self._settings.opposition.moving_speed_m_per_s))
        Ts, release = self._settings.time_step_s, self._settings.release
        released = decision.mode == MODE_RELEASED
        released_s = memory.released_s + Ts if released else 0.0
        felt = release is not None and bool(np.linalg.norm(measured[0:3]) >= release.force_N)
        felt_s = memory.felt_s + Ts if felt else 0.0
        served = release is not None and not (felt_s >= release.rearm_s - 1e-9) and (
            memory.served or (released and released_s >= release.hold_s - 1e-9))
        state.get_mutable_abstract_state(self._memory_index).set_value(
            ArbiterMemory(inferred_points=points, safe_stop_latched=decision.mode == MODE_SAFE_STOP,
                          quiet_s=memory.quiet_s + Ts if quiet else 0.0, released_s=released_s,
                          served=served, felt_s=felt_s, opposition_Ns=opposition_Ns))

    def _calc_robot_wrench(self, context, output):
        output.SetFromVector(self._decide(context).u_r)

    def _calc_status(self, context, output):
        d = self._decide(context)
        output.SetFromVector(np.concatenate([
            [d.alpha, d.mode], d.R, [d.closest_obstacle, d.clearance, d.approach_speed,
                                     float(d.io_condition), len(self._memory(context).inferred_points)]]))

    def _calc_points(self, context, output):
        output.set_value(self._memory(context).inferred_points)
