"""The numpy reference of the certified safety filter's compiled kernel
(systems/safety/kernels.py): the same arithmetic written with arrays, for
tests only (tests/test_certificate.py compares the two)."""

from __future__ import annotations

import dataclasses as dc
import math

import numpy as np

from cotransport.systems.safety.certificate import Axes, Certificate, Geometry
from cotransport.systems.safety.corridor import barriers, max_approach_acceleration
from cotransport.systems.model.rotations import rotation_matrix_WB
from cotransport.systems.safety.certificate_kernels import ROW_BUFFER, SPEED_BUFFER
from cotransport.systems.safety.kernels import FREE_ROOM_M as _FREE_ROOM_M, WIDTH_PAD as _WIDTH_PAD

_LOOKAHEAD_S = 0.3
_TOLERANCE = 1e-9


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

def tilt_reach(R_ref, phi_lower, phi_upper) -> float:
    """The largest tilt of the body z axis from the vertical over the corridor's attitudes, rad."""
    corner = np.maximum(np.abs(phi_lower), np.abs(phi_upper))
    return float(np.arccos(np.clip(R_ref[2, 2], -1.0, 1.0)) + np.linalg.norm(corner))


def holds(axes: Axes, certificate: Certificate, position, rates, phi_max: float, max_tilt: float,
          tolerance: float = 1e-9) -> bool:
    """Whether the state is inside the certificate's corridors with both
    barriers >= 0, the rates within their bounds, every corridor wide enough,
    the attitude corridor within phi_max and the tilt bound (NaN: no)."""
    lower, upper = certificate.corridors()
    b_U, b_L = axes.brake
    h_U, h_L = barriers(upper - position, position - lower, rates, b_U, b_L)
    checks = [np.all(upper - lower >= axes.min_width * (1 - 1e-9) - tolerance),
              max(np.max(-certificate.phi_lower), np.max(certificate.phi_upper)) <= phi_max + tolerance,
              np.all(h_U >= -tolerance), np.all(h_L >= -tolerance), np.all(np.abs(rates) <= axes.speed + tolerance),
              tilt_reach(certificate.R_ref, certificate.phi_lower, certificate.phi_upper) <= max_tilt + tolerance]
    return bool(all(checks))


def action_box(axes: Axes, certificate: Certificate, position, rates) -> tuple:
    """(lo, hi) of the robot's acceleration per axis (6,): the rows ROW_BUFFER
    (speeds SPEED_BUFFER) inside their bounds, clamped into the robot's box;
    where they leave nothing, the faces' rows, and of two faces in conflict
    the one with the smaller barrier (a single point)."""
    lower, upper = certificate.corridors()
    G_U, G_L = upper - position, position - lower
    b_U, b_L = axes.brake
    upper_row = max_approach_acceleration(np.maximum(G_U - ROW_BUFFER, 0.0), rates, b_U, axes.time_step_s) - axes.delta
    lower_row = axes.delta - max_approach_acceleration(np.maximum(G_L - ROW_BUFFER, 0.0), -rates, b_L,
                                                       axes.time_step_s)
    speed_hi = (axes.speed - SPEED_BUFFER - rates) / axes.time_step_s - axes.delta
    speed_lo = (-axes.speed + SPEED_BUFFER - rates) / axes.time_step_s + axes.delta
    face_hi = np.clip(np.minimum(axes.hi, upper_row), axes.lo, axes.hi)
    face_lo = np.clip(np.maximum(axes.lo, lower_row), axes.lo, axes.hi)
    hi = np.clip(np.minimum(face_hi, speed_hi), axes.lo, axes.hi)
    lo = np.clip(np.maximum(face_lo, speed_lo), axes.lo, axes.hi)
    h_U, h_L = barriers(G_U, G_L, rates, b_U, b_L)
    point = np.where(h_L < h_U, face_lo, face_hi)
    faces_ok = face_lo <= face_hi
    lo_out = np.where(lo <= hi, lo, np.where(faces_ok, face_lo, point))
    hi_out = np.where(lo <= hi, hi, np.where(faces_ok, face_hi, point))
    return lo_out, hi_out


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
                      phi_max: float, max_tilt: float, previous_separations: np.ndarray | None = None
                      ) -> Certificate | None:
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
    if not max(np.max(-phi_lower), np.max(phi_upper)) <= phi_max:
        return None
    if not tilt_reach(R, phi_lower, phi_upper) <= max_tilt:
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
    if not np.all(slack >= 0):
        return None
    wanted_up = np.maximum(motion, 0.0) + _FREE_ROOM_M
    wanted_down = np.maximum(-motion, 0.0) + _FREE_ROOM_M
    # First the room the motion needs, then what is left.
    need_up, need_down = _extend(L, slack, np.maximum(motion, 0.0), np.maximum(-motion, 0.0))
    used = np.maximum(L, 0.0) @ need_up + np.maximum(-L, 0.0) @ need_down
    more_up, more_down = _extend(L, slack - used, wanted_up - need_up, wanted_down - need_down)
    return Certificate(lower=lower0 - need_down - more_down, upper=upper0 + need_up + more_up, R_ref=R.copy(),
                       phi_lower=phi_lower, phi_upper=phi_upper, separations=separations)


@dc.dataclass(frozen=True)
class Decision:
    wrench: np.ndarray
    status: np.ndarray
    certificate: Certificate | None


def _to_acceleration(settings, wrench) -> np.ndarray:
    return np.concatenate([wrench[0:3] / settings.mass + settings.gravity_W, wrench[3:6] / settings.inertia])


def _to_wrench(settings, a) -> np.ndarray:
    return np.concatenate([settings.mass * (a[0:3] - settings.gravity_W), settings.inertia * a[3:6]])


def _evaluate(settings, certificate: Certificate, S, R, a_nominal, check=True):
    """(action, cost, lo, hi, position, rates) under a certificate, or None
    if it is not free or does not hold the object (unless not ``check``)."""
    position, rates = axis_state(S, R, certificate.R_ref)
    if check and not holds(settings.axes, certificate, position, rates, settings.phi_max, settings.max_tilt,
                           _TOLERANCE):
        return None
    if check and not np.all(certificate_slacks(settings.geometry, certificate) >= -_TOLERANCE):
        return None
    lo, hi = action_box(settings.axes, certificate, position, rates)
    a = np.clip(a_nominal, lo, hi)
    scale = settings.axes.hi - settings.axes.lo
    return a, float(np.sum(((a - a_nominal) / scale) ** 2)), lo, hi, position, rates


def _physical_margin(settings, certificate: Certificate, position, rates) -> float:
    """The smallest gap left beyond the margin after the worst-case stop on
    every axis, over every constraint of the certificate, m."""
    axes = settings.axes
    b_U, b_L = axes.brake
    up = position[0:3] + np.maximum(rates[0:3], 0.0) ** 2 / (2 * b_U[0:3])
    down = position[0:3] - np.maximum(-rates[0:3], 0.0) ** 2 / (2 * b_L[0:3])
    reach = dc.replace(certificate, lower=down, upper=up)
    slacks = certificate_slacks(settings.geometry, reach)
    return float(np.min(slacks)) if len(slacks) else math.inf


def preventable(settings, S, R) -> bool:
    """False only with a proof that no robot within U^r could keep the object
    out of a known half-space against the worst constant push toward it:
    already through it; the human out-pushes the robot along the normal of
    an axis-aligned one; or even at the object's smallest half side (no
    attitude gives less extent) the full brake along the normal cannot stop
    in the gap."""
    g = settings.geometry
    L, bound = constraint_rows(dc.replace(g, margin=0.0), np.zeros((0, 3)))
    if not len(L):
        return True
    centre = L @ S[0:3]
    through = bound - centre - np.abs(L @ R) @ g.half_size < 0
    Fr, Fh = settings.u_r_max[0:3], settings.u_h_max[0:3]
    brake = (np.abs(L) @ (Fr - Fh) - settings.mass * (L @ settings.gravity_W)) / settings.mass
    aligned = np.any(np.abs(L) > 1.0 - 1e-12, axis=1)
    approach = L @ (R @ S[6:9])
    with np.errstate(divide="ignore", invalid="ignore"):
        late = (brake > 0) & (approach > 0) & (bound - centre - np.min(g.half_size)
                                               < approach ** 2 / (2 * np.where(brake > 0, brake, 1.0)))
    return not bool(np.any(through | ((brake <= 0) & aligned) | late))


def _fallback(settings, S, R, previous, a_nominal) -> np.ndarray:
    """Outside every certificate: the last one's rows (back toward its
    corridors at full), or a full brake of every axis against its motion."""
    if previous is not None:
        return _evaluate(settings, previous, S, R, a_nominal, check=False)[0]
    axes = settings.axes
    rates = np.concatenate([R @ S[6:9], S[9:12]])
    return np.where(rates > 0, axes.lo, np.where(rates < 0, axes.hi, 0.5 * (axes.lo + axes.hi)))


def decide(settings, S, nominal, previous: Certificate | None) -> Decision:
    """The filtered wrench for state S and the policy's wrench, and the
    certificate it keeps (see the module doc)."""
    nominal = np.where(np.isfinite(nominal), nominal, 0.0)
    nominal = np.clip(nominal, -settings.u_r_max, settings.u_r_max)
    R = rotation_matrix_WB(S[3:6])
    a_nominal = _to_acceleration(settings, nominal)
    motion = planned_motion(R @ S[6:9], a_nominal)
    certified_axes = bool(np.all(settings.axes.certified()))
    fresh = fresh_certificate(settings.axes, settings.geometry, S, R, motion, settings.phi_max, settings.max_tilt,
                              None if previous is None else previous.separations)
    best, chosen, is_fresh = None, None, False
    for candidate, kind in ((fresh, True), (previous, False)):
        if candidate is None or not certified_axes:
            continue
        result = _evaluate(settings, candidate, S, R, a_nominal)
        if result is not None and (best is None or result[1] < best[1] - 1e-12):
            best, chosen, is_fresh = result, candidate, kind
    if best is None:
        a = _fallback(settings, S, R, previous, a_nominal)
        wrench = np.clip(_to_wrench(settings, a), -settings.u_r_max, settings.u_r_max)
        change = np.abs(a - a_nominal)
        binding = float(np.argmax(change)) if np.any(change > 1e-9) else -1.0
        status = np.array([1.0, -math.inf, binding, 0.0, 0.0, float(np.linalg.norm(wrench[0:3] - nominal[0:3])),
                           float(preventable(settings, S, R)), 0.0])
        return Decision(wrench, status, previous)
    a, _, lo, hi, position, rates = best
    wrench = np.clip(_to_wrench(settings, a), -settings.u_r_max, settings.u_r_max)
    change = np.abs(a - a_nominal)
    speed_bound_hi = (settings.axes.speed - SPEED_BUFFER - rates) / settings.time_step_s - settings.axes.delta
    speed_bound_lo = (-settings.axes.speed + SPEED_BUFFER - rates) / settings.time_step_s + settings.axes.delta
    speed_capped = bool(np.any(((hi[0:3] == speed_bound_hi[0:3]) & (a_nominal[0:3] > hi[0:3]))
                               | ((lo[0:3] == speed_bound_lo[0:3]) & (a_nominal[0:3] < lo[0:3]))))
    status = np.array([float(np.any(change > 1e-9)), _physical_margin(settings, chosen, position, rates),
                       float(np.argmax(change)) if np.any(change > 1e-9) else -1.0, 1.0, float(speed_capped),
                       float(np.linalg.norm(wrench[0:3] - nominal[0:3])), 1.0, float(is_fresh)])
    return Decision(wrench, status, chosen)


def planned_motion(rates, nominal_acceleration, lookahead: float = _LOOKAHEAD_S) -> np.ndarray:
    """Where the policy's wrench would take the centre within the lookahead, m."""
    return rates[0:3] * lookahead + 0.5 * nominal_acceleration[0:3] * lookahead ** 2


def width_suffices(W, a_lo, a_hi, delta, T, speeds) -> bool:
    """The corridor's width test in numpy (certificate_kernels.width_suffices is its compiled form)."""
    b_U, b_L = -a_lo - delta, a_hi - delta
    for bu, bl in ((b_U, b_L), (b_L, b_U)):
        s = speeds[speeds ** 2 / (2 * bu) <= W]
        stop = s ** 2 / (2 * bu)
        fu = max_approach_acceleration(np.maximum(stop, 0.0), s, bu, T)
        fl = max_approach_acceleration(W - stop, -s, bl, T)
        if np.any(fu + fl < 2 * delta - 1e-9):
            return False
        fu = max_approach_acceleration(np.full_like(s, W), s, bu, T)
        fl = max_approach_acceleration(np.zeros_like(s), -s, bl, T)
        if np.any(fu + fl < 2 * delta - 1e-9):
            return False
    return True


def corridor_min_width(a_lo, a_hi, delta, T, c) -> float:
    """corridor.corridor_min_width by the numpy width test."""
    if not (-a_lo - delta > 0 and a_hi - delta > 0):
        return np.inf
    speeds = np.linspace(0.0, c if np.isfinite(c) else 10.0, 2001)
    low, high = 0.0, 1e-3
    while not width_suffices(high, a_lo, a_hi, delta, T, speeds):
        low, high = high, 2 * high
        if high > 1e3:
            return np.inf
    for _ in range(44):
        middle = 0.5 * (low + high)
        if width_suffices(middle, a_lo, a_hi, delta, T, speeds):
            high = middle
        else:
            low = middle
    return 1.02 * high
