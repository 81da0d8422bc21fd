"""Trust and safe stop: the robot's policy, equations (5)-(8) of the paper.

Every Ts the arbiter compares the MPC's estimate of the human's input with the
sensor's measurement of it and shares authority accordingly:

* Trust, equation (5): ``alpha_t = 1 - min(1, ||u_hat^h_t - u^h_{t-Ts}|| / delta_thr)``,
  the norm taken over the whole 6-vector (N and N·m), as the paper does.
  ``delta_thr`` is not given in the paper. Our default, 30, is Table II's
  threshold of an intervening force: a human who pushes against the plan as
  hard as the paper counts as intervening gets full authority (alpha = 0),
  and alpha < 1/2 once the disagreement exceeds 15 N, while sensor noise and
  a follower's lag behind the plan's rate-limited wrench (a few N) keep
  alpha near 1.
* Policy, equation (7)::

      u^r_t = proj_Ur(alpha u*r_t + K1 (1 - alpha) u^h_{t-Ts})      unless (SS)
      u^r_t = proj_Ur(-K2 Rdot_t / Ts  [- u^h_f,t-Ts])             under (SS)
      tau^r_t = proj(-(K2 / M) J w_t / Ts  [- u^h_tau,t-Ts])        (our addition)

  ``proj_Ur`` onto the box U^r is exact (a clip per axis). R_t is the robot's
  sample point on the object closest to any obstacle of C_r, Rdot_t its
  velocity in W. C_r is the obstacles the robot knows, as in the paper;
  ``safe_stop_guards_workspace`` [false] adds the faces of the workspace X.
  (With them, d_thr = 0.15 m reaches 10 cm above a floor the object may
  legitimately pass close to, e.g. under a box only the human knows, and the
  latched brake holds it there while the human still pushes down: Fig. 3's
  object then never reaches its target.)
* Safe stop condition, equation (8): alpha_t < 1/2, the distance from R_t to
  the nearest point o of that obstacle <= d_thr, and
  ``Rdot_t · (o - R_t) / ||o - R_t|| > v_thr`` (we normalise the direction so
  that v_thr is a speed, m/s, as Table I's units say).

With the safety layer (``controller.safety_filter: !BrakingBarrierConfig``,
the default; :mod:`cotransport.systems.safety`) three changes to the policy
go, each a field of :class:`ArbiterConfig` (``admittance_follower``,
``release_detection``, ``opposition_memory``), on by default and off in its
``paper`` preset, the paper's literal policy:

* the follower branch renders an admittance, ``K1 u^h - (1 + K1) D [v_W;
  w_B]`` (``follower_damping``): the paper's ``K1 u^h`` makes the pair
  accelerate at twice the human's rate with nothing to stop it, so a push
  that ends leaves the object coasting; with the damper it comes to rest;
* a released object (:func:`is_quiet` for ``release.after_s``) is told apart
  from a disagreeing human: a missing force reads as a large gap to p u*,
  trust falls and the robot follows a hand that is no longer there. Released
  (mode 2), alpha = 1: the robot brings the object to rest and holds it for
  ``release.hold_s``, then, if the wrist is still quiet, carries on with all
  of u*, until the wrist feels the human again. Only holding would deadlock
  with a partner who follows without pushing (Fig. 4 after the leader
  yields); carrying on at once would carry a released object on at the
  planner's pace instead of stopping it.

* trust that sees persistence (``opposition``, :class:`OppositionMemory`):
  (5) is memoryless, so a human who keeps pushing a little against the plan
  (3 N against its 13 N, say) reads as agreement for ever (alpha 0.68) and
  the pair holds each other still. The opposition o_t = max(0, -u^h_F ·
  d_t) (1 - min(1, max(0, v_W · d_t) / v_m)), d_t the unit direction of the
  plan's expected human force p u*_F (none below 0.5 N: in a deadlock the
  plan's force is its direction of motion), counts a push against the plan
  while it holds the object back: fully at a standstill, not at all once the
  object moves the plan's way at v_m (``moving_speed_m_per_s``, 5 cm/s, the
  safe stop's v_thr), so a follower's arm damping while the pair cruises is
  not opposition. It is integrated over an exponential window W, I_t = sum
  of o Ts e^(-age/W), held at most at ``impulse`` (so that a long hard push
  does not keep trust down for long after it ends: from the cap, alpha is
  back above 1/2 within W ln 2, 1.4 s), and trust is min((5), 1 - I_t /
  impulse): a human who keeps opposing gets authority, within the safety
  layer's limits. Policies whose trust is fixed (``mpc_only``) are left
  alone.

Two choices the paper leaves open, each a switch (defaults in brackets):

* ``safe_stop_cancels_human`` [true]: the paper's Fig. 4 says the braking
  input "cancels out the human inputs", but its formula has only the
  velocity term; with it alone a 50 N push still drives the object into the
  wall. We subtract the measured human wrench as well; false gives the
  literal formula.
* ``safe_stop_latch`` [false; true in the ``paper`` preset]: once braking has stopped the object, Rdot is
  below v_thr and (8) releases, the robot follows the still-pushing human for
  one step, and (8) fires again: the object creeps into the wall in
  increments. Latched, safe stop holds while alpha < 1/2, R_t stays within
  d_thr, and the object still approaches or the human still pushes toward
  the obstacle. False gives the literal, memoryless condition; with the
  safety layer the barrier keeps a braked object from creeping into the
  wall, and latched, the stop held a pair whose target lies within d_thr of
  a wall at a standstill (Fig. 3: 12 s, 5 cm short).

Equation (7)'s safe stop is a force; we brake the rotation the same way (the
torque that stops the angular velocity in one period, K2/M times the
inertia). Without it the robot applies no torque while braking and the
object keeps whatever spin it had (in Fig. 3 it rolled past 80 deg).

Inferred obstacle zone, equation (6), condition (IO): alpha_t < 1/2 and the
angle between u_hat^h_f,t and u^h_f,t-Ts exceeds nu_thr. Then n virtual
obstacle points ``H_t - K3 u^h_f,t-Ts + o_i`` are placed (H_t the human's
grasp point, o_i uniform in a cube of half-side ``inferred_offset_m`` drawn
from the random input port) and kept for the rest of the run. A new set is
kept only if its centre is at least ``inferred_spacing_m`` from every point
already kept, and at most ``max_inferred_points`` are kept, so that a long
push (IO holding for many steps at one place) does not flood the MPC.

Timing. The policy output is computed from the sampled object state and the
planner's and sensor's held outputs at t, so it is exact at every Ts. The
memory (inferred points, latch) is a periodic unrestricted update; at the
tick t + Ts it evaluates the same decision on the held values of time t
(which are still the inputs before that tick's updates), so the points are
those of equation (6) at t, available to the MPC from t + 2 Ts.
"""


import dataclasses as dc
import math
import typing

import numpy as np
from pydrake.common.value import Value
from pydrake.systems.framework import LeafSystem, ValueProducer

from pydrake.common.containers import namedview

from cotransport.systems.interfaces import TransportTask
from cotransport.systems.obstacles import ObstacleSet, object_surface_points
from cotransport.systems.policies import Policy
from cotransport.systems.rotations import rotation_matrix_WB

MODE_NOMINAL, MODE_SAFE_STOP, MODE_RELEASED = 0, 1, 2
STATUS_NAMES = ("alpha", "mode", "R_x", "R_y", "R_z", "closest_obstacle", "clearance_robot_m",
                "approach_speed_m_per_s", "io_condition", "inferred_points")
ArbiterStatus = namedview("ArbiterStatus", STATUS_NAMES)
"""Named entries of the arbiter's ``status`` port (see :class:`TrustArbiter`)."""


@dc.dataclass
class ReleaseDetection:
    """When a quiet wrist means a hand that let go (see :func:`is_quiet`).
    Released, the robot brings the object to rest and holds it; release
    detection is for liveness, not safety (a false release stops the object
    for a while, inside the barrier)."""

    # Measured human force below this is quiet, N: about three times what an
    # empty wrist reads (0.2 N of sensor noise per axis, 0.1 N of tremor), and
    # below what the project's follower supplies while it accelerates
    # (1.3-1.9 N); UR's force-mode dead band, 2 N, would take that follower
    # for a released object.
    force_N: float = 1.0
    # While the plan expects at least this of the human, |p u*_F|, N (a
    # missing share of 4 N lowers trust (5) by 0.13).
    expected_share_N: float = 4.0
    # For this long, s: longer than the slowest triggered reaction (320 ms,
    # Crago, Houk & Hasan 1976) plus the rise of a voluntary force (~0.1 s).
    after_s: float = 0.5
    # A released object is braked to rest with this time constant, s (from
    # the speed bound to under 1 mm/s in 1.5 s).
    rest_time_constant_s: float = 0.25
    # And held this long, s; still quiet after it, the robot carries on with
    # all of u* (a partner who follows without pushing reads as quiet too).
    hold_s: float = 1.5

    def problems(self):
        for key in ("force_N", "expected_share_N", "after_s", "rest_time_constant_s", "hold_s"):
            if not getattr(self, key) > 0:
                yield key, f"must be > 0, got {getattr(self, key)}"


@dc.dataclass
class OppositionMemory:
    """Trust that sees persistent opposition (see the module doc)."""

    # W, the time constant of the exponential window, s: four times the
    # release's 0.5 s and well inside the 8 s after which a run is stalled.
    window_s: float = 2.0
    # I at which alpha reaches 0, N·s (a sustained o reaches W o): a steady
    # 3 N against the plan (the study's deadlocks ended with 3 to 6 N); the
    # sensor's 0.2 N of noise costs 0.07 of alpha.
    impulse_Ns: float = 6.0
    # v_m: moving the plan's way this fast, nothing is held back, m/s.
    moving_speed_m_per_s: float = 0.05

    def problems(self):
        for key in ("window_s", "impulse_Ns", "moving_speed_m_per_s"):
            if not getattr(self, key) > 0:
                yield key, f"must be > 0, got {getattr(self, key)}"


# Below this expected human force |p u*_F|, N, the plan expects nothing to
# oppose: in a deadlock the plan's force is its direction of motion.
_MIN_EXPECTED_FORCE_N = 0.5


def opposition(u_hat_h, u_h_measured, v_W=np.zeros(3), moving_speed=0.05) -> float:
    """o_t, N: how hard the human pushes against the plan's expected human
    force p u*_F (0 when that is below 0.5 N), weighted by how little the
    object moves the plan's way (1 at rest, 0 from ``moving_speed``, m/s;
    ``v_W`` the object's velocity in W)."""
    f_hat = np.asarray(u_hat_h[0:3], float)
    norm = np.linalg.norm(f_hat)
    if norm < _MIN_EXPECTED_FORCE_N:
        return 0.0
    direction = f_hat / norm
    held = 1.0 - min(1.0, max(0.0, float(np.asarray(v_W, float) @ direction)) / moving_speed)
    return max(0.0, -float(np.asarray(u_h_measured[0:3], float) @ direction)) * held


@dc.dataclass(frozen=True)
class ArbiterSettings:
    """Everything the arbiter needs, in SI units (:meth:`ArbiterConfig.settings`)."""

    policy: Policy
    time_step: float  # Ts, s
    delta_thr: float  # equation (5), N (and N·m)
    K1: float
    K2: float  # kg: the safe stop's gain, equation (7)
    K3: float  # m/N: equation (6)
    d_thr: float  # m
    v_thr: float  # m/s
    nu_thr: float  # rad
    u_r_max: np.ndarray  # (6,) half-widths of the box U^r, N and N·m
    mass: float  # of the object, kg
    inertia_diagonal: np.ndarray  # of the object, kg·m²
    obstacles: ObstacleSet  # C_r (and the workspace faces if asked)
    points_O: np.ndarray  # the robot's sample points on the object, O frame
    human_grasp_O: np.ndarray  # the human's grasp point, O frame, m
    n_inferred: int  # n of equation (6)
    inferred_offset_m: float  # half-side of the cube the offsets o_i are drawn in, m
    safe_stop_cancels_human: bool
    safe_stop_latch: bool
    inferred_spacing_m: float = 0.03  # a new set of points this far from every kept one, m
    max_inferred_points: int = 60
    # The follower branch: None is the paper's K1 u^h; a (6,) damping (N·s/m,
    # N·m·s/rad) renders the admittance K1 u^h - (1 + K1) D [v_W; w_B].
    follower_damping: np.ndarray | None = None
    # None: no release detection (the paper's policy).
    release: ReleaseDetection | None = None
    # None: trust (5) alone (the paper's); else it also sees persistent opposition.
    opposition: OppositionMemory | None = None



@dc.dataclass
class ArbiterConfig:
    """``controller.arbiter``: trust (5), policy (7), the safe stop (8), the
    inferred zone (6) (Table I), and the choices the paper leaves open. The
    defaults are the controller with the safety layer (its admittance
    follower, release detection, memory of opposition, no latch); the
    shorthand ``paper`` is the paper's literal policy (7), latched (see the
    module doc), for ``controller.safety_filter: none``."""

    # delta_thr of equation (5), N (and N·m): the estimate/measurement gap at
    # which trust reaches 0. Not given in the paper; Table II's 30 N
    # intervening force (see the module doc).
    delta_thr: float = 30.0
    # K1 of policy (7), the follower's gain on the measured human wrench.
    K1: float = 1.0
    # Safe stop (8): thresholds d_thr, m, and v_thr, m/s (Table I), and K2,
    # kg: -K2 Rdot / Ts is a dead-beat stop when K2 is the object's mass.
    d_thr: float = 0.15
    v_thr: float = 0.05
    K2: float = 10.0
    # Inferred obstacle zone (6): angle threshold nu_thr, rad, gain K3, m/N,
    # number of points n, and the half-side of the cube the offsets o_i are
    # drawn in, m (Table I leaves the last two open).
    nu_thr: float = math.pi / 6
    K3: float = 0.005
    inferred_points: int = 5
    inferred_offset_m: float = 0.02
    # A new set of points is kept only this far from every kept one, m, and
    # at most this many points are kept (a long push does not flood the MPC).
    inferred_spacing_m: float = 0.03
    max_inferred_points: int = 60
    # Safe stop choices the paper leaves open (module doc): brake against the
    # measured human force too; hold the safe stop while it is still needed
    # (the latch: off with the safety layer, whose barrier keeps a braked
    # object from creeping into the wall, and latched the stop held Fig. 3's
    # pair at a standstill 5 cm short of a target within d_thr of the wall);
    # count the workspace's faces among the obstacles (8) guards.
    safe_stop_cancels_human: bool = True
    safe_stop_latch: bool = False
    safe_stop_guards_workspace: bool = False
    # The follower branch as an admittance, K1 u^h - (1 + K1) D [v_W; w_B]
    # (false: the paper's K1 u^h): a virtual mass M / (1 + K1) with this
    # damper, so that a released object comes to rest (time constant M / ((1
    # + K1) D), 0.25 s for the defaults), N·s/m and N·m·s/rad. UR's admittance
    # example damps 12.5 N·s/m on an 11 kg virtual mass; ours stops a released
    # object within 1.5 s from the speed bound.
    admittance_follower: bool = True
    follower_damping_Ns_per_m: float = 20.0
    follower_rot_damping_Nms_per_rad: float = 0.5
    # Tell a released object from a disagreeing human (false: never).
    release_detection: bool = True
    release: ReleaseDetection = dc.field(default_factory=ReleaseDetection)
    # Trust that also sees persistent opposition (false: trust (5) alone).
    opposition_memory: bool = True
    opposition: OppositionMemory = dc.field(default_factory=OppositionMemory)

    shorthands: typing.ClassVar[dict] = {
        "with_safety_layer": {},
        "paper": {"safe_stop_latch": True, "admittance_follower": False, "release_detection": False,
                  "opposition_memory": False}}

    def problems(self):
        for key in ("delta_thr", "K1", "K2", "K3", "d_thr", "v_thr", "nu_thr", "inferred_spacing_m"):
            if not getattr(self, key) > 0:
                yield key, f"must be > 0, got {getattr(self, key)}"
        for key in ("inferred_offset_m", "follower_damping_Ns_per_m", "follower_rot_damping_Nms_per_rad"):
            if not getattr(self, key) >= 0:
                yield key, f"must be >= 0, got {getattr(self, key)}"
        for key in ("inferred_points", "max_inferred_points"):
            if not getattr(self, key) >= 0:
                yield key, "must be >= 0"

    def settings(self, policy: Policy, task: TransportTask) -> ArbiterSettings:
        """The arbiter's settings for a policy and a task."""
        damping = np.repeat([self.follower_damping_Ns_per_m, self.follower_rot_damping_Nms_per_rad], 3)
        return ArbiterSettings(
            policy=policy, time_step=task.time_step, delta_thr=self.delta_thr, K1=self.K1, K2=self.K2,
            K3=self.K3, d_thr=self.d_thr, v_thr=self.v_thr, nu_thr=self.nu_thr, u_r_max=task.u_r_max,
            mass=task.params.mass, inertia_diagonal=np.asarray(task.params.inertia_diagonal, float),
            obstacles=task.robot_known(with_workspace=self.safe_stop_guards_workspace),
            points_O=object_surface_points(task.half_size), human_grasp_O=np.asarray(task.human_grasp_O, float),
            n_inferred=self.inferred_points, inferred_offset_m=self.inferred_offset_m,
            safe_stop_cancels_human=self.safe_stop_cancels_human, safe_stop_latch=self.safe_stop_latch,
            inferred_spacing_m=self.inferred_spacing_m, max_inferred_points=self.max_inferred_points,
            follower_damping=damping if self.admittance_follower else None,
            release=dc.replace(self.release) if self.release_detection else None,
            opposition=dc.replace(self.opposition) if self.opposition_memory else None)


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
           quiet_s: float = 0.0, released_s: float = 0.0, opposition_Ns: float = 0.0) -> Decision:
    """Equations (5), (7), (8) and condition (IO) for one time step.

    ``quiet_s`` is how long the wrist has been quiet before this tick
    (:func:`is_quiet`); with ``settings.release``, once it has been for
    ``release.after_s`` the object is taken as released (mode
    ``MODE_RELEASED``, alpha = 1): the robot brings it to rest and holds it for
    ``release.hold_s`` (``released_s`` is the time released so far), then, if
    the wrist is still quiet, carries on with all of u*, until the wrist feels
    the human again. ``opposition_Ns`` is I_t of ``settings.opposition``
    before this tick. A non-finite entry of the measured wrench (a sensor
    fault) is read as zero."""
    u_h_measured = np.where(np.isfinite(u_h_measured), u_h_measured, 0.0)
    if settings.release is not None and is_quiet(settings, S, u_hat_h, u_h_measured) \
            and quiet_s + settings.time_step >= settings.release.after_s - 1e-9:
        R, _, j, dist, _, approach, _ = closest_point_to_obstacles(settings, S)
        if released_s < settings.release.hold_s - 1e-9:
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
        brake[0:3] = -settings.K2 * Rdot / settings.time_step
        # The same one-period stop for the rotation: K2 is a mass (kg), K2/M
        # scales the inertia alike.
        brake[3:6] = -settings.K2 / settings.mass * settings.inertia_diagonal * S[9:12] / settings.time_step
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
        self.DeclarePeriodicUnrestrictedUpdateEvent(settings.time_step, 0.0, self._remember)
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
                               self._memory(context).released_s, self._memory(context).opposition_Ns))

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
            Ts = self._settings.time_step
            opposition_Ns = min(self._settings.opposition.impulse_Ns,
                                memory.opposition_Ns * np.exp(-Ts / self._settings.opposition.window_s)
                                + Ts * opposition(u_hat_h, measured, rotation_matrix_WB(S[3:6]) @ S[6:9],
                                                  self._settings.opposition.moving_speed_m_per_s))
        state.get_mutable_abstract_state(self._memory_index).set_value(
            ArbiterMemory(inferred_points=points, safe_stop_latched=decision.mode == MODE_SAFE_STOP,
                          quiet_s=memory.quiet_s + self._settings.time_step if quiet else 0.0,
                          released_s=memory.released_s + self._settings.time_step
                          if decision.mode == MODE_RELEASED else 0.0, opposition_Ns=opposition_Ns))

    def _calc_robot_wrench(self, context, output):
        output.SetFromVector(self._decide(context).u_r)

    def _calc_status(self, context, output):
        d = self._decide(context)
        output.SetFromVector(np.concatenate([
            [d.alpha, d.mode], d.R, [d.closest_obstacle, d.clearance, d.approach_speed,
                                     float(d.io_condition), len(self._memory(context).inferred_points)]]))

    def _calc_points(self, context, output):
        output.set_value(self._memory(context).inferred_points)
