"""The human's route: where it wants the object to go, around what it sees and has felt.

Routes are waypoints in W (m) from ``route_over_boxes`` (over or under each
box in the way, keeping ``ROUTE_CLEARANCE_M``); a *felt* box is what a held
push tells the human stopped it (``docs/human.md``, *Change of mind*).
"""

import numpy as np

from cotransport.systems.humans.base import HumanTask
from cotransport.systems.model import Obstacle, rotation_matrix_WB, route_over_boxes

LOOKAHEAD_M = 0.15  # pure pursuit's carrot, ahead along the route
ROUTE_CLEARANCE_M = 0.08  # the clearance a person keeps from what they see
FELT_CAPACITY = 4  # felt boxes remembered (the oldest is forgotten first)
FELT_DEPTH_M = 0.05
FELT_SCALE = 2.0  # the felt box's cross-section, in the object's


def plan_waypoints(task: HumanTask, start=None, felt=()) -> np.ndarray:
    """The human's route: ``start`` (default: the task's), over or under each
    seen box in the way and each ``felt`` box, its goal. A felt box within
    the route's clearance of the goal is left out (being stopped just short
    of its goal does not tell a person the goal itself is blocked)."""
    goal = np.asarray(task.goal_xyz, float)
    reach = np.asarray(task.half_size, float) + ROUTE_CLEARANCE_M
    felt = [o for o in felt if not np.all(np.abs(goal - o.center) < o.half_size + reach)]
    return route_over_boxes(task.start[0:3] if start is None else start, task.goal_xyz,
                            [o for o in task.seen.all if o.kind == "box"] + felt, task.half_size,
                            margin=ROUTE_CLEARANCE_M)


def felt_box(S, half_size, push) -> Obstacle:
    """What stopped a push ``push`` (N, W) of the object at S: a box just
    ahead of its world-aligned bounding box along the push's main axis,
    ``FELT_SCALE`` times its cross-section, ``FELT_DEPTH_M`` deep."""
    R = rotation_matrix_WB(S[3:6])
    extent = np.abs(R) @ np.asarray(half_size, float)
    axis = int(np.argmax(np.abs(push)))
    sign = 1.0 if push[axis] >= 0 else -1.0
    center, half = np.array(S[0:3], float), FELT_SCALE * extent
    center[axis] += sign * (extent[axis] + 0.5 * FELT_DEPTH_M)
    half[axis] = 0.5 * FELT_DEPTH_M
    return Obstacle(name="felt", kind="box", known_by="human", center=center, half_size=half)


def route_summary(points: np.ndarray):
    """(waypoints, segments, lengths, arc length at each waypoint)."""
    segments = np.diff(points, axis=0)
    lengths = np.linalg.norm(segments, axis=1)
    return points, segments, lengths, np.concatenate([[0.0], np.cumsum(lengths)])


def pursuit(p, route):
    """The point ``LOOKAHEAD_M`` ahead of p's projection on the route, the
    route's direction there, and the route length left after p."""
    points, seg, lengths, along = route
    best = (np.inf, 0, 0.0)
    for k, (a, v, L) in enumerate(zip(points[:-1], seg, lengths)):
        t = 0.0 if L < 1e-12 else float(np.clip((p - a) @ v / L**2, 0.0, 1.0))
        dist = np.linalg.norm(a + t * v - p)
        if dist < best[0]:
            best = (dist, k, t)
    _, k, t = best
    s_here = along[k] + t * lengths[k]
    s_carrot = min(s_here + LOOKAHEAD_M, along[-1])
    m = int(np.clip(np.searchsorted(along, s_carrot, side="right") - 1, 0, len(lengths) - 1))
    frac = 0.0 if lengths[m] < 1e-12 else (s_carrot - along[m]) / lengths[m]
    carrot = points[m] + frac * seg[m]
    tangent = seg[m] / max(lengths[m], 1e-12)
    return carrot, tangent, along[-1] - s_here
