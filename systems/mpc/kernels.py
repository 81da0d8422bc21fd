"""Compiled kernels of the MPC's hot path (numba, ``cache=True``).

* :func:`rk4_with_jacobians`: the RK4 step f(S, u) of equation (3) and its
  exact Jacobians for the N stages at once, the same arithmetic as
  :func:`cotransport.systems.object_dynamics.discrete_step_with_jacobians`
  (the numpy reference, itself checked against AutoDiffXd), written per
  sample with explicit loops;
* :func:`condense`: the predicted states as affine functions of the inputs.

Tested against the numpy reference to 1e-12 (``tests/test_mpc.py``). The
first call compiles (a few seconds, cached on disk for later processes).
"""

from __future__ import annotations

import numba
import numpy as np


@numba.njit(cache=True)
def _rotation_and_partials(roll, pitch, yaw, R, dR):
    cr, sr = np.cos(roll), np.sin(roll)
    cp, sp = np.cos(pitch), np.sin(pitch)
    cy, sy = np.cos(yaw), np.sin(yaw)
    R[0, 0], R[0, 1], R[0, 2] = cy * cp, cy * sp * sr - sy * cr, cy * sp * cr + sy * sr
    R[1, 0], R[1, 1], R[1, 2] = sy * cp, sy * sp * sr + cy * cr, sy * sp * cr - cy * sr
    R[2, 0], R[2, 1], R[2, 2] = -sp, cp * sr, cp * cr
    dR[:] = 0.0
    dR[0, 0, 1], dR[0, 0, 2] = cy * sp * cr + sy * sr, -cy * sp * sr + sy * cr
    dR[0, 1, 1], dR[0, 1, 2] = sy * sp * cr - cy * sr, -sy * sp * sr - cy * cr
    dR[0, 2, 1], dR[0, 2, 2] = cp * cr, -cp * sr
    dR[1, 0, 0], dR[1, 0, 1], dR[1, 0, 2] = -cy * sp, cy * cp * sr, cy * cp * cr
    dR[1, 1, 0], dR[1, 1, 1], dR[1, 1, 2] = -sy * sp, sy * cp * sr, sy * cp * cr
    dR[1, 2, 0], dR[1, 2, 1], dR[1, 2, 2] = -cp, -sp * sr, -sp * cr
    for j in range(3):
        dR[2, 0, j] = -R[1, j]
        dR[2, 1, j] = R[0, j]


@numba.njit(cache=True)
def _dynamics(x, u, mass, J, gravity, f, A, B, R, dR):
    """f_c(x, u) and its Jacobians (A 12x12, B 12x6) into the given arrays."""
    roll, pitch, yaw = x[3], x[4], x[5]
    _rotation_and_partials(roll, pitch, yaw, R, dR)
    v0, v1, v2 = x[6], x[7], x[8]
    wx, wy, wz = x[9], x[10], x[11]
    a0, a1, a2 = u[0] / mass + gravity[0], u[1] / mass + gravity[1], u[2] / mass + gravity[2]
    cr, sr = np.cos(roll), np.sin(roll)
    cp, sp = np.cos(pitch), np.sin(pitch)
    tp = sp / cp
    s_w = sr * wy + cr * wz
    c_w = cr * wy - sr * wz
    Jx, Jy, Jz = J[0], J[1], J[2]
    for i in range(3):
        f[i] = R[i, 0] * v0 + R[i, 1] * v1 + R[i, 2] * v2
    f[3] = wx + tp * s_w
    f[4] = c_w
    f[5] = s_w / cp
    # v' = R^T a_W - w x v
    f[6] = R[0, 0] * a0 + R[1, 0] * a1 + R[2, 0] * a2 - (wy * v2 - wz * v1)
    f[7] = R[0, 1] * a0 + R[1, 1] * a1 + R[2, 1] * a2 - (wz * v0 - wx * v2)
    f[8] = R[0, 2] * a0 + R[1, 2] * a1 + R[2, 2] * a2 - (wx * v1 - wy * v0)
    Jw0, Jw1, Jw2 = Jx * wx, Jy * wy, Jz * wz
    f[9] = (u[3] - (wy * Jw2 - wz * Jw1)) / Jx
    f[10] = (u[4] - (wz * Jw0 - wx * Jw2)) / Jy
    f[11] = (u[5] - (wx * Jw1 - wy * Jw0)) / Jz
    A[:] = 0.0
    B[:] = 0.0
    for a in range(3):
        for i in range(3):
            A[i, 3 + a] = dR[a, i, 0] * v0 + dR[a, i, 1] * v1 + dR[a, i, 2] * v2
            A[6 + i, 3 + a] = dR[a, 0, i] * a0 + dR[a, 1, i] * a1 + dR[a, 2, i] * a2
    for i in range(3):
        for j in range(3):
            A[i, 6 + j] = R[i, j]
            B[6 + i, j] = R[j, i] / mass
    A[3, 3] = tp * c_w
    A[3, 4] = s_w / cp**2
    A[3, 9] = 1.0
    A[3, 10] = tp * sr
    A[3, 11] = tp * cr
    A[4, 3] = -s_w
    A[4, 10] = cr
    A[4, 11] = -sr
    A[5, 3] = c_w / cp
    A[5, 4] = s_w * sp / cp**2
    A[5, 10] = sr / cp
    A[5, 11] = cr / cp
    # d/dv of -(w x v) = -[w]x ; d/dw of -(w x v) = [v]x
    A[6, 7], A[6, 8] = wz, -wy
    A[7, 6], A[7, 8] = -wz, wx
    A[8, 6], A[8, 7] = wy, -wx
    A[6, 10], A[6, 11] = -v2, v1
    A[7, 9], A[7, 11] = v2, -v0
    A[8, 9], A[8, 10] = -v1, v0
    # d/dw of -(w x Jw) / J = (-[w]x J + [Jw]x) / J, row-wise
    A[9, 10] = (wz * Jy - Jw2) / Jx
    A[9, 11] = (-wy * Jz + Jw1) / Jx
    A[10, 9] = (-wz * Jx + Jw2) / Jy
    A[10, 11] = (wx * Jz - Jw0) / Jy
    A[11, 9] = (wy * Jx - Jw1) / Jz
    A[11, 10] = (-wx * Jy + Jw0) / Jz
    B[9, 3], B[10, 4], B[11, 5] = 1.0 / Jx, 1.0 / Jy, 1.0 / Jz


@numba.njit(cache=True)
def rk4_with_jacobians(S, u, h, mass, J, gravity):
    """RK4 over h with u held, for n states at once: (S_next (n,12),
    dS_next/dS (n,12,12), dS_next/du (n,12,6))."""
    n = S.shape[0]
    out = np.empty((n, 12))
    Ax = np.empty((n, 12, 12))
    Bx = np.empty((n, 12, 6))
    f = np.empty(12)
    A = np.empty((12, 12))
    Bc = np.empty((12, 6))
    R = np.empty((3, 3))
    dR = np.empty((3, 3, 3))
    eye = np.eye(12)
    k = np.empty((4, 12))
    dkx = np.empty((4, 12, 12))
    dku = np.empty((4, 12, 6))
    xs = np.empty(12)
    for m in range(n):
        x = S[m]
        for stage in range(4):
            if stage == 0:
                xs[:] = x
            else:
                scale = h if stage == 3 else 0.5 * h
                xs[:] = x + scale * k[stage - 1]
            _dynamics(xs, u[m], mass, J, gravity, f, A, Bc, R, dR)
            k[stage] = f
            if stage == 0:
                dkx[0] = A
                dku[0] = Bc
            else:
                scale = h if stage == 3 else 0.5 * h
                dkx[stage] = A @ (eye + scale * dkx[stage - 1])
                dku[stage] = A @ (scale * dku[stage - 1]) + Bc
        out[m] = x + (h / 6.0) * (k[0] + 2.0 * k[1] + 2.0 * k[2] + k[3])
        Ax[m] = eye + (h / 6.0) * (dkx[0] + 2.0 * dkx[1] + 2.0 * dkx[2] + dkx[3])
        Bx[m] = (h / 6.0) * (dku[0] + 2.0 * dku[1] + 2.0 * dku[2] + dku[3])
    return out, Ax, Bx


@numba.njit(cache=True)
def condense(S, A, B, c):
    """S_{k+1} = G[k] U + h[k] from S_{k+1} = A_k S_k + B_k u_k + c_k, S_0 = S."""
    N = A.shape[0]
    G = np.zeros((N, 12, 6 * N))
    hk = np.zeros((N, 12))
    G_k = np.zeros((12, 6 * N))
    h_k = S.copy()
    for k in range(N):
        G_k = A[k] @ G_k
        G_k[:, 6 * k:6 * k + 6] += B[k]
        h_k = A[k] @ h_k + c[k]
        G[k] = G_k
        hk[k] = h_k
    return G, hk


@numba.njit(cache=True)
def condensed_cost(A, B, h, Q, b, input_weight):
    """The condensed stage costs: sum_k 0.5 S_k+1' Q_k S_k+1 + b_k' S_k+1 with
    S_k+1 = G[k] U + h[k] (the states of :func:`condense`) is
    0.5 U' H U + gradient' U + const; ``input_weight`` (nu,) is added to H's
    diagonal. Q[k] must be symmetric.

    By the backward recursion, in O(N^2) rather than the O(N^3) of forming
    sum_k G[k]' Q_k G[k]: with P_k = Q_k + A_k+1' P_k+1 A_k+1 and
    Lambda_i = sum_k>=i Phi(k, i)' Q_k G[k] (Phi the state transition), the
    block row i of H is B_i' Lambda_i, where Lambda_i = A_i+1' Lambda_i+1 on
    the columns of u_j, j > i, and P_i B_i on those of u_i. Tested against
    the direct sum (tests/test_mpc.py)."""
    N = A.shape[0]
    nu = 6 * N
    H = np.zeros((nu, nu))
    gradient = np.zeros(nu)
    Lam = np.zeros((12, nu))
    P = np.empty((12, 12))
    lam = np.empty(12)
    for i in range(N - 1, -1, -1):
        if i == N - 1:
            P[:] = Q[i]
            lam[:] = Q[i] @ h[i] + b[i]
        else:
            At = np.ascontiguousarray(A[i + 1].T)
            P[:] = Q[i] + At @ P @ A[i + 1]
            lam[:] = Q[i] @ h[i] + b[i] + At @ lam
            Lam[:, 6 * (i + 1):] = At @ np.ascontiguousarray(Lam[:, 6 * (i + 1):])
        Lam[:, 6 * i:6 * i + 6] = P @ B[i]
        Bt = np.ascontiguousarray(B[i].T)
        H[6 * i:6 * i + 6, 6 * i:] = Bt @ np.ascontiguousarray(Lam[:, 6 * i:])
        gradient[6 * i:6 * i + 6] = Bt @ lam
    for r in range(nu):
        H[r, r] += input_weight[r]
        for c in range(6 * (r // 6), r):
            mean = 0.5 * (H[r, c] + H[c, r])
            H[r, c] = mean
            H[c, r] = mean
        for c in range(6 * (r // 6)):
            H[r, c] = H[c, r]
    return H, gradient


@numba.njit(cache=True)
def _smallest(values, count):
    """Indices of the ``count`` smallest values, ascending, ties in index
    order (what a stable argsort's first ``count`` entries are)."""
    order = np.empty(count, dtype=np.int64)
    filled = 0
    for i in range(values.shape[0]):
        v = values[i]
        if filled == count and v >= values[order[count - 1]]:
            continue
        position = filled if filled < count else count - 1
        while position > 0 and values[order[position - 1]] > v:
            if position < count:
                order[position] = order[position - 1]
            position -= 1
        if filled < count:
            filled += 1
        order[position] = i
    return order


@numba.njit(cache=True)
def wall_rows(x_bar, points_O, wall_points, wall_normals, rows, activation, margin):
    """Half-space rows of :func:`cotransport.systems.mpc.terms.obstacle_rows`
    (its numpy reference): per stage the ``rows`` (sample point, wall) pairs
    of smallest distance, in a stable order, n' P_i(S) >= n' q + margin
    linearised at x_bar. ``wall_normals`` point into the walls. Returns
    (a (N, rows, 12), lb (N, rows)); unused rows a = 0, lb = -inf."""
    N, m, n_walls = x_bar.shape[0], points_O.shape[0], wall_points.shape[0]
    a = np.zeros((N, rows, 12))
    lb = np.full((N, rows), -np.inf)
    R = np.empty((3, 3))
    dR = np.empty((3, 3, 3))
    P = np.empty((m, 3))
    d = np.empty(m * n_walls)
    used = min(rows, m * n_walls)
    for k in range(N):
        _rotation_and_partials(x_bar[k, 3], x_bar[k, 4], x_bar[k, 5], R, dR)
        for i in range(m):
            for r in range(3):
                P[i, r] = x_bar[k, r] + R[r, 0] * points_O[i, 0] + R[r, 1] * points_O[i, 1] + R[r, 2] * points_O[i, 2]
            for j in range(n_walls):
                depth = 0.0
                for r in range(3):
                    depth += (P[i, r] - wall_points[j, r]) * wall_normals[j, r]
                d[i * n_walls + j] = -depth
        order = _smallest(d, used)
        for row in range(used):
            pair = order[row]
            if d[pair] > activation:
                continue
            i, j = pair // n_walls, pair % n_walls
            value = 0.0
            for r in range(3):
                normal = -wall_normals[j, r]
                a[k, row, r] = normal
                value += normal * x_bar[k, r]
            for angle in range(3):
                derivative = 0.0
                for r in range(3):
                    dP = dR[angle, r, 0] * points_O[i, 0] + dR[angle, r, 1] * points_O[i, 1] + dR[angle, r, 2] * points_O[i, 2]
                    derivative -= wall_normals[j, r] * dP
                a[k, row, 3 + angle] = derivative
                value += derivative * x_bar[k, 3 + angle]
            lb[k, row] = margin - d[pair] + value
    return a, lb


@numba.njit(cache=True)
def box_rows(x_bar, half, centers, half_sizes, activation, margin):
    """Box rows of :func:`cotransport.systems.mpc.terms.obstacle_rows`: per
    stage and box, the separation along the best of the 15 separating axes
    (:func:`cotransport.systems.obstacles.box_separation_and_gradient`, same
    axis order and ties) >= margin, linearised with the axis held. Returns
    (a (N, boxes, 12), lb (N, boxes)); boxes farther than ``activation``:
    a = 0, lb = -inf."""
    N, n_boxes = x_bar.shape[0], centers.shape[0]
    a = np.zeros((N, n_boxes, 12))
    lb = np.full((N, n_boxes), -np.inf)
    R = np.empty((3, 3))
    dR = np.empty((3, 3, 3))
    axes = np.empty((15, 3))
    for k in range(N):
        _rotation_and_partials(x_bar[k, 3], x_bar[k, 4], x_bar[k, 5], R, dR)
        for i in range(3):
            for r in range(3):
                axes[i, r] = R[r, i]  # body axis i
                axes[3 + i, r] = 1.0 if r == i else 0.0
            for j in range(3):  # body axis i x world axis j
                e = np.zeros(3)
                e[j] = 1.0
                axes[6 + 3 * i + j, 0] = R[1, i] * e[2] - R[2, i] * e[1]
                axes[6 + 3 * i + j, 1] = R[2, i] * e[0] - R[0, i] * e[2]
                axes[6 + 3 * i + j, 2] = R[0, i] * e[1] - R[1, i] * e[0]
        for box in range(n_boxes):
            best, best_gap = -1, -np.inf
            L = np.zeros(3)
            for axis in range(15):
                norm = np.sqrt(axes[axis, 0] ** 2 + axes[axis, 1] ** 2 + axes[axis, 2] ** 2)
                if norm <= 1e-6:
                    continue
                along, extent = 0.0, 0.0
                for r in range(3):
                    along += axes[axis, r] / norm * (x_bar[k, r] - centers[box, r])
                    extent += abs(axes[axis, r] / norm) * half_sizes[box, r]
                for j in range(3):
                    extent += abs((axes[axis, 0] * R[0, j] + axes[axis, 1] * R[1, j] + axes[axis, 2] * R[2, j])
                                  / norm) * half[j]
                gap = abs(along) - extent
                if gap > best_gap:
                    best, best_gap = axis, gap
            if best_gap > activation:
                continue
            norm = np.sqrt(axes[best, 0] ** 2 + axes[best, 1] ** 2 + axes[best, 2] ** 2)
            along = 0.0
            for r in range(3):
                L[r] = axes[best, r] / norm
                along += L[r] * (x_bar[k, r] - centers[box, r])
            sigma = np.sign(along)
            value = 0.0
            for r in range(3):
                a[k, box, r] = sigma * L[r]
                value += sigma * L[r] * x_bar[k, r]
            for angle in range(3):
                derivative = 0.0
                for j in range(3):
                    LR = L[0] * R[0, j] + L[1] * R[1, j] + L[2] * R[2, j]
                    dLR = L[0] * dR[angle, 0, j] + L[1] * dR[angle, 1, j] + L[2] * dR[angle, 2, j]
                    derivative -= np.sign(LR) * half[j] * dLR
                a[k, box, 3 + angle] = derivative
                value += derivative * x_bar[k, 3 + angle]
            lb[k, box] = margin - best_gap + value
    return a, lb


@numba.njit(cache=True)
def speed_rows(x_bar):
    """(v_W, w_B) of the predicted states linearised, J_k S_k + offset_k, as
    :func:`cotransport.systems.mpc.terms.speed_rows` (its numpy reference)."""
    N = x_bar.shape[0]
    J = np.zeros((N, 6, 12))
    offset = np.zeros((N, 6))
    R = np.empty((3, 3))
    dR = np.empty((3, 3, 3))
    for k in range(N):
        _rotation_and_partials(x_bar[k, 3], x_bar[k, 4], x_bar[k, 5], R, dR)
        for i in range(3):
            value, linear = 0.0, 0.0
            for j in range(3):
                J[k, i, 6 + j] = R[i, j]
                value += R[i, j] * x_bar[k, 6 + j]
            for angle in range(3):
                J[k, i, 3 + angle] = (dR[angle, i, 0] * x_bar[k, 6] + dR[angle, i, 1] * x_bar[k, 7]
                                      + dR[angle, i, 2] * x_bar[k, 8])
            for column in range(12):
                linear += J[k, i, column] * x_bar[k, column]
            offset[k, i] = value - linear
            J[k, 3 + i, 9 + i] = 1.0
    return J, offset


@numba.njit(cache=True)
def project_rows(a, G, h):
    """Rows a_k' S_k on the condensed states S_k = G[k] U + h[k]: returns
    (a_k' G[k] (N, R, nu), a_k' h[k] (N, R)), skipping G[k]'s zero columns."""
    N, R, _ = a.shape
    nu = G.shape[2]
    rows = np.zeros((N, R, nu))
    constant = np.zeros((N, R))
    for k in range(N):
        m = 6 * (k + 1)
        rows[k, :, :m] = np.ascontiguousarray(a[k]) @ np.ascontiguousarray(G[k, :, :m])
        constant[k] = np.ascontiguousarray(a[k]) @ h[k]
    return rows, constant


@numba.njit(cache=True)
def obstacle_group(a, lb, G, h):
    """The obstacle rows on the condensed inputs and the shared slack:
    a_k' (G[k] U + h[k]) + slack >= lb_k. Returns (rows (N R, nu + 1), lower
    (N R,)); an unused row (lb = -inf) has no slack entry."""
    N, R, _ = a.shape
    nu = G.shape[2]
    projected, constant = project_rows(a, G, h)
    rows = np.zeros((N * R, nu + 1))
    lower = np.empty(N * R)
    for k in range(N):
        for r in range(R):
            rows[k * R + r, :nu] = projected[k, r]
            rows[k * R + r, nu] = 1.0 if np.isfinite(lb[k, r]) else 0.0
            lower[k * R + r] = lb[k, r] - constant[k, r]
    return rows, lower


@numba.njit(cache=True)
def speed_group(J, offset, G, h, limits):
    """|J_k S_k + offset_k| <= limits + slack per axis on the condensed
    inputs: rows (12 N, nu + 6) on (U, speed slacks), upper bounds (12 N,)."""
    N = J.shape[0]
    nu = G.shape[2]
    projected, constant = project_rows(J, G, h)
    rows = np.zeros((12 * N, nu + 6))
    upper = np.empty(12 * N)
    for k in range(N):
        for i in range(6):
            value = constant[k, i] + offset[k, i]
            rows[12 * k + i, :nu] = projected[k, i]
            rows[12 * k + 6 + i, :nu] = -projected[k, i]
            rows[12 * k + i, nu + i] = -1.0
            rows[12 * k + 6 + i, nu + i] = -1.0
            upper[12 * k + i] = limits[i] - value
            upper[12 * k + 6 + i] = limits[i] + value
    return rows, upper


@numba.njit(cache=True)
def tilt_group(G, h, max_tilt):
    """|roll_k|, |pitch_k| <= max_tilt + slack on the condensed inputs: rows
    (4 N, nu + 2) on (U, tilt slacks), upper bounds (4 N,)."""
    N = G.shape[0]
    nu = G.shape[2]
    rows = np.zeros((4 * N, nu + 2))
    upper = np.empty(4 * N)
    for k in range(N):
        for i in range(2):
            rows[4 * k + i, :nu] = G[k, 3 + i]
            rows[4 * k + 2 + i, :nu] = -G[k, 3 + i]
            rows[4 * k + i, nu + i] = -1.0
            rows[4 * k + 2 + i, nu + i] = -1.0
            upper[4 * k + i] = max_tilt - h[k, 3 + i]
            upper[4 * k + 2 + i] = max_tilt + h[k, 3 + i]
    return rows, upper


@numba.njit(cache=True)
def rows_near_bounds(rows, z, lower, upper, band):
    """Which rows' value at z is within ``band`` of a bound or past it."""
    value = rows @ z
    return (value > upper - band) | (value < lower + band)


@numba.njit(cache=True)
def violated_rows(rows, z, lower, upper, tolerance):
    """Which rows z violates by more than ``tolerance``."""
    value = rows @ z
    return (value > upper + tolerance) | (value < lower - tolerance)


@numba.njit(cache=True)
def screened_csc(rows, lower, upper, kept):
    """The kept rows as a compressed sparse column matrix (data, indices,
    indptr), the others empty and without bounds, and the bounds."""
    m, n = rows.shape
    count = 0
    for i in range(m):
        if kept[i]:
            for j in range(n):
                if rows[i, j] != 0.0:
                    count += 1
    data = np.empty(count)
    indices = np.empty(count, dtype=np.int32)
    indptr = np.zeros(n + 1, dtype=np.int32)
    position = 0
    for j in range(n):
        for i in range(m):
            if kept[i] and rows[i, j] != 0.0:
                data[position] = rows[i, j]
                indices[position] = i
                position += 1
        indptr[j + 1] = position
    out_lower = np.full(m, -np.inf)
    out_upper = np.full(m, np.inf)
    for i in range(m):
        if kept[i]:
            out_lower[i] = lower[i]
            out_upper[i] = upper[i]
    return data, indices, indptr, out_lower, out_upper
