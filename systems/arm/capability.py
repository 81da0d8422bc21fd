"""What the UR5e can deliver at a posture and along the way: the joint
torques under the admittance as an affine map of the net wrench and the
human's, their velocity terms over the filter's speed box, and the largest
fraction lam of U^h the rated torques hold.

With the dynamic arm the filter decides the *net* wrench w on the virtual
object (``ArmLimits.net_wrench``): the human's estimate d, clipped to
lam U^h, drives it, and the robot commands u^r = w - d. At a posture q with
the object moving at twist V the joints then carry

    tau = b0 + A w - G d + c(q, V)          (B = A - G: tau = b0 + A u^r + B d + c),

b0 the arm's and the robot's share of the object's weight, A the net
wrench's acceleration of arm and object (through the grasp), G the human's
wrench through the grasp (the feed-forward cancels it: the joints hold it
statically), c the velocity terms (Coriolis and centrifugal less the joints'
acceleration that keeps the object's twist; quadratic in V). A posture holds
lam when, for every w in the filter's net box (ratio - 1) lam U^h and every
d in lam U^h, ``|b0| + cbar + |A| w + |G| d <= (1 - reserve) tau_max`` on
every joint, cbar the bound of |c| over the speed box the filter enforces:
:func:`certified_scale` is the largest such lam (closed form).

Along the way (:func:`certify`) the postures are one inverse-kinematics
branch, continued by Newton steps from the arm's start posture along the
routes and out into the region the filter keeps the object in
(:class:`BranchIK`), at the attitudes the filter allows there (tilt, yaw
band). ``docs/safety.md`` (*The UR5e as it is*) has the argument and what
stays outside it.
"""

from __future__ import annotations

import dataclasses as dc
import itertools

import numpy as np
from pydrake.math import RigidTransform, RollPitchYaw, RotationMatrix
from pydrake.multibody.tree import JacobianWrtVariable, MultibodyForces

from cotransport.cache import content_digest
from cotransport.systems.arm.plant import GRAVITY_W, make_arm_plant, weight_shares
from cotransport.systems.arm.ur5e import (GRASP_FRAME, TORQUE_LIMITS_NM, check_reachable, initial_joint_positions,
                                          object_pose, plant_for)
from cotransport.systems.interfaces import Capability
from cotransport.systems.model import rotation_matrix_WB, route_over_boxes

# The share of the rated joint torques kept for what the map leaves out: the
# servo's correction of the estimate's one-period lag and of the tracking
# error (measured, not bounded: docs/safety.md).
TORQUE_RESERVE = 0.05


@dc.dataclass(frozen=True)
class TorqueMap:
    """tau = b0 + A u^r + B d + c at one posture (u^r, d: force W N, torque O
    N·m; the net wrench w = u^r + d), |c| <= velocity over the speed box."""

    b0: np.ndarray  # (6,) N·m
    A: np.ndarray  # (6, 6) the net wrench
    B: np.ndarray  # (6, 6) the human's, beyond the net (A - B: through the grasp)
    velocity: np.ndarray  # (6,) N·m, the bound of the velocity terms (zeros: at rest)


# The body rates within this factor of the bound on the rotation vector's
# rate the filter's rows keep (|w| <= rate (1 + phi) in its corridor, phi <= 0.015 rad).
BODY_RATE_FACTOR = 1.02


def speed_box(max_speed: float, max_angular_speed: float) -> np.ndarray:
    """The filter's speed box as (6,) half-widths: the centre's velocity per
    world axis (its norm bound over sqrt 3), m/s, and the body rates, rad/s."""
    return np.array([max_speed / np.sqrt(3.0)] * 3 + [max_angular_speed * BODY_RATE_FACTOR] * 3)


def torque_map(model, context, body, q, S, mass: float, inertia, human_grasp_O, human_share: float,
               speeds=None) -> TorqueMap:
    """The map at joints q holding the object at S, on the continuous
    arm-and-object model of :func:`~cotransport.systems.arm.plant.make_arm_plant`;
    with ``speeds`` (:func:`speed_box`) the bound of its velocity terms."""
    model.SetPositions(context, q)
    model.SetVelocities(context, np.zeros(6))
    R = rotation_matrix_WB(np.asarray(S[3:6], float))
    inertia = np.asarray(inertia, float)
    world = model.world_frame()
    J = model.CalcJacobianSpatialVelocity(context, JacobianWrtVariable.kV, body.body_frame(), np.zeros(3), world, world)
    J_h = model.CalcJacobianTranslationalVelocity(context, JacobianWrtVariable.kV, body.body_frame(),
                                                  np.asarray(human_grasp_O, float), world, world)
    M = model.CalcMassMatrix(context)
    b0 = -model.CalcGravityGeneralizedForces(context) - J_h.T @ (-human_share * mass * GRAVITY_W)
    # A: the free body's acceleration under a wrench (force W, torque O), through the joints' inertia.
    to_acceleration = np.zeros((6, 6))
    to_acceleration[0:3, 3:6] = R / inertia
    to_acceleration[3:6, 0:3] = np.eye(3) / mass
    A = M @ np.linalg.solve(J, to_acceleration)
    to_spatial = np.zeros((6, 6))
    to_spatial[0:3, 3:6], to_spatial[3:6, 0:3] = R, np.eye(3)
    G = J.T @ to_spatial
    velocity = np.zeros(6) if speeds is None else _velocity_bound(model, context, body, J, M, R, inertia,
                                                                  np.asarray(speeds, float))
    return TorqueMap(b0, A, A - G, velocity)


def _velocity_bound(model, context, body, J, M, R, inertia, speeds) -> np.ndarray:
    """max |c_k(V)| over the box |V_i| <= speeds_i (V: the centre's velocity
    W, the body rates O) bounded by sum |Q_k,ij| s_i s_j, c_k(V) = V' Q_k V
    (polarisation: 21 evaluations). c = C(q, v) v + M qdd, qdd the joints'
    acceleration that gives the object its gyroscopic acceleration and keeps
    its twist (J qdd + J̇ v = [R J^-1 (-w x J w); 0])."""
    world, frame, origin = model.world_frame(), body.body_frame(), np.zeros(3)
    to_spatial = np.zeros((6, 6))
    to_spatial[0:3, 3:6], to_spatial[3:6, 0:3] = R, np.eye(3)
    J_inv = np.linalg.inv(J)
    to_joints = J_inv @ to_spatial  # V -> v
    pairs = [(i, i) for i in range(6)] + [(i, j) for i in range(6) for j in range(i + 1, 6)]
    V = np.zeros((len(pairs), 6))
    for n, (i, j) in enumerate(pairs):
        V[n, i] = 1.0
        V[n, j] = 1.0
    bias_term, bias_acceleration = np.empty((len(pairs), 6)), np.empty((len(pairs), 6))
    for n, v in enumerate(V @ to_joints.T):
        model.SetVelocities(context, v)
        bias_term[n] = model.CalcBiasTerm(context)
        A = model.CalcBiasSpatialAcceleration(context, JacobianWrtVariable.kV, frame, origin, world, world)
        bias_acceleration[n, 0:3], bias_acceleration[n, 3:6] = A.rotational(), A.translational()
    model.SetVelocities(context, np.zeros(6))
    w = V[:, 3:6]
    Jw = w * inertia
    gyro = -np.cross(w, Jw) / inertia @ R.T  # (n, 3), world
    wanted = -bias_acceleration
    wanted[:, 0:3] += gyro
    c = bias_term + wanted @ (M @ J_inv).T  # (n, 6): c at each V
    Q = np.zeros((6, 6, 6))
    for n, (i, j) in enumerate(pairs[:6]):
        Q[:, i, i] = c[n]
    for n, (i, j) in enumerate(pairs[6:], start=6):
        Q[:, i, j] = Q[:, j, i] = 0.5 * (c[n] - c[i] - c[j])
    return np.einsum("kij,i,j->k", np.abs(Q), speeds, speeds)


def _loads(m: TorqueMap, u_h_max, ratio: float) -> tuple:
    """(fixed, per unit lam) worst |tau| per joint: the weight and velocity
    terms, and the net box (ratio - 1) lam U^h through A with lam U^h through G."""
    u_h = np.asarray(u_h_max, float)
    return np.abs(m.b0) + m.velocity, (ratio - 1.0) * (np.abs(m.A) @ u_h) + np.abs(m.A - m.B) @ u_h


def certified_scale(m: TorqueMap, u_r_max, u_h_max, ratio: float, reserve: float = TORQUE_RESERVE) -> float:
    """The largest lam such that, with the filter's net wrench in (ratio - 1)
    lam U^h and the human in lam U^h (the robot's command then within
    ratio lam U^h, at most U^r), every joint stays within (1 - reserve) of its
    rating (0 if the weight and velocity terms alone exceed it)."""
    fixed, per = _loads(m, u_h_max, ratio)
    room = (1.0 - reserve) * TORQUE_LIMITS_NM - fixed
    if np.any(room < 0):
        return 0.0
    u_h = np.asarray(u_h_max, float)
    within_u_r = float(np.min(np.asarray(u_r_max, float)[u_h > 0] / (ratio * u_h[u_h > 0])))
    return float(min(np.min(room / np.maximum(per, 1e-12)), within_u_r))


def binding_joint(m: TorqueMap, u_h_max, ratio: float, reserve: float = TORQUE_RESERVE) -> int:
    """The joint (0-5) that sets :func:`certified_scale`."""
    fixed, per = _loads(m, u_h_max, ratio)
    return int(np.argmin(((1.0 - reserve) * TORQUE_LIMITS_NM - fixed) / np.maximum(per, 1e-12)))


# ----------------------------------------------------------------------------
# One branch: the grasp's inverse kinematics continued from the start posture
# ----------------------------------------------------------------------------

STEP_M, STEP_RAD = 0.05, 0.1  # the continuation's largest step, m and rad
# The flange Jacobian's smallest singular value a held posture keeps: below
# it the velocity terms over the filter's speed box grow past the joints'
# ratings (at 0.5 m/s, 13 N·m at 0.1 and 550 N·m at 0.03, Fig. 4's corners).
SINGULAR_VALUE_MIN = 0.08


class BranchIK:
    """The grasp's inverse kinematics on one branch: Newton steps from a
    posture to a nearby grasp pose (the square flange Jacobian), and paths of
    such steps, each no longer than STEP_M and STEP_RAD. A posture the steps
    reach within the joint limits and away from a singularity
    (SINGULAR_VALUE_MIN) is the one the arm, moving there continuously, takes."""

    def __init__(self, mount):
        self._plant = plant_for(mount)
        self._context = self._plant.CreateDefaultContext()
        self._frame = self._plant.GetFrameByName(GRASP_FRAME)
        self._X_OG = mount.X_OG
        self._lower = self._plant.GetPositionLowerLimits()
        self._upper = self._plant.GetPositionUpperLimits()

    def _error_and_jacobian(self, q, X_WG: RigidTransform):
        self._plant.SetPositions(self._context, q)
        X = self._frame.CalcPoseInWorld(self._context)
        R_err = (X_WG.rotation() @ X.rotation().inverse()).ToAngleAxis()
        error = np.concatenate([R_err.axis() * R_err.angle(), X_WG.translation() - X.translation()])
        J = self._plant.CalcJacobianSpatialVelocity(self._context, JacobianWrtVariable.kV, self._frame, np.zeros(3),
                                                    self._plant.world_frame(), self._plant.world_frame())
        return error, J

    def solve(self, q, S) -> tuple:
        """(q, ok): Newton from q to the grasp of state S (1e-9 m and rad)."""
        X_WG = object_pose(S) @ self._X_OG
        q = np.asarray(q, float).copy()
        error, J = self._error_and_jacobian(q, X_WG)
        for _ in range(12):
            if not np.linalg.norm(error) >= 1e-9:
                break
            try:
                q = q + np.linalg.solve(J, error)
            except np.linalg.LinAlgError:
                break
            error, J = self._error_and_jacobian(q, X_WG)
        ok = (np.linalg.norm(error) < 1e-7 and np.all(q >= self._lower) and np.all(q <= self._upper)
              and np.linalg.svd(J, compute_uv=False)[-1] >= SINGULAR_VALUE_MIN)
        return q, bool(ok)

    def along(self, q, S_from, S_to) -> tuple:
        """(q, ok): the posture at S_to reached from q (at S_from) by steps
        along the straight way (positions and Z-Y-X angles interpolated)."""
        S_from, S_to = np.asarray(S_from, float), np.asarray(S_to, float)
        n = max(1, int(np.ceil(max(np.linalg.norm(S_to[0:3] - S_from[0:3]) / STEP_M,
                                   np.max(np.abs(S_to[3:6] - S_from[3:6])) / STEP_RAD))))
        ok = True
        for t in np.linspace(0.0, 1.0, n + 1)[1:]:
            q, ok = self.solve(q, S_from + t * (S_to - S_from))
            if not ok:
                break
        return q, ok

    def singular_value(self, q) -> float:
        """The flange Jacobian's smallest singular value at q."""
        self._plant.SetPositions(self._context, q)
        J = self._plant.CalcJacobianSpatialVelocity(self._context, JacobianWrtVariable.kV, self._frame, np.zeros(3),
                                                    self._plant.world_frame(), self._plant.world_frame())
        return float(np.linalg.svd(J, compute_uv=False)[-1])


# ----------------------------------------------------------------------------
# Along the way: where the object is taken, and the region the filter keeps it in
# ----------------------------------------------------------------------------

ROUTE_SPACING_M = 0.02  # the routes are sampled this finely
ROUTE_MARGIN_M = 0.05  # the routes' clearance from the boxes (the planner's 20 mm + 30 mm)
# The certified region: the routes' box grown across the way from start to
# target by the first of these that the arm holds, and along it by END_MARGIN_M
# (room for the certificate's standoff at the ends, not for a way beyond them).
REGION_MARGINS_M = (0.05, 0.02, 0.01)
END_MARGIN_M = 0.01
REGION_SPACING_M = 0.1  # the region's grid of postures is at most this coarse
JOINT_NAMES = ("shoulder pan", "shoulder lift", "elbow", "wrist 1", "wrist 2", "wrist 3")


def routes(task, spacing: float = ROUTE_SPACING_M) -> list:
    """Object states (at rest) along the straight way, the route over the
    boxes the robot knows and the route over those the human knows, start to
    target, every ``spacing`` m, the attitude interpolated: one (n, 12) array
    per route, each from the start."""
    start, target = task.start, task.target
    half = task.half_size
    lower, upper = task.obstacles.workspace_lower, task.obstacles.workspace_upper
    z_range = (lower[2] + half[2], upper[2] - half[2]) if lower is not None else (-np.inf, np.inf)
    ways = [np.array([start[0:3], target[0:3]])]
    for who in ("robot", "human"):
        boxes = [o for o in task.obstacles.known_to(who).all if o.kind == "box"]
        if boxes:
            ways.append(route_over_boxes(start[0:3], target[0:3], boxes, half, margin=ROUTE_MARGIN_M,
                                         z_range=z_range))
    out = []
    for way in ways:
        lengths = np.linalg.norm(np.diff(way, axis=0), axis=1)
        total, along, states = max(float(np.sum(lengths)), 1e-9), 0.0, []
        for a, b, length in zip(way[:-1], way[1:], lengths):
            for t in np.linspace(0.0, 1.0, max(2, int(np.ceil(length / spacing)) + 1)):
                S = np.zeros(12)
                S[0:3] = a + t * (b - a)
                S[3:6] = start[3:6] + (along + t * length) / total * (target[3:6] - start[3:6])
                states.append(S)
            along += length
        out.append(np.array(states))
    return out


def route_states(task, spacing: float = ROUTE_SPACING_M) -> np.ndarray:
    """Every route's states (:func:`routes`), one after the other."""
    return np.vstack(routes(task, spacing))


def yaw_band(task, allowance: float) -> tuple:
    """(lower, upper) of the yaw the filter lets the object take, rad: the
    start's and target's yaws, ``allowance`` beyond them."""
    yaws = (float(task.start[5]), float(task.target[5]))
    return min(yaws) - allowance, max(yaws) + allowance


def _axis_points(route_lo: float, route_hi: float, grow_lo: float, grow_hi: float) -> np.ndarray:
    """One axis of the region's grid: the routes' own extent at most
    REGION_SPACING_M apart, and the two faces grown beyond it."""
    inner = (np.linspace(route_lo, route_hi, int(np.ceil((route_hi - route_lo) / REGION_SPACING_M - 1e-9)) + 1)
             if route_hi > route_lo else np.array([route_lo]))
    return np.unique(np.concatenate([[route_lo - grow_lo], inner, [route_hi + grow_hi]]))


def _attitudes(task, max_tilt: float, band: tuple) -> list:
    """The attitudes the region is checked at: the start's and the target's
    own, and their roll and pitch tilted by ``max_tilt`` about the body x and
    y axes at each end of the yaw band (the extremes of the set the filter
    allows)."""
    out = []
    for S in (task.start, task.target):
        candidates = [np.array(S[3:6], float)]
        for yaw in band:
            for tilt in ((max_tilt, 0), (-max_tilt, 0), (0, max_tilt), (0, -max_tilt)):
                candidates.append(np.array([S[3] + tilt[0], S[4] + tilt[1], yaw]))
        out += [rpy for rpy in candidates if not any(np.allclose(rpy, a) for a in out)]
    return out


def certification_postures(task, max_tilt: float, band: tuple) -> tuple:
    """(states (n, 12), postures (n, 6), region, reason): the routes' states
    and the region's, each posture continued on the start posture's branch
    (:class:`BranchIK`): along each route, then out from the route's nearest
    state, then to each of :func:`_attitudes`. The region is the routes' box
    grown, face by face, by the largest of REGION_MARGINS_M (across the way
    from start to target; END_MARGIN_M along it), each at least
    END_MARGIN_M plus :func:`attitude_excess` (if no such region holds,
    without it), at which the branch holds every posture of that face, within the
    workspace; its grid is at most REGION_SPACING_M coarse."""
    ik = BranchIK(task.mount)
    q0 = initial_joint_positions(task.mount, task.start)
    states, postures, failed = [], [], 0
    for route in routes(task):
        q, ok = ik.solve(q0, route[0])
        for k, S in enumerate(route):
            if k:
                q, ok = ik.along(q, route[k - 1], S)
            states.append(S)
            postures.append(q)
            failed += not ok
    route_S, route_q = np.array(states), np.array(postures)
    lo, hi = _box(route_S)
    if failed:
        return route_S, route_q, (lo, hi), (f"{failed} of the routes' postures leave the start posture's IK branch "
                                            f"(a joint limit, or the flange Jacobian's smallest singular value "
                                            f"below {SINGULAR_VALUE_MIN})")
    travel = task.target[0:3] - task.start[0:3]
    across = np.sqrt(np.clip(1.0 - (travel / max(np.linalg.norm(travel), 1e-9)) ** 2, 0.0, 1.0))
    levels = np.array([END_MARGIN_M + across * max(0.0, m - END_MARGIN_M) for m in REGION_MARGINS_M])  # (k, 3)
    # First with room for the object at rest at each end at its own attitude;
    # where the arm cannot hold that far, without it (an end yawed or tilted
    # then cannot be certified at rest).
    candidates = (np.maximum(levels, END_MARGIN_M + attitude_excess(task)), levels)
    room_lo, room_hi = np.full(3, np.inf), np.full(3, np.inf)
    if task.obstacles.workspace_lower is not None:
        room_lo = np.maximum(lo - (task.obstacles.workspace_lower + task.half_size), 0.0)
        room_hi = np.maximum(task.obstacles.workspace_upper - task.half_size - hi, 0.0)
    attitudes = _attitudes(task, max_tilt, band)
    found, seeds = {}, [(S, q) for S, q in zip(route_S, route_q)]  # seeds: level postures to continue from
    for levels in candidates:
        level = np.zeros((2, 3), int)  # each face's margin level
        while True:
            grow_lo = np.minimum(levels[level[0], range(3)], room_lo)
            grow_hi = np.minimum(levels[level[1], range(3)], room_hi)
            axes = [_axis_points(lo[i], hi[i], grow_lo[i], grow_hi[i]) for i in range(3)]
            points = list(itertools.product(*axes))
            unheld = []
            for p in points:
                key = tuple(np.round(p, 9))
                if key not in found:
                    found[key] = _region_point(ik, seeds, np.array(p), attitudes)
                if not all(held for _, _, held in found[key]):
                    unheld.append(np.array(p))
            if not unheld:
                extra = [found[tuple(np.round(p, 9))] for p in points]
                extra_S = np.array([S for point in extra for S, _, _ in point])
                extra_q = np.array([q for point in extra for _, q, _ in point])
                return (np.vstack([route_S, extra_S]), np.vstack([route_q, extra_q]), (lo - grow_lo, hi + grow_hi),
                        "")
            shrunk = False
            for p in unheld:
                for i in range(3):
                    for side, face in ((0, lo[i] - grow_lo[i]), (1, hi[i] + grow_hi[i])):
                        grown = grow_lo[i] if side == 0 else grow_hi[i]
                        if grown > 0 and abs(p[i] - face) < 1e-9 and level[side, i] < len(levels) - 1:
                            level[side, i] += 1
                            shrunk = True
            if not shrunk:
                break
    return route_S, route_q, (lo, hi), (
        f"{len(unheld)} of the region's grid points around the routes have postures (tilted by up to "
        f"{max_tilt} rad, the yaw within [{band[0]:.2f}, {band[1]:.2f}] rad) beyond the start posture's IK "
        f"branch (out of reach, at a joint limit, or the flange Jacobian's smallest singular value below "
        f"{SINGULAR_VALUE_MIN}): no region around the routes is certified")


def attitude_excess(task) -> np.ndarray:
    """(3,) m: how far the object at the start's or the target's attitude
    reaches beyond its level half size along each world axis. The filter
    keeps the whole object within the region plus the level half size (so
    its centre within the region at any attitude); a yawed or tilted object
    at rest at an end of the way needs the region this much beyond it."""
    half = np.asarray(task.half_size, float)
    excess = np.zeros(3)
    for S in (task.start, task.target):
        excess = np.maximum(excess, np.abs(rotation_matrix_WB(np.asarray(S[3:6], float))) @ half - half)
    return excess


def _box(states) -> tuple:
    return states[:, 0:3].min(axis=0), states[:, 0:3].max(axis=0)


def _region_point(ik: BranchIK, seeds: list, p, attitudes) -> list:
    """[(S, q, held)] at the region's point p, at each attitude: continued
    from the nearest level posture held so far (a route's state or a region
    point; p's own is added to ``seeds``) to p level, then to the attitude."""
    positions = np.array([S[0:3] for S, _ in seeds])
    S_near, q_near = seeds[int(np.argmin(np.sum((positions - p) ** 2, axis=1)))]
    level = S_near.copy()
    level[0:3] = p
    level[3:6] = attitudes[0]
    q_level, ok = ik.along(q_near, S_near, level)
    if ok:
        seeds.append((level, q_level))
    out = []
    for rpy in attitudes:
        S = level.copy()
        S[3:6] = rpy
        q, held = ik.along(q_level, level, S) if ok else (q_level, False)
        out.append((S, q, held))
    return out


@dc.dataclass(frozen=True)
class CertificationSettings:
    """What, beside the task, decides what the UR5e certifies (the dynamic
    arm's: ``robot.arm``)."""

    brake_ratio: float  # the filter's net box is (brake_ratio - 1) lam U^h
    max_tilt: float  # rad: the filter's tilt bound
    yaw_allowance: float  # rad: its yaw band beyond the start's and the target's yaws
    speeds: tuple  # (6,) the filter's speed box (speed_box): m/s per world axis, rad/s per body axis


def certify(task, settings: CertificationSettings) -> Capability:
    """The UR5e's least certified scale over :func:`certification_postures`;
    :class:`CapabilityCache` keeps it."""
    brake_ratio, speeds = settings.brake_ratio, np.asarray(settings.speeds, float)
    band = yaw_band(task, settings.yaw_allowance)
    states, postures, region, reason = certification_postures(task, settings.max_tilt, band)
    model, _, body = make_arm_plant(task.mount, task.params, 0.0)
    context = model.CreateDefaultContext()
    _, human_share = weight_shares(task.mount.grasp_offset_O, task.human_grasp_O)
    best, at_start = (np.inf, -1, np.zeros(3)), None
    for S, q in zip(states, postures):
        m = torque_map(model, context, body, q, S, task.params.mass, task.params.inertia_diagonal,
                       task.human_grasp_O, human_share, speeds)
        lam = certified_scale(m, task.u_r_max, task.u_h_max, brake_ratio)
        at_start = lam if at_start is None else at_start
        if lam < best[0]:
            best = (lam, binding_joint(m, task.u_h_max, brake_ratio), S[0:3].copy())
    return Capability(scale=float(best[0]), joint=best[1], where=best[2], poses=len(states), region=region,
                      reason=reason, yaw_band=band, at_start=float(at_start))


def _encoded(c: Capability) -> dict:
    """A capability as JSON (floats exactly: JSON keeps their repr), every
    field of it: the filter made from it reads the region and the yaw band."""
    return {"scale": float(c.scale), "joint": int(c.joint), "where": [float(v) for v in c.where], "poses": int(c.poses),
            "region": [[float(v) for v in bound] for bound in c.region], "reason": str(c.reason),
            "yaw_band": None if c.yaw_band is None else [float(v) for v in c.yaw_band],
            "at_start": None if c.at_start is None else float(c.at_start)}


def _decoded(d: dict) -> Capability:
    lower, upper = (np.array(bound, float) for bound in d["region"])
    if np.shape(d["where"]) != (3,) or lower.shape != (3,) or upper.shape != (3,):
        raise ValueError("not a capability")
    band = d["yaw_band"]
    if band is not None and np.shape(band) != (2,):
        raise ValueError("not a capability")
    return Capability(scale=float(d["scale"]), joint=int(d["joint"]), where=np.array(d["where"], float),
                      poses=int(d["poses"]), region=(lower, upper), reason=str(d["reason"]),
                      yaw_band=None if band is None else (float(band[0]), float(band[1])),
                      at_start=None if d["at_start"] is None else float(d["at_start"]))


class CapabilityCache:
    """What the UR5e certified (:func:`certify`), kept by the content that
    decides it (:meth:`key`): one per process (the builder's and the
    guarantee's, ``diagrams/settings.py``), in memory and, given a ``store``
    (a ``cotransport.cache.DiskStore``), on disk for other processes."""

    def __init__(self, store=None):
        self.store = store
        self._found: dict[str, Capability] = {}

    @staticmethod
    def key(task, settings: CertificationSettings) -> str:
        """A digest of what decides the capability: the start, the target,
        the object, the wrench boxes, the mount and the grasps, every
        obstacle, the workspace, and the settings (the brake ratio, the tilt,
        the yaw band's allowance, the speed box)."""
        o = task.obstacles
        return content_digest(task.start, task.target, task.half_size, task.u_r_max, task.u_h_max, task.params,
                              task.mount, task.human_grasp_O,
                              [(b.name, b.kind, b.known_by, b.center, b.half_size, b.point, b.normal) for b in o.all],
                              o.workspace_lower, o.workspace_upper, settings)

    def certified(self, task, settings: CertificationSettings) -> Capability:
        key = self.key(task, settings)
        if key not in self._found:
            if self.store is None:
                self._found[key] = certify(task, settings)
            else:
                self._found[key] = self.store.fetch(key, lambda: _encoded(certify(task, settings)), _decoded)
        return self._found[key]

    def forget(self) -> None:
        """Drop what this process holds in memory (a store keeps its files)."""
        self._found.clear()
        if self.store is not None:
            self.store.forget()

    def __len__(self) -> int:
        return len(self._found)


class Ur5eCapability:
    """What the UR5e's joints can brake in a task (a ``JointCapability``):
    along the way (:func:`certify`, through ``cache``) and at given postures."""

    def __init__(self, task, settings: CertificationSettings, cache: CapabilityCache):
        self.task, self.settings, self._cache = task, settings, cache
        self.brake_ratio = settings.brake_ratio

    def along_the_way(self) -> Capability:
        return self._cache.certified(self.task, self.settings)

    def at_postures(self, q: np.ndarray, S: np.ndarray) -> float:
        """The least certified scale over the postures (q (n, 6), S (n, 12);
        rows with a NaN are skipped; of the postures in one cell of 1 cm and
        0.02 rad per joint, the first); inf for none."""
        task = self.task
        model, _, body = make_arm_plant(task.mount, task.params, 0.0)
        context = model.CreateDefaultContext()
        _, human_share = weight_shares(task.mount.grasp_offset_O, task.human_grasp_O)
        least, taken = np.inf, set()
        for qk, Sk in zip(q, S):
            if not (np.all(np.isfinite(qk)) and np.all(np.isfinite(Sk))):
                continue
            cell = tuple(np.round(Sk[0:3] / 0.01).astype(int)) + tuple(np.round(qk / 0.02).astype(int))
            if cell in taken:
                continue
            taken.add(cell)
            m = torque_map(model, context, body, qk, Sk, task.params.mass, task.params.inertia_diagonal,
                           task.human_grasp_O, human_share, self.settings.speeds)
            least = min(least, certified_scale(m, task.u_r_max, task.u_h_max, self.brake_ratio))
        return float(least)
