"""Exact signed distances between the object and the obstacles, many poses at once.

The object is the box of half-sizes ``half`` at pose S (position and Z-Y-X
angles, :mod:`~cotransport.systems.model.object_dynamics`); an obstacle is an
axis-aligned box, a half-space wall or the outside of the workspace
(:mod:`~cotransport.systems.model.obstacles`). The signed distance is > 0 the
distance between them when apart, < 0 minus the penetration depth (the
shortest translation that separates them) when they overlap:

* box against box, overlapping: the smallest overlap along the 15 separating
  axes (3 face normals each, 9 edge cross products), exact for polytopes;
  apart: the smallest distance over the feature pairs that can hold the
  closest points (each vertex of one box to the other box, each edge of one
  to each edge of the other), exact; the separating-axis gap alone is only a
  lower bound when the closest features are two edges or two vertices;
* a wall: minus the depth of the object's deepest corner, exact both ways;
* the workspace: the margin of the object's corners to its faces (> 0 inside;
  outside, minus how far the farthest corner is past a face).

Checked against Drake's geometry queries and a dense sampling in
``tests/test_signed_distance.py``; ``docs/falsification.md`` says where the
summary uses it.
"""

from __future__ import annotations

import numpy as np

from cotransport.systems.model.obstacles import Obstacle, box_corners, separating_axis_gaps
from cotransport.systems.model.rotations import rotation_matrices

_CHUNK = 2048  # poses per batch of the edge-edge pairs (12 x 12 x 3 floats each)


def box_edges(half) -> np.ndarray:
    """The 12 edges of a box of half-sizes ``half`` in its frame, (12, 2, 3) end points."""
    corners = box_corners(half)  # index = 4 i + 2 j + k for signs (i, j, k)
    edges = []
    for a in range(8):
        for bit in (4, 2, 1):
            if not a & bit:
                edges.append((corners[a], corners[a | bit]))
    return np.array(edges)


def segment_distances(P1, Q1, P2, Q2) -> np.ndarray:
    """Distances between segments [P1, Q1] and [P2, Q2] (broadcast (..., 3)),
    after Ericson, Real-Time Collision Detection, 5.1.9; no segment is a point."""
    d1, d2, r = Q1 - P1, Q2 - P2, P1 - P2
    a = np.einsum("...i,...i->...", d1, d1)
    e = np.einsum("...i,...i->...", d2, d2)
    b = np.einsum("...i,...i->...", d1, d2)
    c = np.einsum("...i,...i->...", d1, r)
    f = np.einsum("...i,...i->...", d2, r)
    denominator = a * e - b * b
    parallel = denominator <= 1e-12 * a * e
    s = np.where(parallel, 0.0, np.clip((b * f - c * e) / np.where(parallel, 1.0, denominator), 0.0, 1.0))
    t = (b * s + f) / e
    s = np.where(t < 0.0, np.clip(-c / a, 0.0, 1.0), np.where(t > 1.0, np.clip((b - c) / a, 0.0, 1.0), s))
    t = np.clip(t, 0.0, 1.0)
    gap = P1 + d1 * s[..., None] - P2 - d2 * t[..., None]
    return np.sqrt(np.einsum("...i,...i->...", gap, gap))


def _point_box_distances(P, lower, upper) -> np.ndarray:
    """Distances from points (..., 3) to an axis-aligned box (0 inside)."""
    outside = np.maximum(np.maximum(lower - P, P - upper), 0.0)
    return np.sqrt(np.einsum("...i,...i->...", outside, outside))


def box_box_separation(p, R, half, o: Obstacle) -> np.ndarray:
    """The exact distance between the object (centres p (n, 3), rotations R
    (n, 3, 3)) and box o, for poses where they are apart (see the module doc)."""
    half = np.asarray(half, float)
    lo, hi = o.center - o.half_size, o.center + o.half_size
    corners_W = p[:, None, :] + np.einsum("nij,cj->nci", R, box_corners(half))
    own = _point_box_distances(corners_W, lo, hi).min(axis=1)
    theirs_O = np.einsum("nji,ncj->nci", R, box_corners(o.half_size)[None, :, :] + o.center - p[:, None, :])
    other = _point_box_distances(theirs_O, -half, half).min(axis=1)
    edges_O = box_edges(half)
    edges_W = p[:, None, None, :] + np.einsum("nij,ekj->neki", R, edges_O)  # (n, 12, 2, 3)
    box = box_edges(o.half_size) + o.center  # (12, 2, 3)
    edge = segment_distances(edges_W[:, :, None, 0], edges_W[:, :, None, 1],
                             box[None, None, :, 0], box[None, None, :, 1]).min(axis=(1, 2))
    return np.minimum(np.minimum(own, other), edge)


def box_signed_distances(S: np.ndarray, half, o: Obstacle) -> np.ndarray:
    """Signed distance of the object at poses S (n, >= 6) to box o, (n,), m."""
    S = np.atleast_2d(np.asarray(S, float))
    out = np.empty(len(S))
    for start in range(0, len(S), _CHUNK):
        chunk = S[start:start + _CHUNK]
        R = rotation_matrices(chunk[:, 3:6])
        gap = separating_axis_gaps(chunk, R, np.asarray(half, float), o)[0]
        apart = gap > 0.0
        value = gap.copy()  # overlapping: minus the smallest overlap
        if np.any(apart):
            value[apart] = box_box_separation(chunk[apart, 0:3], R[apart], half, o)
        out[start:start + len(chunk)] = value
    return out


def wall_signed_distances(S: np.ndarray, half, o: Obstacle) -> np.ndarray:
    """Signed distance of the object at poses S to wall o (n,), m: minus the
    depth of its deepest corner past the wall's plane."""
    S = np.atleast_2d(np.asarray(S, float))
    corners = S[:, None, 0:3] + np.einsum("nij,cj->nci", rotation_matrices(S[:, 3:6]), box_corners(half))
    return -np.max((corners - o.point) @ o.normal, axis=1)


def workspace_margins(S: np.ndarray, half, lower, upper) -> np.ndarray:
    """How far the object at poses S is inside the workspace box [lower,
    upper] (n,), m: its corners' smallest distance to a face; < 0 outside,
    minus the farthest corner's excursion past a face."""
    S = np.atleast_2d(np.asarray(S, float))
    corners = S[:, None, 0:3] + np.einsum("nij,cj->nci", rotation_matrices(S[:, 3:6]), box_corners(half))
    lower, upper = np.asarray(lower, float), np.asarray(upper, float)
    return np.minimum(corners - lower, upper - corners).min(axis=(1, 2))


def signed_distances(S: np.ndarray, half, o: Obstacle) -> np.ndarray:
    """Signed distance of the object at poses S (n, >= 6) to obstacle o, (n,), m."""
    return box_signed_distances(S, half, o) if o.kind == "box" else wall_signed_distances(S, half, o)
