"""The safety layer's certificate: a region the object provably never leaves,
and that is free of everything the robot knows.

A :class:`Certificate` is a box Π of positions of the object's centre (world
axes, m) and a corridor Φ of attitudes about a reference R_ref (the body-axis
rotation vector φ = Log(R_ref' R), rad). It is *free* when the object, with
its centre anywhere in Π and any attitude in Φ, keeps ``margin`` from every
robot-known box and wall and stays inside the workspace (checked on one
separating direction per box, :func:`certificate_slacks`). It *holds* the
object when, on each of the six axes, the state is inside the corridor with
both barriers >= 0 (:mod:`cotransport.systems.corridor`) and the corridor is
at least the minimum width wide. A free certificate that holds the object
keeps holding it for ever against any human wrench in U^h if the robot
applies, every period, an action inside the axes' intervals
(:func:`action_box`); ``docs/safety.md`` states the assumptions and the proof.

The filter (:mod:`cotransport.systems.safety`) keeps the certificate of the
last period and builds a fresh one around the object's reach each period
(:func:`fresh_certificate`); of those that are free and hold the object it
enforces the one that changes the policy's wrench least.
"""

from __future__ import annotations

import dataclasses as dc
import math

import numpy as np

from cotransport.systems.corridor import barriers, corridor_interval, corridor_min_width, min_speed_bound

# The fresh certificate is padded to this factor of the minimum corridor width.
_WIDTH_PAD = 1.05
# How far ahead of the object the fresh certificate tries to leave room for
# the policy's motion, s (a few planner periods).
_LOOKAHEAD_S = 0.3
# Room a fresh certificate takes beyond the policy's motion where nothing
# bounds it, m: any value works; larger only makes the box loose.
_FREE_ROOM_M = 0.5


@dc.dataclass(frozen=True)
class Axes:
    """The six one-axis problems (three world axes of the centre, three body
    axes of the attitude), in acceleration units: x'' = a + d, a in [lo, hi],
    |d| <= delta, |x'| <= speed, corridors at least ``min_width`` wide."""

    lo: np.ndarray  # (6,) m/s², rad/s²
    hi: np.ndarray  # (6,)
    delta: np.ndarray  # (6,)
    speed: np.ndarray  # (6,) m/s, rad/s
    min_width: np.ndarray  # (6,) m, rad
    time_step: float

    @property
    def brake(self) -> tuple:
        """(b_U, b_L): the braking deceleration toward each face, (6,) each."""
        return -self.lo - self.delta, self.hi - self.delta

    def certified(self) -> np.ndarray:
        """Per axis, whether the robot out-brakes the disturbance both ways."""
        b_U, b_L = self.brake
        return (b_U > 0) & (b_L > 0) & np.isfinite(self.min_width)


@dc.dataclass(frozen=True)
class Geometry:
    """What is to be kept out of, W frame: robot-known boxes (centres,
    half-sizes), walls (points, unit normals into the wall), the workspace
    (None: not guarded), the margin, and the object's half-size and the
    distance of its corners from each body axis (rotation allowance)."""

    box_centres: np.ndarray  # (k, 3)
    box_halves: np.ndarray  # (k, 3)
    wall_points: np.ndarray  # (w, 3)
    wall_normals: np.ndarray  # (w, 3)
    workspace_lower: np.ndarray | None
    workspace_upper: np.ndarray | None
    margin: float
    half_size: np.ndarray  # (3,)

    @property
    def corner_radii(self) -> np.ndarray:
        """r_j: the largest distance of the object's points from body axis j, m."""
        a = self.half_size
        return np.sqrt(np.array([a[1] ** 2 + a[2] ** 2, a[0] ** 2 + a[2] ** 2, a[0] ** 2 + a[1] ** 2]))


@dc.dataclass(frozen=True)
class Certificate:
    lower: np.ndarray  # (3,) Π, the centre's corridor, W, m
    upper: np.ndarray
    R_ref: np.ndarray  # (3, 3) the reference attitude R_WB
    phi_lower: np.ndarray  # (3,) Φ, the rotation vector's corridor about R_ref, body axes, rad
    phi_upper: np.ndarray
    separations: np.ndarray  # (k, 3): per box, the unit direction (W) from the object toward it

    def corridors(self) -> tuple:
        """(lower, upper) of all six axes: the centre's, then the attitude's."""
        return (np.concatenate([self.lower, self.phi_lower]), np.concatenate([self.upper, self.phi_upper]))


# ----------------------------------------------------------------------------
# The axes: what the robot can do and what the human can, per axis
# ----------------------------------------------------------------------------

def rotation_disturbance(torque_r, torque_h, inertia, angular_speed, phi_max) -> np.ndarray:
    """The bound on everything but the robot's own torque in the attitude
    corridor's acceleration, rad/s² per body axis (docs/safety.md): the
    human's torque, the gyroscopic term and the coupling of the rotation
    vector's kinematics, for |phi_j| <= phi_max and |w_j| <= angular_speed."""
    J = np.asarray(inertia, float)
    w = np.asarray(angular_speed, float)
    others = ((1, 2), (0, 2), (0, 1))
    gyro = np.array([abs(J[k] - J[l]) * w[k] * w[l] / J[j] for j, (k, l) in enumerate(others)])
    wdot = (np.asarray(torque_r, float) + np.asarray(torque_h, float)) / J + gyro
    theta = math.sqrt(3.0) * phi_max
    first = np.array([0.5 * phi_max * (wdot[k] + wdot[l]) for k, l in others])
    second = theta ** 2 / 12.0 * float(np.linalg.norm(wdot)) * 1.1
    rate = np.array([0.5 * (w[k] * w[l] + w[l] * w[k]) for k, l in others]) * (1.0 + phi_max)
    rate_second = theta / 6.0 * float(np.linalg.norm(w)) ** 2 * 1.1
    return np.asarray(torque_h, float) / J + gyro + first + second + rate + rate_second


def make_axes(mass, inertia, gravity_W, u_r_max, u_h_max, time_step, max_speed, max_angular_speed,
              phi_max) -> Axes:
    """The six axes of a free object under U^r and U^h (box wrench sets:
    forces on world axes, torques on body axes), the translational speed
    held at ``max_speed`` (each axis at max_speed / sqrt(3)) and the
    attitude corridor's rate at ``max_angular_speed`` per body axis."""
    J = np.asarray(inertia, float)
    g = np.asarray(gravity_W, float)
    Fr, Fh = np.asarray(u_r_max[0:3], float), np.asarray(u_h_max[0:3], float)
    Tr, Th = np.asarray(u_r_max[3:6], float), np.asarray(u_h_max[3:6], float)
    rate = np.full(3, float(max_angular_speed))
    # The rate bound enters the disturbance bound (gyroscopic and coupling terms).
    delta_rot = rotation_disturbance(Tr, Th, J, rate * (1.0 + phi_max), phi_max)
    lo = np.concatenate([-Fr / mass + g, -Tr / J])
    hi = np.concatenate([Fr / mass + g, Tr / J])
    delta = np.concatenate([Fh / mass, delta_rot])
    speed = np.concatenate([np.full(3, max_speed / math.sqrt(3.0)), rate])
    widths = np.array([corridor_min_width(lo[i], hi[i], delta[i], time_step, speed[i]) for i in range(6)])
    return Axes(lo, hi, delta, speed, widths, float(time_step))


def speed_requirement(axes: Axes) -> np.ndarray:
    """Per axis, the smallest speed bound the rows can keep (corridor.min_speed_bound)."""
    return np.array([min_speed_bound(axes.lo[i], axes.hi[i], axes.delta[i], axes.time_step) for i in range(6)])


# ----------------------------------------------------------------------------
# The state in the certificate's coordinates
# ----------------------------------------------------------------------------

def log_so3(R: np.ndarray) -> np.ndarray:
    """The rotation vector of R (|phi| < pi)."""
    cos_angle = min(1.0, max(-1.0, 0.5 * (np.trace(R) - 1.0)))
    angle = math.acos(cos_angle)
    axial = 0.5 * np.array([R[2, 1] - R[1, 2], R[0, 2] - R[2, 0], R[1, 0] - R[0, 1]])
    if angle < 1e-6:
        return axial
    return axial * (angle / math.sin(angle))


def inverse_right_jacobian(phi: np.ndarray) -> np.ndarray:
    """J_r(phi)^-1, with phi' = J_r^-1 w for R = R_ref Exp(phi), w in the body."""
    theta = float(np.linalg.norm(phi))
    K = np.array([[0.0, -phi[2], phi[1]], [phi[2], 0.0, -phi[0]], [-phi[1], phi[0], 0.0]])
    if theta < 1e-4:
        return np.eye(3) + 0.5 * K + K @ K / 12.0
    c = 1.0 / theta ** 2 - (1.0 + math.cos(theta)) / (2.0 * theta * math.sin(theta))
    return np.eye(3) + 0.5 * K + c * (K @ K)


def axis_state(S: np.ndarray, R: np.ndarray, R_ref: np.ndarray) -> tuple:
    """(x (6,), x' (6,)): the centre (W) and the rotation vector about R_ref,
    and their rates, at state S with attitude R."""
    phi = log_so3(R_ref.T @ R)
    position = np.concatenate([S[0:3], phi])
    rates = np.concatenate([R @ S[6:9], inverse_right_jacobian(phi) @ S[9:12]])
    return position, rates


# ----------------------------------------------------------------------------
# Free: the certificate's region against the geometry
# ----------------------------------------------------------------------------

def _support_box(directions: np.ndarray, lower: np.ndarray, upper: np.ndarray) -> np.ndarray:
    """max over c in [lower, upper] of L·c, for each row L."""
    return np.sum(np.where(directions > 0, directions * upper, directions * lower), axis=1)


def _object_extent(directions: np.ndarray, R: np.ndarray, half: np.ndarray) -> np.ndarray:
    """The object's half-extent along each row L at attitude R."""
    return np.abs(directions @ R) @ half


def rotation_allowance(geometry: Geometry, phi_lower, phi_upper) -> float:
    """How far any point of the object moves for an attitude in Φ, m."""
    return float(geometry.corner_radii @ np.maximum(np.abs(phi_lower), np.abs(phi_upper)))


def constraint_rows(geometry: Geometry, separations: np.ndarray) -> tuple:
    """Every constraint as a row L·x_occupied <= bound (directions (m, 3)
    unit, W; bounds (m,)): the workspace's faces, the walls, and each box
    along its separating direction."""
    rows, bounds = [], []
    if geometry.workspace_lower is not None:
        eye = np.eye(3)
        rows += [eye, -eye]
        bounds += [geometry.workspace_upper, -geometry.workspace_lower]
    if len(geometry.wall_normals):
        rows.append(geometry.wall_normals)
        bounds.append(np.einsum("ij,ij->i", geometry.wall_normals, geometry.wall_points))
    if len(separations):
        rows.append(separations)
        bounds.append(np.einsum("ij,ij->i", separations, geometry.box_centres)
                      - np.sum(np.abs(separations) * geometry.box_halves, axis=1))
    if not rows:
        return np.zeros((0, 3)), np.zeros(0)
    return np.vstack(rows), np.concatenate(bounds) - geometry.margin


def certificate_slacks(geometry: Geometry, certificate: Certificate) -> np.ndarray:
    """Per constraint, how far inside its bound the certificate's region
    stays, m (>= 0: free)."""
    L, bound = constraint_rows(geometry, certificate.separations)
    allowance = rotation_allowance(geometry, certificate.phi_lower, certificate.phi_upper)
    occupied = (_support_box(L, certificate.lower, certificate.upper)
                + _object_extent(L, certificate.R_ref, geometry.half_size) + allowance)
    return bound - occupied


# ----------------------------------------------------------------------------
# Hold: the state inside the certificate, and the robot's action box
# ----------------------------------------------------------------------------

def holds(axes: Axes, certificate: Certificate, position, rates, phi_max: float, tolerance: float = 1e-9) -> bool:
    """Whether the state is inside the certificate's corridors with both
    barriers >= 0, the rates within their bounds, every corridor wide enough
    and the attitude corridor within phi_max (the disturbance bound's domain)."""
    lower, upper = certificate.corridors()
    b_U, b_L = axes.brake
    h_U, h_L = barriers(upper - position, position - lower, rates, b_U, b_L)
    wide = np.all(upper - lower >= axes.min_width * (1 - 1e-9) - tolerance)
    wide = wide and max(np.max(-certificate.phi_lower), np.max(certificate.phi_upper)) <= phi_max + tolerance
    return bool(wide and np.all(h_U >= -tolerance) and np.all(h_L >= -tolerance)
                and np.all(np.abs(rates) <= axes.speed + tolerance))


def action_box(axes: Axes, certificate: Certificate, position, rates) -> tuple:
    """(lo, hi) of the robot's acceleration per axis (6,) that keeps the
    certificate for one period against any disturbance (empty where lo > hi)."""
    lower, upper = certificate.corridors()
    return corridor_interval(upper - position, position - lower, rates, axes.lo, axes.hi, axes.delta,
                             axes.time_step, axes.speed)


# ----------------------------------------------------------------------------
# A fresh certificate around the object's reach
# ----------------------------------------------------------------------------

def _reach(axes: Axes, position, rates) -> tuple:
    """The per-axis interval the object reaches under a full brake against
    the worst disturbance, padded to the minimum width: for all six axes
    (position and rates (3,) are broadcast onto both halves)."""
    position, rates = np.tile(position, 2), np.tile(rates, 2)
    b_U, b_L = axes.brake
    up = position + np.maximum(rates, 0.0) ** 2 / (2.0 * b_U)
    down = position - np.maximum(-rates, 0.0) ** 2 / (2.0 * b_L)
    pad = np.maximum(0.0, 0.5 * (_WIDTH_PAD * axes.min_width - (up - down)))
    return down - pad, up + pad


def _separating_candidates(geometry: Geometry, R: np.ndarray) -> np.ndarray:
    """The 15 separating axes of the object at R against axis-aligned boxes
    (world axes, body axes, their cross products), unit, (15, 3)."""
    body = R.T
    crosses = np.cross(body[:, None, :], np.eye(3)[None, :, :]).reshape(9, 3)
    axes = np.vstack([np.eye(3), body, crosses])
    norms = np.linalg.norm(axes, axis=1)
    keep = norms > 1e-6
    return axes[keep] / norms[keep, None]


def _extend(L, slack, wanted_up, wanted_down) -> tuple:
    """Extensions e_up, e_down >= 0 (3,) of a box, at most the wanted ones,
    such that for every row L_c the added support L_c⁺·e_up + L_c⁻·e_down
    stays within its slack (proportional reduction, row by row)."""
    up, down = wanted_up.copy(), wanted_down.copy()
    positive, negative = np.maximum(L, 0.0), np.maximum(-L, 0.0)
    for c in np.argsort(slack):  # the tightest rows first
        used = positive[c] @ up + negative[c] @ down
        if used > slack[c]:
            scale = max(0.0, slack[c]) / used
            involved_up, involved_down = positive[c] > 0, negative[c] > 0
            up[involved_up] *= scale
            down[involved_down] *= scale
    return up, down


def fresh_certificate(axes: Axes, geometry: Geometry, S: np.ndarray, R: np.ndarray, motion: np.ndarray,
                      phi_max: float, previous_separations: np.ndarray | None = None) -> Certificate | None:
    """A certificate around the object's reach at state S (attitude R), with
    room for ``motion`` (m, W: where the policy takes the centre soon), or
    None if none is free. Its reference attitude is R (phi = 0, phi' = w).
    Per box the separating direction is, of the 15 axes with room for the
    reach, the one that leaves the most room for the motion (ties: the
    previous one)."""
    lower0, upper0 = _reach(axes, S[0:3], R @ S[6:9])
    phi_lower, phi_upper = _reach(axes, np.zeros(3), S[9:12])
    lower0, upper0 = lower0[0:3], upper0[0:3]
    phi_lower, phi_upper = phi_lower[3:6], phi_upper[3:6]
    if max(np.max(-phi_lower), np.max(phi_upper)) > phi_max:
        return None
    allowance = rotation_allowance(geometry, phi_lower, phi_upper)
    half = geometry.half_size
    k = len(geometry.box_centres)
    separations = np.zeros((k, 3))
    if k:
        candidates = _separating_candidates(geometry, R)
        extent = _object_extent(candidates, R, half)
        ahead_lower = np.minimum(lower0, lower0 + motion)
        ahead_upper = np.maximum(upper0, upper0 + motion)
        for b in range(k):
            centre, box_half = geometry.box_centres[b], geometry.box_halves[b]
            sign = np.where(candidates @ (centre - 0.5 * (lower0 + upper0)) >= 0, 1.0, -1.0)
            L = candidates * sign[:, None]
            bound = L @ centre - np.abs(L) @ box_half - geometry.margin
            room_now = bound - (_support_box(L, lower0, upper0) + extent + allowance)
            room_ahead = bound - (_support_box(L, ahead_lower, ahead_upper) + extent + allowance)
            valid = room_now >= 0
            if not np.any(valid):
                return None
            score = np.where(valid, np.minimum(room_ahead, 0.0) * 1e3 + np.minimum(room_ahead, 0.2), -np.inf)
            if previous_separations is not None:
                same = np.all(np.abs(L - previous_separations[b]) < 1e-9, axis=1)
                score = score + 1e-6 * same
            separations[b] = L[int(np.argmax(score))]
    L, bound = constraint_rows(geometry, separations)
    slack = bound - (_support_box(L, lower0, upper0) + _object_extent(L, R, half) + allowance)
    if np.any(slack < 0):
        return None
    wanted_up = np.maximum(motion, 0.0) + _FREE_ROOM_M
    wanted_down = np.maximum(-motion, 0.0) + _FREE_ROOM_M
    # First the room the motion needs, then what is left.
    need_up, need_down = _extend(L, slack, np.maximum(motion, 0.0), np.maximum(-motion, 0.0))
    used = np.maximum(L, 0.0) @ need_up + np.maximum(-L, 0.0) @ need_down
    more_up, more_down = _extend(L, slack - used, wanted_up - need_up, wanted_down - need_down)
    return Certificate(lower=lower0 - need_down - more_down, upper=upper0 + need_up + more_up, R_ref=R.copy(),
                       phi_lower=phi_lower, phi_upper=phi_upper, separations=separations)


def planned_motion(rates, nominal_acceleration, lookahead: float = _LOOKAHEAD_S) -> np.ndarray:
    """Where the policy's wrench would take the centre within the lookahead, m."""
    return rates[0:3] * lookahead + 0.5 * nominal_acceleration[0:3] * lookahead ** 2
