"""Obstacle geometry: the exact overlap test that judges every run."""

import numpy as np

from cotransport.diagrams.scenario import ObstacleConfig, Scenario
from cotransport.diagrams.settings import obstacle_set
from cotransport.systems.model.obstacles import object_box_penetrations
from cotransport.systems.model.rotations import rotation_matrix_WB


def _obstacles():
    scenario = Scenario()
    scenario.obstacles = [
        ObstacleConfig(name="crate", kind="box", known_by="both", center=[0.1, 0.0, 0.05], size=[0.2, 0.3, 0.1]),
        ObstacleConfig(name="side", kind="wall", known_by="both", point=[0, 0.1, 0], normal=[0, 1, 0])]
    return obstacle_set(scenario).all


def _random_states(n, seed):
    rng = np.random.default_rng(seed)
    S = np.zeros((n, 12))
    S[:, 0:3] = rng.uniform(-0.5, 0.5, (n, 3))
    S[:, 3:6] = rng.uniform(-1.2, 1.2, (n, 3))
    return S


def test_overlap_agrees_with_a_dense_sampling_of_the_object():
    """Oracle: the object overlaps the obstacle iff some point of a fine grid
    of the object's volume lies inside it (away from grazing contact)."""
    half = np.array([0.3, 0.15, 0.05])
    grid = np.stack(np.meshgrid(*[np.linspace(-h, h, 13) for h in half], indexing="ij"), -1).reshape(-1, 3)
    S = _random_states(400, 2)
    checked = 0
    for o in _obstacles():
        depth = object_box_penetrations(S, half, o)
        for s, d in zip(S, depth):
            if abs(d) < 0.01:
                continue  # within a grid cell of touching: the sampling cannot tell
            points = s[0:3] + grid @ rotation_matrix_WB(s[3:6]).T
            if o.kind == "box":
                inside = np.all(np.abs(points - o.center) <= o.half_size, axis=1)
            else:
                inside = (points - o.point) @ o.normal > 0
            assert bool(inside.any()) == (d > 0)
            checked += 1
    assert checked > 300


def test_box_separation_gradient_matches_finite_differences():
    """The row's gradient is that of the separation along the axis it holds."""
    from cotransport.systems.model.rotations import rotation_matrices_and_partials
    from cotransport.systems.model.obstacles import box_separation_and_gradient, separation_along
    half = np.array([0.3, 0.15, 0.05])
    crate = _obstacles()[0]
    S = _random_states(40, 3)
    S[:, 0:3] += np.array([0.0, 0.0, 0.6])  # mostly separated, some overlapping
    R, dR = rotation_matrices_and_partials(S[:, 3:6])
    g, gradient, axis = box_separation_and_gradient(S, half, crate, dR, R)
    np.testing.assert_allclose(g, -object_box_penetrations(S, half, crate), atol=1e-12)  # the best SAT gap
    np.testing.assert_allclose(separation_along(S, half, crate, axis), g, atol=1e-12)
    # |L·R_j| has a kink where the axis is perpendicular to a body axis (a body
    # or cross-product axis always is): there only one-sided derivatives exist.
    smooth = np.all(np.abs(np.einsum("ni,nij->nj", axis, R)) > 1e-6, axis=1)
    assert 5 <= np.count_nonzero(smooth) < len(S)
    h = 1e-7
    for i in range(12):
        e = np.zeros(12)
        e[i] = h
        fd = (separation_along(S + e, half, crate, axis) - separation_along(S - e, half, crate, axis)) / (2 * h)
        np.testing.assert_allclose(gradient[smooth, i], fd[smooth], atol=1e-6)


def test_a_route_past_two_overlapping_boxes_is_one_detour_clear_of_both():
    from cotransport.systems.model.obstacles import route_over_boxes
    scenario = Scenario()
    scenario.obstacles = [
        ObstacleConfig(name="low", kind="box", known_by="both", center=[0.5, 0.2, 0.45], size=[0.8, 0.02, 0.2]),
        ObstacleConfig(name="high", kind="box", known_by="both", center=[0.55, 0.27, 0.5], size=[1.1, 0.02, 0.27])]
    boxes = obstacle_set(scenario).all
    half = np.array([0.3, 0.15, 0.05])
    start, goal = np.array([0.46, -0.13, 0.43]), np.array([0.55, 0.52, 0.53])
    route = route_over_boxes(start, goal, boxes, half, margin=0.03)
    along = (route - start) @ (goal - start)
    assert np.all(np.diff(along) >= 0)  # never back along the path
    for a, b in zip(route[:-1], route[1:]):
        for t in np.linspace(0, 1, 50):
            p = a + t * (b - a)
            for o in boxes:
                overlap = np.all(np.abs(p - o.center) < o.half_size + half)
                assert not overlap, (p, o.name)


def test_a_goal_closer_to_a_box_than_the_margin_is_reached_straight_down_from_above_it():
    """As in seed 0's trial 63: the target lies 1.5 cm beside a box, within
    the route's 5 cm margin. From above the target the way down must be
    free (else every route planned on the way lifts the object back up), and
    from the far side the route still makes its detour, clear of the box."""
    from cotransport.systems.model.obstacles import route_over_boxes
    scenario = Scenario()
    scenario.obstacles = [ObstacleConfig(name="post", kind="box", known_by="robot",
                                         center=[0.6, -0.1, 0.45], size=[0.1, 0.18, 0.25])]
    boxes = obstacle_set(scenario).all
    half = np.array([0.3, 0.15, 0.05])
    goal = np.array([0.6, -0.1 - 0.09 - 0.15 - 0.015, 0.45])  # its +y face 1.5 cm from the post's -y face
    above = goal + [0.0, 0.0, 0.25]
    np.testing.assert_allclose(route_over_boxes(above, goal, boxes, half, margin=0.05, shrink_near_goal=True),
                               [above, goal])
    assert len(route_over_boxes(above, goal, boxes, half, margin=0.05)) == 4  # without: lifted back up
    start = np.array([0.6, 0.35, 0.45])
    route = route_over_boxes(start, goal, boxes, half, margin=0.05, shrink_near_goal=True)
    assert len(route) == 4  # one detour, over or under it
    o = boxes[0]
    for a, b in zip(route[:-1], route[1:]):
        for t in np.linspace(0, 1, 50):
            p = a + t * (b - a)
            assert not np.all(np.abs(p - o.center) < o.half_size + half)


def test_a_detour_within_a_millimetre_of_a_tie_is_the_lower_one_whatever_the_last_micrometres():
    """Fig. 4's panel is as far above the path as below it: the choice fell to
    rounding, and the UR5e as a plant (its measured start 19 um higher) took
    the detour over the panel while its capability was certified under it,
    and the filter held it at the certified region's ceiling for the rest of
    the run. Within ROUTE_TIE_M the lower detour, on either side of the tie."""
    from cotransport.systems.model.obstacles import ROUTE_TIE_M, route_over_boxes
    scenario = Scenario()
    scenario.obstacles = [ObstacleConfig(name="panel", kind="box", known_by="robot", center=[0.55, -0.2, 0.45],
                                         size=[1.2, 0.02, 0.30])]
    boxes = obstacle_set(scenario).all
    half = np.array([0.3, 0.15, 0.05])
    heights = set()
    for dz in (-0.4 * ROUTE_TIE_M, -2e-5, 0.0, 2e-5, 0.4 * ROUTE_TIE_M):
        route = route_over_boxes(np.array([0.55, 0.35, 0.45 + dz]), np.array([0.55, -0.55, 0.45]), boxes, half)
        heights.add(round(float(route[1, 2]), 9))
    assert heights == {0.2}  # under the panel (its bottom 0.30, less the half height and the 5 cm margin)
    route = route_over_boxes(np.array([0.55, 0.35, 0.45 + 2 * ROUTE_TIE_M]), np.array([0.55, -0.55, 0.45]), boxes, half)
    assert route[1, 2] > 0.6  # beyond the tie the shorter detour, over
