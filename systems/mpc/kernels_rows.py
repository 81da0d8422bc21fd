"""Compiled kernels of the MPC's QP rows (numba, ``cache=True``): the
obstacle rows against walls and boxes and the speed rows on the predicted
states, their values (for the screening of rows far from their bounds and
the check of the rows left out), the kept ones projected on the condensed
inputs into the dense QP, and the rows on the inputs themselves.
Imported through :mod:`cotransport.systems.mpc.kernels`; ``docs/mpc.md``.
"""

from __future__ import annotations

import numba
import numpy as np

from cotransport.systems.model import rotation_and_partials


@numba.njit(cache=True)
def smallest_indices(values, count):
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
        rotation_and_partials(x_bar[k, 3], x_bar[k, 4], x_bar[k, 5], R, dR)
        for i in range(m):
            for r in range(3):
                P[i, r] = x_bar[k, r] + R[r, 0] * points_O[i, 0] + R[r, 1] * points_O[i, 1] + R[r, 2] * points_O[i, 2]
            for j in range(n_walls):
                depth = 0.0
                for r in range(3):
                    depth += (P[i, r] - wall_points[j, r]) * wall_normals[j, r]
                d[i * n_walls + j] = -depth
        order = smallest_indices(d, used)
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
    """Box rows of :func:`cotransport.systems.mpc.terms.box_rows` (its numpy
    reference): per stage and box, the separation along the best of the 15
    separating axes (same axis order and ties as
    :func:`cotransport.systems.model.separating_axis_gaps`), held, >=
    margin, with the two smallest |L·R_j| taken with both signs: four rows
    per (stage, box). Returns (a (N, 4 boxes, 12), lb (N, 4 boxes)); boxes
    farther than ``activation``: a = 0, lb = -inf."""
    N, n_boxes = x_bar.shape[0], centers.shape[0]
    a = np.zeros((N, 4 * n_boxes, 12))
    lb = np.full((N, 4 * n_boxes), -np.inf)
    R = np.empty((3, 3))
    dR = np.empty((3, 3, 3))
    axes = np.empty((15, 3))
    L = np.zeros(3)
    LR = np.zeros(3)
    dLR = np.zeros((3, 3))
    signs = np.zeros(3)
    for k in range(N):
        rotation_and_partials(x_bar[k, 3], x_bar[k, 4], x_bar[k, 5], R, dR)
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
            along, box_extent = 0.0, 0.0
            for r in range(3):
                L[r] = axes[best, r] / norm
                along += L[r] * (x_bar[k, r] - centers[box, r])
                box_extent += abs(L[r]) * half_sizes[box, r]
            sigma = np.sign(along)
            largest = 0
            for j in range(3):
                LR[j] = L[0] * R[0, j] + L[1] * R[1, j] + L[2] * R[2, j]
                for angle in range(3):
                    dLR[angle, j] = L[0] * dR[angle, 0, j] + L[1] * dR[angle, 1, j] + L[2] * dR[angle, 2, j]
                if abs(LR[j]) > abs(LR[largest]):
                    largest = j
            for row in range(4):
                flip = 0
                for j in range(3):
                    signs[j] = 1.0 if LR[j] >= 0.0 else -1.0
                    if j != largest:
                        # the pairs (+, +), (+, -), (-, +), (-, -) of the two smallest
                        if (flip == 0 and row >= 2) or (flip == 1 and row % 2 == 1):
                            signs[j] = -signs[j]
                        flip += 1
                column = 4 * box + row
                value = 0.0
                gap = sigma * along - box_extent
                for r in range(3):
                    a[k, column, r] = sigma * L[r]
                    value += sigma * L[r] * x_bar[k, r]
                for j in range(3):
                    gap -= signs[j] * LR[j] * half[j]
                for angle in range(3):
                    derivative = 0.0
                    for j in range(3):
                        derivative -= signs[j] * half[j] * dLR[angle, j]
                    a[k, column, 3 + angle] = derivative
                    value += derivative * x_bar[k, 3 + angle]
                lb[k, column] = margin - gap + value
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
        rotation_and_partials(x_bar[k, 3], x_bar[k, 4], x_bar[k, 5], R, dR)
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
def state_row_values(stage, coefficients, slack_column, slack_coefficient, x, z):
    """Rows on the predicted states: c_r' x[stage_r] + sigma_r z[slack_r] for
    each row r (x: (N, 12) the states S_1..S_N, z the QP's variables)."""
    m = stage.shape[0]
    values = np.empty(m)
    for r in range(m):
        k = stage[r]
        value = slack_coefficient[r] * z[slack_column[r]]
        for i in range(12):
            value += coefficients[r, i] * x[k, i]
        values[r] = value
    return values


@numba.njit(cache=True)
def gather_state_rows(stage, coefficients, slack_column, slack_coefficient, lower, upper, kept, G, h, out,
                      out_bounds, offset, all_rows):
    """The ``kept`` rows on the predicted states, lower <= c' S_k+1 + sigma
    slack <= upper, on the condensed inputs S_k+1 = G[k] U + h[k]: c' G[k]
    (only its first 6 (k + 1) columns are not zero) and sigma into the zero
    rows of ``out`` from row ``offset`` on, the bounds less c' h[k] into
    ``out_bounds``; with ``all_rows`` as :func:`gather_rows`. Returns the
    next free row."""
    for r in range(stage.shape[0]):
        if kept[r]:
            k = stage[r]
            width = 6 * (k + 1)
            shift = 0.0
            for i in range(12):
                c = coefficients[r, i]
                if c != 0.0:
                    shift += c * h[k, i]
                    for j in range(width):
                        out[offset, j] += c * G[k, i, j]
            out[offset, slack_column[r]] = slack_coefficient[r]
            out_bounds[0, offset] = lower[r] - shift
            out_bounds[1, offset] = upper[r] - shift
            offset += 1
        elif all_rows:
            out_bounds[0, offset] = -np.inf
            out_bounds[1, offset] = np.inf
            offset += 1
    return offset


@numba.njit(cache=True)
def gather_rows(rows, columns, lower, upper, kept, out, out_bounds, offset, all_rows):
    """The ``kept`` rows of ``rows`` (on the variables ``columns``) into the
    zero rows of ``out`` from row ``offset`` on, their bounds into
    ``out_bounds`` (2, m); with ``all_rows`` every row takes its place, the
    ones not kept empty and without bounds. Returns the next free row."""
    for i in range(rows.shape[0]):
        if kept[i]:
            for j in range(columns.shape[0]):
                out[offset, columns[j]] = rows[i, j]
            out_bounds[0, offset] = lower[i]
            out_bounds[1, offset] = upper[i]
            offset += 1
        elif all_rows:
            out_bounds[0, offset] = -np.inf
            out_bounds[1, offset] = np.inf
            offset += 1
    return offset


@numba.njit(cache=True)
def all_finite(values):
    """Whether every entry of the 1-D array is finite."""
    for v in values:
        if not np.isfinite(v):
            return False
    return True


@numba.njit(cache=True)
def any_nan(values):
    """Whether an entry of the 1-D array is NaN."""
    for v in values:
        if np.isnan(v):
            return True
    return False
