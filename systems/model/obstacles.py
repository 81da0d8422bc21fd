"""Obstacle geometry shared by the planner, the arbiter, the human and the summaries.

Obstacles are axis-aligned boxes and half-space walls in the world frame W.
A wall is the region {x : n·(x - point) >= 0}: its ``normal`` n points from
the free side into the wall. The object is the box of half-sizes ``half`` at
pose S (position and Z-Y-X angles, see object_dynamics).

Two kinds of query:

* exact, for judging a run: :func:`object_box_penetration` (the separating
  axis test for box against box, the deepest corner for a wall) is > 0 exactly
  when the object overlaps the obstacle;
* on sample points, for planning and clearance: distances from points on the
  object's surface (corners, edge midpoints, face centres, and optionally a
  denser grid) to the obstacles, each with the closest obstacle point and the
  outward normal there, so that a planner can keep the point on the free side
  of the tangent plane.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from cotransport.systems.model.rotations import rotation_matrices_and_partials, rotation_matrix_WB


@dataclass(frozen=True)
class Obstacle:
    name: str
    kind: str  # "box" or "wall"
    known_by: str  # "human", "robot" or "both"
    center: np.ndarray = field(default_factory=lambda: np.zeros(3))  # box
    half_size: np.ndarray = field(default_factory=lambda: np.zeros(3))  # box
    point: np.ndarray = field(default_factory=lambda: np.zeros(3))  # wall
    normal: np.ndarray = field(default_factory=lambda: np.array([0.0, 0.0, 1.0]))  # wall, unit

    def known_to(self, who: str) -> bool:
        return self.known_by in (who, "both")


class ObstacleSet:
    """A list of obstacles with vectorised distance queries."""

    def __init__(self, obstacles: list[Obstacle], workspace_lower=None, workspace_upper=None):
        self.all = list(obstacles)
        self.workspace_lower = None if workspace_lower is None else np.asarray(workspace_lower, float)
        self.workspace_upper = None if workspace_upper is None else np.asarray(workspace_upper, float)

    def known_to(self, who: str) -> "ObstacleSet":
        return ObstacleSet([o for o in self.all if o.known_to(who)],
                           self.workspace_lower, self.workspace_upper)

    def __len__(self) -> int:
        return len(self.all)

    def workspace_violation(self, S, half) -> float:
        """How far (m) the object's farthest corner is outside the workspace (<= 0 inside)."""
        if self.workspace_lower is None:
            return -np.inf
        corners = object_points_W(S, box_corners(half))
        return float(max(np.max(self.workspace_lower - corners),
                         np.max(corners - self.workspace_upper)))

    def workspace_walls(self) -> list[Obstacle]:
        """The workspace's six faces as walls (the outside is the obstacle)."""
        walls = []
        if self.workspace_lower is None:
            return walls
        for axis in range(3):
            for sign, bound in ((-1.0, self.workspace_lower), (1.0, self.workspace_upper)):
                n = np.zeros(3)
                n[axis] = sign
                p = np.zeros(3)
                p[axis] = bound[axis]
                walls.append(Obstacle(f"workspace_{'xyz'[axis]}{'-' if sign < 0 else '+'}",
                                      "wall", "both", point=p, normal=n))
        return walls

    def distances(self, points_W: np.ndarray):
        """Signed distances from points to each obstacle.

        Args:
            points_W: (m, 3).
        Returns:
            (d (m, k), closest (m, k, 3), outward_normal (m, k, 3)) for the k
            obstacles: d < 0 inside, closest the nearest boundary point, the
            normal pointing from the obstacle to the free side.
        """
        m, k = points_W.shape[0], len(self.all)
        d = np.empty((m, k))
        q = np.empty((m, k, 3))
        nrm = np.empty((m, k, 3))
        for j, o in enumerate(self.all):
            d[:, j], q[:, j], nrm[:, j] = _point_obstacle(points_W, o)
        return d, q, nrm


def _point_obstacle(P: np.ndarray, o: Obstacle):
    if o.kind == "wall":
        depth = (P - o.point) @ o.normal  # > 0 inside the wall
        q = P - depth[:, None] * o.normal
        return -depth, q, np.broadcast_to(-o.normal, P.shape).copy()
    lo, hi = o.center - o.half_size, o.center + o.half_size
    q = np.clip(P, lo, hi)
    diff = P - q
    dist = np.linalg.norm(diff, axis=1)
    outside = dist > 1e-12
    nrm = np.zeros_like(P)
    nrm[outside] = diff[outside] / dist[outside, None]
    d = dist.copy()
    if np.any(~outside):
        Pin = P[~outside]
        gaps = np.concatenate([Pin - lo, hi - Pin], axis=1)  # distance to each face
        face = np.argmin(gaps, axis=1)
        depth = gaps[np.arange(len(face)), face]
        axis = face % 3
        sign = np.where(face < 3, -1.0, 1.0)
        n_in = np.zeros_like(Pin)
        n_in[np.arange(len(face)), axis] = sign
        q_in = Pin.copy()
        q_in[np.arange(len(face)), axis] = np.where(face < 3, lo[axis], hi[axis])
        d[~outside], q[~outside], nrm[~outside] = -depth, q_in, n_in
    return d, q, nrm


def box_corners(half) -> np.ndarray:
    """The 8 corners of a box of half-sizes ``half``, in its own frame (8, 3)."""
    s = np.array([[i, j, k] for i in (-1, 1) for j in (-1, 1) for k in (-1, 1)], float)
    return s * np.asarray(half, float)


def object_surface_points(half, per_edge: int = 3) -> np.ndarray:
    """Points on the object's surface in O: a grid of ``per_edge`` points along
    every edge direction on every face (per_edge = 3: corners, edge midpoints
    and face centres, 26 points)."""
    t = np.linspace(-1.0, 1.0, per_edge)
    grid = np.array([[a, b, c] for a in t for b in t for c in t])
    on_surface = np.any(np.isclose(np.abs(grid), 1.0), axis=1)
    return grid[on_surface] * np.asarray(half, float)


def object_points_W(S, points_O: np.ndarray) -> np.ndarray:
    """Sample points of the object at pose S, in W (m, 3)."""
    R = rotation_matrix_WB(np.asarray(S[3:6], float))
    return np.asarray(S[0:3], float) + points_O @ R.T


def object_box_penetrations(S: np.ndarray, half, o: Obstacle) -> np.ndarray:
    """:func:`object_box_penetration` for many states at once: S (n, 12) -> (n,)."""
    S = np.atleast_2d(np.asarray(S, float))
    R, _ = rotation_matrices_and_partials(S[:, 3:6])  # (n, 3, 3), columns are the body axes
    p = S[:, 0:3]
    a = np.asarray(half, float)
    if o.kind == "wall":
        corners = p[:, None, :] + np.einsum("nij,cj->nci", R, box_corners(a))
        return np.max((corners - o.point) @ o.normal, axis=1)
    return -separating_axis_gaps(S, R, a, o)[0]


def separating_axis_gaps(S: np.ndarray, R: np.ndarray, half: np.ndarray, o: Obstacle):
    """The object's gap to a box along the best of the 15 separating axes
    (3 body axes, 3 world axes, their 9 cross products), and that axis.

    Returns (gap (n,), unit axis L (n, 3), L·(p - c) (n,), L·R_j (n, 3)).
    """
    body = np.swapaxes(R, 1, 2)  # (n, 3 axes, 3)
    world = np.broadcast_to(np.eye(3), body.shape)
    crosses = np.cross(body[:, :, None, :], np.eye(3)[None, None, :, :]).reshape(-1, 9, 3)
    axes = np.concatenate([body, world, crosses], axis=1)  # (n, 15, 3); a cross product of parallel axes is 0
    norm = np.linalg.norm(axes, axis=2)
    usable = norm > 1e-6
    L = axes / np.where(usable, norm, 1.0)[:, :, None]
    along = np.einsum("nki,ni->nk", L, S[:, 0:3] - o.center)
    LR = np.einsum("nki,nij->nkj", L, R)  # L·R_j for body axis j
    gap = np.abs(along) - np.abs(LR) @ half - np.abs(L) @ o.half_size
    best = np.argmax(np.where(usable, gap, -np.inf), axis=1)
    rows = np.arange(len(S))
    return gap[rows, best], L[rows, best], along[rows, best], LR[rows, best]


def box_separation_and_gradient(S: np.ndarray, half, o: Obstacle, dR: tuple, R: np.ndarray):
    """The object's separation from a box along its best separating axis, and
    the gradient of that separation in S with the axis held fixed.

    For a fixed unit direction L in W, with sigma the side the object is on,
    g(S) = sigma L·(p - c) - sum_i a_i |L·R_i| - sum_j b_j |L_j| is a lower
    bound on the distance between the object and the box (> 0 iff separated
    along L). L is the one of the 15 SAT axes that maximises g at S. Unlike
    constraints on sample points, g >= margin also holds against a panel
    thinner than the spacing of the points.

    Args:
        S: (n, 12); half: the object's half-sizes; o: a box; R, dR: rotations
        of S and their partials in roll, pitch, yaw (n×3×3 each).
    Returns:
        (g (n,), dg/dS (n, 12), the signed axis sigma L (n, 3)).
    """
    a = np.asarray(half, float)
    g, Lb, along, LRb = separating_axis_gaps(S, R, a, o)
    sigma = np.sign(along)
    gradient = np.zeros((len(S), 12))
    gradient[:, 0:3] = sigma[:, None] * Lb
    for angle in range(3):
        d_LR = np.einsum("ni,nij->nj", Lb, dR[angle])
        gradient[:, 3 + angle] = -np.einsum("nj,nj->n", np.sign(LRb) * a, d_LR)
    return g, gradient, Lb * sigma[:, None]


def separation_along(S: np.ndarray, half, o: Obstacle, direction: np.ndarray) -> np.ndarray:
    """g(S) of :func:`box_separation_and_gradient` for fixed signed unit
    directions (n, 3) in W (the object on their positive side)."""
    R, _ = rotation_matrices_and_partials(S[:, 3:6])
    LR = np.einsum("ni,nij->nj", direction, R)
    return (np.einsum("ni,ni->n", direction, S[:, 0:3] - o.center) - np.abs(LR) @ np.asarray(half, float)
            - np.abs(direction) @ o.half_size)


def object_box_penetration(S, half, o: Obstacle) -> float:
    """Exact overlap test of the object at S with one obstacle.

    Returns the penetration depth (m, > 0 when they overlap). A value <= 0 is
    minus a lower bound on their distance (the separating axis gap for boxes,
    exact for walls). See :func:`object_box_penetrations` for many states.
    """
    return float(object_box_penetrations(np.asarray(S, float)[None, :], half, o)[0])


# Detours whose lengths differ by at most this are a tie, m (route_over_boxes).
ROUTE_TIE_M = 1e-3


def route_over_boxes(start, goal, boxes: list[Obstacle], half_size, margin: float = 0.05,
                     z_range=(0.1, np.inf), shrink_near_goal: bool = False) -> np.ndarray:
    """A route for the object's centre from start to goal over (or under) boxes.

    The boxes that the straight path would sweep the object (half-sizes
    ``half_size``, axis-aligned, plus ``margin``) through are grouped where
    their shadows on the path overlap (or lie closer than the object's
    length apart); each group gets two via points, where the object enters
    and leaves the group's shadow, at one height that clears every box of the
    group: above the highest top or below the lowest bottom, whichever is the
    shorter detour within ``z_range``. A group with neither is left to the
    local planner. With ``shrink_near_goal`` (for a route planned again at
    every tick, whose goal must not lie in a shadow: every path to it would
    end there, and the route from the last leg would lift the object off it
    again) a box closer to the goal than ``margin`` is inflated by half the
    goal's gap to it instead, and one the goal's own bounding box overlaps is
    left to the local planner. Returns (k, 3) waypoints, start first, goal last, in the
    order the path meets them.
    """
    start, goal = np.asarray(start, float), np.asarray(goal, float)
    half = np.asarray(half_size, float)
    direction = goal - start
    length = np.linalg.norm(direction)
    if length < 1e-9:
        return np.array([start, goal])
    shadows = []
    for o in boxes:
        if o.kind != "box":
            continue
        inflation = margin
        if shrink_near_goal:
            goal_gap = float(np.max(np.maximum(o.center - o.half_size - half - goal,
                                               goal - o.center - o.half_size - half)))
            if goal_gap <= 0:
                continue
            inflation = min(margin, 0.5 * goal_gap)
        lo, hi = o.center - o.half_size - half - inflation, o.center + o.half_size + half + inflation
        hit = segment_box_interval(start, goal, lo, hi)
        if hit is not None:
            shadows.append((hit[0], hit[1], hi[2], lo[2]))  # t_in, t_out, over, under
    gap = 2.0 * float(np.max(half)) / length  # closer than the object's length: one detour
    groups = []
    for t_in, t_out, over, under in sorted(shadows):
        if groups and t_in <= groups[-1][1] + gap:
            g = groups[-1]
            groups[-1] = (g[0], max(g[1], t_out), max(g[2], over), min(g[3], under))
        else:
            groups.append((t_in, t_out, over, under))
    points = [start]
    for t_in, t_out, over, under in groups:
        candidates = [z for z in (over, under) if z_range[0] <= z <= z_range[1]]
        if not candidates:
            continue
        # The shorter detour; within ROUTE_TIE_M of a tie the lower one, so that a
        # state a few micrometres off (a measured start, rounding) picks the same.
        cost = [abs(v - start[2]) + abs(v - goal[2]) for v in candidates]
        z = candidates[int(np.argmin(cost))]
        if len(candidates) == 2 and abs(cost[0] - cost[1]) <= ROUTE_TIE_M:
            z = min(candidates)
        for t in (t_in, t_out):
            p = start + t * direction
            points.append(np.array([p[0], p[1], z]))
    points.append(goal)
    return np.array(points)


def segment_box_interval(a, b, lo, hi):
    """The parameter interval [t0, t1] of the segment a + t (b - a) inside the box, or None."""
    t0, t1 = 0.0, 1.0
    d = b - a
    for i in range(3):
        if abs(d[i]) < 1e-12:
            if a[i] < lo[i] or a[i] > hi[i]:
                return None
            continue
        ta, tb = sorted(((lo[i] - a[i]) / d[i], (hi[i] - a[i]) / d[i]))
        t0, t1 = max(t0, ta), min(t1, tb)
        if t0 > t1:
            return None
    return t0, t1
