"""Compiled pieces of a certificate (numba, ``cache=True``): the one-axis
interval of :mod:`cotransport.systems.safety.corridor`, the rotation's log and
its inverse right Jacobian (the Z-Y-X rotation itself is the model's,
:func:`cotransport.systems.model.rotation_matrix`), the constraint rows, the slacks of a box of
centres and attitudes, and whether a certificate holds the object
(``docs/safety.md``, Steps 1-3). :mod:`cotransport.systems.safety.kernels`
builds the period's decision on them; the array layout is described there.
"""

from __future__ import annotations

import math

import numba
import numpy as np

# A certificate may miss its checks by this much and still hold (rounding), m, rad, m/s.
TOLERANCE = 1e-9
# The rows keep the state this far inside its corridors, m and rad: riding a
# corridor's boundary against a worst-case push, rounding drifts the state by
# about 1e-10 a period; this buffer keeps that drift from ever reaching TOLERANCE.
ROW_BUFFER = 1e-6
# The rows keep the speeds this far inside their bounds, m/s and rad/s: the
# simulator integrates the velocity in the body frame, so the world velocity
# of a turning object drifts by up to ~4e-9 m/s a period.
SPEED_BUFFER = 1e-6


@numba.njit(cache=True)
def stop_distance(v, b):
    """The distance a speed v toward a face takes to stop at deceleration b
    (inf when b <= 0 and v > 0)."""
    if v <= 0.0:
        return 0.0
    return v * v / (2.0 * b) if b > 0.0 else np.inf


@numba.njit(cache=True)
def max_approach(G, s, b, T):
    """corridor.max_approach_acceleration for one face (scalars); -inf when
    the robot cannot out-brake the disturbance (b <= 0)."""
    if not b > 0.0:
        return -np.inf
    rest = G - 0.5 * s * T
    if rest >= 0.0:
        u = b * (-0.5 * T + math.sqrt(0.25 * T * T + 2.0 * rest / b))
        return (u - s) / T
    if G > 0.0:
        return -s * s / (2.0 * G)
    return -np.inf


@numba.njit(cache=True)
def axis_interval(G_U, G_L, v, lo, hi, delta, T, c):
    """corridor.corridor_interval for one axis, each row ROW_BUFFER (speeds:
    SPEED_BUFFER) inside its bound: (lower, upper, upper speed row, lower
    speed row). Every bound is clamped into the robot's box [lo, hi] (a face
    row of -inf means: away from that face at full). Where the rows leave
    nothing (rounding at a boundary, or a state outside the certified set)
    the faces' rows win over the speed rows, and of two faces in conflict the
    one with the smaller barrier."""
    b_U, b_L = -lo - delta, hi - delta
    upper = max_approach(max(G_U - ROW_BUFFER, 0.0), v, b_U, T) - delta
    lower = delta - max_approach(max(G_L - ROW_BUFFER, 0.0), -v, b_L, T)
    speed_hi = (c - SPEED_BUFFER - v) / T - delta
    speed_lo = (-c + SPEED_BUFFER - v) / T + delta
    face_hi = min(max(min(hi, upper), lo), hi)
    face_lo = max(min(max(lo, lower), hi), lo)
    a_hi = min(max(min(face_hi, speed_hi), lo), hi)
    a_lo = max(min(max(face_lo, speed_lo), hi), lo)
    if a_lo <= a_hi:
        return a_lo, a_hi, speed_hi, speed_lo
    if face_lo <= face_hi:
        return face_lo, face_hi, speed_hi, speed_lo
    h_U = G_U - stop_distance(v, b_U)
    h_L = G_L - stop_distance(-v, b_L)
    a = face_lo if h_L < h_U else face_hi
    return a, a, speed_hi, speed_lo


@numba.njit(cache=True)
def log_so3(R):
    cos_angle = min(1.0, max(-1.0, 0.5 * (R[0, 0] + R[1, 1] + R[2, 2] - 1.0)))
    angle = math.acos(cos_angle)
    phi = np.empty(3)
    phi[0] = 0.5 * (R[2, 1] - R[1, 2])
    phi[1] = 0.5 * (R[0, 2] - R[2, 0])
    phi[2] = 0.5 * (R[1, 0] - R[0, 1])
    if angle >= 1e-6:
        phi *= angle / math.sin(angle)
    return phi


@numba.njit(cache=True)
def inverse_right_jacobian(phi):
    theta = math.sqrt(phi[0] ** 2 + phi[1] ** 2 + phi[2] ** 2)
    K = np.zeros((3, 3))
    K[0, 1], K[0, 2] = -phi[2], phi[1]
    K[1, 0], K[1, 2] = phi[2], -phi[0]
    K[2, 0], K[2, 1] = -phi[1], phi[0]
    if theta < 1e-4:
        c = 1.0 / 12.0
    else:
        c = 1.0 / theta ** 2 - (1.0 + math.cos(theta)) / (2.0 * theta * math.sin(theta))
    return np.eye(3) + 0.5 * K + c * (K @ K)


@numba.njit(cache=True)
def axis_state(S, R, R_ref):
    """(position (6,), rates (6,)): centre and rotation vector about R_ref, and their rates."""
    phi = log_so3(R_ref.T @ R)
    position = np.empty(6)
    rates = np.empty(6)
    position[0:3] = S[0:3]
    position[3:6] = phi
    rates[0:3] = R @ S[6:9]
    rates[3:6] = inverse_right_jacobian(phi) @ S[9:12]
    return position, rates


@numba.njit(cache=True)
def constraint_rows(ws_lower, ws_upper, guard_workspace, wall_points, wall_normals, box_centres, box_halves,
                    separations, margin):
    """Every constraint as a row L·x <= bound: workspace faces, walls, boxes along their separations."""
    n = (6 if guard_workspace else 0) + wall_normals.shape[0] + separations.shape[0]
    L = np.zeros((n, 3))
    bound = np.zeros(n)
    r = 0
    if guard_workspace:
        for i in range(3):
            L[r, i] = 1.0
            bound[r] = ws_upper[i] - margin
            L[r + 1, i] = -1.0
            bound[r + 1] = -ws_lower[i] - margin
            r += 2
    for w in range(wall_normals.shape[0]):
        L[r] = wall_normals[w]
        bound[r] = wall_normals[w] @ wall_points[w] - margin
        r += 1
    for b in range(separations.shape[0]):
        L[r] = separations[b]
        bound[r] = separations[b] @ box_centres[b] - np.abs(separations[b]) @ box_halves[b] - margin
        r += 1
    return L, bound


@numba.njit(cache=True)
def slacks(L, bound, box, R_ref, phi, half, radii):
    """Per row, the bound less the support of the certificate's region."""
    allowance = 0.0
    for j in range(3):
        allowance += radii[j] * max(abs(phi[0, j]), abs(phi[1, j]))
    out = np.empty(L.shape[0])
    for c in range(L.shape[0]):
        support = 0.0
        for i in range(3):
            support += L[c, i] * (box[1, i] if L[c, i] > 0 else box[0, i])
        extent = 0.0
        for j in range(3):
            extent += half[j] * abs(L[c, 0] * R_ref[0, j] + L[c, 1] * R_ref[1, j] + L[c, 2] * R_ref[2, j])
        out[c] = bound[c] - support - extent - allowance
    return out


@numba.njit(cache=True)
def tilt_reach(R_ref, phi):
    """The largest tilt of the body z axis from the vertical over the
    attitudes of the corridor: tilt(R_ref) + |phi| at the corridor's corner, rad."""
    corner = 0.0
    for j in range(3):
        corner += max(abs(phi[0, j]), abs(phi[1, j])) ** 2
    return math.acos(min(1.0, max(-1.0, R_ref[2, 2]))) + math.sqrt(corner)


@numba.njit(cache=True)
def yaw_within(R_ref, phi, max_tilt, yaw_centre, yaw_half):
    """Whether every attitude of the corridor has its Z-Y-X yaw within
    ``yaw_half`` of ``yaw_centre`` (inf: any yaw): the reference's yaw and
    |phi| at the corridor's corner over cos(max_tilt) (along R_ref Exp(t phi)
    the yaw's rate is at most |phi| / cos(pitch), and |pitch| <= the tilt <=
    max_tilt there; docs/safety.md)."""
    if not yaw_half < np.inf:
        return True
    offset = math.atan2(R_ref[1, 0], R_ref[0, 0]) - yaw_centre
    offset = (offset + math.pi) % (2.0 * math.pi) - math.pi
    corner = 0.0
    for j in range(3):
        corner += max(abs(phi[0, j]), abs(phi[1, j])) ** 2
    return abs(offset) + math.sqrt(corner) / math.cos(max_tilt) <= yaw_half


@numba.njit(cache=True)
def holds(box, phi, R_ref, position, rates, lo, hi, delta, speed, min_width, phi_max, max_tilt, yaw_centre,
          yaw_half):
    """Whether the state is in the certificate's corridors with both barriers
    >= 0, within the rate bounds, the corridors wide enough, the attitude
    corridor within phi_max, the tilt bound and the yaw band (NaN anywhere: no)."""
    for i in range(6):
        low = box[0, i] if i < 3 else phi[0, i - 3]
        high = box[1, i] if i < 3 else phi[1, i - 3]
        if not high - low >= min_width[i] * (1.0 - 1e-9) - TOLERANCE:
            return False
        if not abs(rates[i]) <= speed[i] + TOLERANCE:
            return False
        v = rates[i]
        b_U, b_L = -lo[i] - delta[i], hi[i] - delta[i]
        if not (b_U > 0.0 and b_L > 0.0):
            return False
        h_U = high - position[i] - stop_distance(v, b_U)
        h_L = position[i] - low - stop_distance(-v, b_L)
        if not (h_U >= -TOLERANCE and h_L >= -TOLERANCE):
            return False
    for j in range(3):
        if not max(abs(phi[0, j]), abs(phi[1, j])) <= phi_max + TOLERANCE:
            return False
    return tilt_reach(R_ref, phi) <= max_tilt + TOLERANCE and yaw_within(R_ref, phi, max_tilt, yaw_centre,
                                                                         yaw_half + TOLERANCE)


@numba.njit(cache=True)
def width_suffices(W, a_lo, a_hi, delta, T, speeds):
    """corridor's test of a corridor W wide (the extreme gap splits at each
    speed of the grid, approaching either face), compiled: whether every
    state with both barriers >= 0 has a non-empty interval."""
    b_U, b_L = -a_lo - delta, a_hi - delta
    for side in range(2):
        bu, bl = (b_U, b_L) if side == 0 else (b_L, b_U)
        for s in speeds:
            stop = s * s / (2 * bu)
            if not stop <= W:
                continue
            if max_approach(max(stop, 0.0), s, bu, T) + max_approach(W - stop, -s, bl, T) < 2 * delta - 1e-9:
                return False
            if max_approach(W, s, bu, T) + max_approach(0.0, -s, bl, T) < 2 * delta - 1e-9:
                return False
    return True


@numba.njit(cache=True)
def min_width_bracket(a_lo, a_hi, delta, T, speeds):
    """The bisection of corridor.corridor_min_width (before its safety
    factor): the narrowest W on the speeds' grid, inf above 1 km."""
    low, high = 0.0, 1e-3
    while not width_suffices(high, a_lo, a_hi, delta, T, speeds):
        low, high = high, 2 * high
        if high > 1e3:
            return np.inf
    for _ in range(44):  # to 1e-13 of the bracket
        middle = 0.5 * (low + high)
        if width_suffices(middle, a_lo, a_hi, delta, T, speeds):
            high = middle
        else:
            low = middle
    return high
