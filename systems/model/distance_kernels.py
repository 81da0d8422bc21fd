"""Compiled twins of the object's signed distances (numba, ``cache=True``),
for many poses at once: the arithmetic of
:func:`cotransport.systems.model.obstacles.separating_axis_gaps` (the gap along
the best of the 15 separating axes), of
:func:`cotransport.systems.model.signed_distance.box_box_separation` (the exact
distance to a box when apart: corners against boxes, edges against edges) and
of :func:`~cotransport.systems.model.signed_distance.wall_signed_distances`,
with the one compiled rotation. Equal to the numpy forms within 1e-12 m
(``tests/test_signed_distance.py``); the run's clearance
(``diagrams/clearance.py``) measures with them.
"""

from __future__ import annotations

import math

import numba
import numpy as np

from cotransport.systems.model.kernels import rotation_and_partials


@numba.njit(cache=True)
def pose_rotations(S):
    """R_WB (n, 3, 3) of poses S (n, >= 6)."""
    n = S.shape[0]
    out = np.empty((n, 3, 3))
    dR = np.empty((3, 3, 3))
    for m in range(n):
        rotation_and_partials(S[m, 3], S[m, 4], S[m, 5], out[m], dR)
    return out


@numba.njit(cache=True)
def _corners(half):
    """box_corners: index 4 i + 2 j + k for the signs (i, j, k) of each axis."""
    out = np.empty((8, 3))
    c = 0
    for i in (-1.0, 1.0):
        for j in (-1.0, 1.0):
            for k in (-1.0, 1.0):
                out[c, 0], out[c, 1], out[c, 2] = i * half[0], j * half[1], k * half[2]
                c += 1
    return out


@numba.njit(cache=True)
def _edges(half):
    """signed_distance.box_edges: (12, 2, 3) end points."""
    corners = _corners(half)
    out = np.empty((12, 2, 3))
    e = 0
    for a in range(8):
        for bit in (4, 2, 1):
            if not a & bit:
                out[e, 0], out[e, 1] = corners[a], corners[a | bit]
                e += 1
    return out


@numba.njit(cache=True)
def sat_gaps(S, R, half, centre, half_o):
    """(n,) the object's gap to the box (centre, half_o) along the best of
    the 15 separating axes (separating_axis_gaps' first result)."""
    n = S.shape[0]
    out = np.empty(n)
    axes = np.zeros((15, 3))
    for m in range(n):
        for j in range(3):
            for i in range(3):
                axes[j, i] = R[m, i, j]  # the body axes
                axes[3 + j, i] = 1.0 if i == j else 0.0
        for j in range(3):  # body axis j x world axis i
            a0, a1, a2 = R[m, 0, j], R[m, 1, j], R[m, 2, j]
            axes[6 + 3 * j, 0], axes[6 + 3 * j, 1], axes[6 + 3 * j, 2] = 0.0, a2, -a1
            axes[7 + 3 * j, 0], axes[7 + 3 * j, 1], axes[7 + 3 * j, 2] = -a2, 0.0, a0
            axes[8 + 3 * j, 0], axes[8 + 3 * j, 1], axes[8 + 3 * j, 2] = a1, -a0, 0.0
        best = -np.inf
        for k in range(15):
            norm = math.sqrt(axes[k, 0] * axes[k, 0] + axes[k, 1] * axes[k, 1] + axes[k, 2] * axes[k, 2])
            if not norm > 1e-6:
                continue
            L0, L1, L2 = axes[k, 0] / norm, axes[k, 1] / norm, axes[k, 2] / norm
            along = L0 * (S[m, 0] - centre[0]) + L1 * (S[m, 1] - centre[1]) + L2 * (S[m, 2] - centre[2])
            reach = 0.0
            for j in range(3):
                reach += abs(L0 * R[m, 0, j] + L1 * R[m, 1, j] + L2 * R[m, 2, j]) * half[j]
            gap = abs(along) - reach - (abs(L0) * half_o[0] + abs(L1) * half_o[1] + abs(L2) * half_o[2])
            if gap > best:
                best = gap
        out[m] = best
    return out


@numba.njit(cache=True)
def _point_box(p0, p1, p2, lo, hi):
    d0 = max(max(lo[0] - p0, p0 - hi[0]), 0.0)
    d1 = max(max(lo[1] - p1, p1 - hi[1]), 0.0)
    d2 = max(max(lo[2] - p2, p2 - hi[2]), 0.0)
    return math.sqrt(d0 * d0 + d1 * d1 + d2 * d2)


@numba.njit(cache=True)
def _segments(P1, Q1, P2, Q2):
    """signed_distance.segment_distances for one pair (Ericson 5.1.9)."""
    d10, d11, d12 = Q1[0] - P1[0], Q1[1] - P1[1], Q1[2] - P1[2]
    d20, d21, d22 = Q2[0] - P2[0], Q2[1] - P2[1], Q2[2] - P2[2]
    r0, r1, r2 = P1[0] - P2[0], P1[1] - P2[1], P1[2] - P2[2]
    a = d10 * d10 + d11 * d11 + d12 * d12
    e = d20 * d20 + d21 * d21 + d22 * d22
    b = d10 * d20 + d11 * d21 + d12 * d22
    c = d10 * r0 + d11 * r1 + d12 * r2
    f = d20 * r0 + d21 * r1 + d22 * r2
    denominator = a * e - b * b
    s = 0.0 if denominator <= 1e-12 * a * e else min(max((b * f - c * e) / denominator, 0.0), 1.0)
    t = (b * s + f) / e
    if t < 0.0:
        s = min(max(-c / a, 0.0), 1.0)
    elif t > 1.0:
        s = min(max((b - c) / a, 0.0), 1.0)
    t = min(max(t, 0.0), 1.0)
    g0 = P1[0] + d10 * s - P2[0] - d20 * t
    g1 = P1[1] + d11 * s - P2[1] - d21 * t
    g2 = P1[2] + d12 * s - P2[2] - d22 * t
    return math.sqrt(g0 * g0 + g1 * g1 + g2 * g2)


@numba.njit(cache=True)
def box_separations(p, R, half, centre, half_o):
    """(n,) the exact distance between the object (centres p (n, 3),
    rotations R (n, 3, 3)) and the box (centre, half_o), for poses where they
    are apart (box_box_separation)."""
    n = p.shape[0]
    out = np.empty(n)
    own, theirs = _corners(half), _corners(half_o)
    lo, hi = centre - half_o, centre + half_o
    edges_O, box = _edges(half), _edges(half_o)
    for e in range(12):
        for q in range(2):
            box[e, q] += centre
    edges_W = np.empty((12, 2, 3))
    minus_half = -half
    v = np.empty(3)
    w = np.empty(3)
    q = np.empty(3)
    for m in range(n):
        best = np.inf
        for c in range(8):
            for i in range(3):
                w[i] = p[m, i] + (R[m, i, 0] * own[c, 0] + R[m, i, 1] * own[c, 1] + R[m, i, 2] * own[c, 2])
            best = min(best, _point_box(w[0], w[1], w[2], lo, hi))
        other = np.inf
        for c in range(8):
            for j in range(3):
                v[j] = theirs[c, j] + centre[j] - p[m, j]
            for i in range(3):
                q[i] = R[m, 0, i] * v[0] + R[m, 1, i] * v[1] + R[m, 2, i] * v[2]
            other = min(other, _point_box(q[0], q[1], q[2], minus_half, half))
        for e in range(12):
            for k in range(2):
                for i in range(3):
                    edges_W[e, k, i] = p[m, i] + (R[m, i, 0] * edges_O[e, k, 0] + R[m, i, 1] * edges_O[e, k, 1]
                                                  + R[m, i, 2] * edges_O[e, k, 2])
        edge = np.inf
        for e in range(12):
            for f in range(12):
                edge = min(edge, _segments(edges_W[e, 0], edges_W[e, 1], box[f, 0], box[f, 1]))
        out[m] = min(min(best, other), edge)
    return out


@numba.njit(cache=True)
def wall_distances(S, R, half, point, normal):
    """(n,) the signed distance to the wall (point, normal): minus the depth
    of the deepest corner past its plane (wall_signed_distances)."""
    n = S.shape[0]
    corners = _corners(half)
    out = np.empty(n)
    for m in range(n):
        deepest = -np.inf
        for c in range(8):
            depth = 0.0
            for i in range(3):
                w = S[m, i] + (R[m, i, 0] * corners[c, 0] + R[m, i, 1] * corners[c, 1] + R[m, i, 2] * corners[c, 2])
                depth += (w - point[i]) * normal[i]
            deepest = max(deepest, depth)
        out[m] = -deepest
    return out
