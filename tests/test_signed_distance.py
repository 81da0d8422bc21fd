"""The one measure of clearance: exact signed distances, and the run's measure between samples."""

import numpy as np
import pytest

from cotransport.diagrams.clearance import interpolate_states, measure_run
from cotransport.systems.model.obstacles import Obstacle, object_box_penetrations
from cotransport.systems.model.signed_distance import (box_signed_distances, segment_distances, wall_signed_distances,
                                                 workspace_margins)

HALF = np.array([0.3, 0.15, 0.05])
CRATE = Obstacle("crate", "box", "both", center=np.array([0.5, 0.5, 0.5]), half_size=np.array([0.1, 0.05, 0.11]))


def _random_poses(n, seed, centre, spread=0.5):
    rng = np.random.default_rng(seed)
    S = np.zeros((n, 12))
    S[:, 0:3] = centre + rng.uniform(-spread, spread, (n, 3))
    S[:, 3:6] = rng.uniform(-np.pi, np.pi, (n, 3)) * np.array([1.0, 0.45, 1.0])
    return S


class _DrakeOracle:
    """Drake's SceneGraph signed distance between the object and one anchored shape."""

    def __init__(self, shape, X_W_shape):
        from pydrake.geometry import Box, GeometryFrame, GeometryInstance, ProximityProperties, SceneGraph
        from pydrake.math import RigidTransform
        self.scene_graph = sg = SceneGraph()
        self.source = sg.RegisterSource("test")
        self.frame = sg.RegisterFrame(self.source, GeometryFrame("object"))
        instances = []
        for body, pose, name in ((Box(*(2 * HALF)), RigidTransform(), "object"), (shape, X_W_shape, "obstacle")):
            g = GeometryInstance(pose, body, name)
            g.set_proximity_properties(ProximityProperties())
            instances.append(g)
        self.object = sg.RegisterGeometry(self.source, self.frame, instances[0])
        self.obstacle = sg.RegisterAnchoredGeometry(self.source, instances[1])
        self.context = sg.CreateDefaultContext()

    def __call__(self, S):
        from pydrake.geometry import FramePoseVector
        from pydrake.math import RigidTransform, RollPitchYaw
        poses = FramePoseVector()
        poses.set_value(self.frame, RigidTransform(RollPitchYaw(S[3:6]), S[0:3]))
        self.scene_graph.get_source_pose_port(self.source).FixValue(self.context, poses)
        query = self.scene_graph.get_query_output_port().Eval(self.context)
        return query.ComputeSignedDistancePairClosestPoints(self.object, self.obstacle).distance


def test_box_signed_distance_matches_drakes_geometry_queries():
    """Oracle: Drake's box-box signed distance (GJK apart, EPA overlapping),
    on random poses of the object around a box, a tenth of them overlapping."""
    from pydrake.geometry import Box
    from pydrake.math import RigidTransform
    oracle = _DrakeOracle(Box(*(2 * CRATE.half_size)), RigidTransform(CRATE.center))
    S = _random_poses(600, 0, CRATE.center)
    mine = box_signed_distances(S, HALF, CRATE)
    theirs = np.array([oracle(s) for s in S])
    assert np.count_nonzero(theirs < 0) > 40 and np.count_nonzero(theirs > 0) > 400
    np.testing.assert_allclose(mine, theirs, atol=1e-6)


def test_wall_signed_distance_matches_drakes_geometry_queries():
    """Oracle: Drake's signed distance to a 20 m box whose face is the wall's
    plane (Drake has no box-half-space query)."""
    from pydrake.geometry import Box, HalfSpace
    from pydrake.math import RigidTransform
    n = np.array([0.3, -0.9, 0.2]) / np.linalg.norm([0.3, -0.9, 0.2])
    wall = Obstacle("wall", "wall", "both", point=np.array([0.1, -0.2, 0.0]), normal=n)
    # HalfSpace.MakePose(normal, point): z along the normal; the box's top face on the plane.
    X = HalfSpace.MakePose(-n, wall.point).multiply(RigidTransform([0.0, 0.0, -10.0]))
    oracle = _DrakeOracle(Box(20.0, 20.0, 20.0), X)
    S = _random_poses(300, 1, wall.point, spread=0.6)
    theirs = np.array([oracle(s) for s in S])
    assert np.count_nonzero(theirs < 0) > 30 and np.count_nonzero(theirs > 0) > 30
    np.testing.assert_allclose(wall_signed_distances(S, HALF, wall), theirs, atol=1e-6)


def test_separation_is_not_the_separating_axis_gap_between_edges_and_corners():
    """Apart, the SAT gap is a lower bound, strict where the closest features
    are two edges or two corners; the exact distance matches a dense sampling
    of both surfaces (which can only overestimate it, by its spacing)."""
    S = np.zeros((1, 12))
    S[0, 0:3] = CRATE.center + CRATE.half_size + HALF + 0.02  # corner to corner, 2 cm on each axis
    exact = box_signed_distances(S, HALF, CRATE)[0]
    gap = -object_box_penetrations(S, HALF, CRATE)[0]
    assert exact == pytest.approx(0.02 * np.sqrt(3), abs=1e-12) and gap == pytest.approx(0.02, abs=1e-12)
    S = _random_poses(30, 3, CRATE.center, spread=0.6)
    S = S[box_signed_distances(S, HALF, CRATE) > 0.01]
    t = np.linspace(-1, 1, 41)
    face = np.array([[a, b] for a in t for b in t])
    surface = np.concatenate([np.insert(face, axis, side, axis=1) for axis in range(3) for side in (-1, 1)])
    strict = 0
    for s in S:
        from cotransport.systems.model.rotations import rotation_matrix_WB
        points = s[0:3] + (surface * HALF) @ rotation_matrix_WB(s[3:6]).T
        outside = np.maximum(np.abs(points - CRATE.center) - CRATE.half_size, 0.0)
        sampled = np.linalg.norm(outside, axis=1).min()
        exact = box_signed_distances(s[None], HALF, CRATE)[0]
        assert exact - 1e-12 <= sampled <= exact + 0.6 / 40
        strict += exact > -object_box_penetrations(s[None], HALF, CRATE)[0] + 1e-3
    assert len(S) > 10 and strict > 0


def test_segment_distance_matches_a_dense_sampling():
    rng = np.random.default_rng(4)
    P1, Q1, P2, Q2 = (rng.uniform(-1, 1, (200, 3)) for _ in range(4))
    Q2[:20] = P2[:20] + (Q1[:20] - P1[:20]) * 0.7  # parallel pairs
    s = np.linspace(0, 1, 401)
    a = P1[:, None] + s[None, :, None] * (Q1 - P1)[:, None]
    b = P2[:, None] + s[None, :, None] * (Q2 - P2)[:, None]
    sampled = np.linalg.norm(a[:, :, None] - b[:, None, :], axis=3).min(axis=(1, 2))
    exact = segment_distances(P1, Q1, P2, Q2)
    assert np.all(exact <= sampled + 1e-12) and np.all(sampled - exact < 0.02)


def test_workspace_margin_is_the_corners_distance_to_the_faces():
    lower, upper = np.array([-0.2, -0.9, 0.05]), np.array([1.2, 0.9, 1.2])
    S = np.zeros((2, 12))
    S[:, 0:3] = [[0.5, 0.0, 0.5], [1.2, 0.0, 0.5]]
    np.testing.assert_allclose(workspace_margins(S, HALF, lower, upper), [0.45 - 0.05, -0.3], atol=1e-12)


def test_a_contact_between_two_samples_is_found():
    """The object rises into a panel and falls back between two samples 12.5 ms
    apart, both clear by 0.3 mm: the rate bound says a contact could hide, the
    interval is refined, and the penetration is found (0.5 mm, to the measure's
    resolution). Only the intervals where a column could hold its minimum are
    refined: the three around the peak, and the first (the floor's smallest margin)."""
    panel = Obstacle("panel", "box", "robot", center=np.array([0.0, 0.0, 0.3]), half_size=np.array([0.6, 0.6, 0.004]))
    t = np.arange(0.0, 0.2, 0.0125)
    peak, a = 0.10625, 40.0  # between two samples
    S = np.zeros((len(t), 12))
    S[:, 2] = 0.2465 - 0.5 * a * (t - peak) ** 2  # the top face peaks 0.5 mm above the panel's bottom
    S[:, 8] = -a * (t - peak)
    geometry = measure_run([panel], HALF, [-2] * 3, [2] * 3, t, S)
    assert geometry.distances[geometry.sampled].min() > 2e-4
    assert geometry.distances.min() == pytest.approx(-5e-4, abs=5e-5)
    refined = geometry.times[~geometry.sampled]
    assert np.all((np.abs(refined - peak) < 0.025) | (refined < t[1]))


def test_interpolation_is_exact_for_a_constant_world_force():
    """Between samples the position is cubic Hermite: exact for the parabola a
    world force held over the interval draws."""
    S0, S1 = np.zeros(12), np.zeros(12)
    S0[3:6] = [0.1, -0.2, 0.3]
    S1[3:6] = S0[3:6]
    from cotransport.systems.model.rotations import rotation_matrix_WB
    R = rotation_matrix_WB(S0[3:6])
    v0, acc, dt = np.array([0.2, -0.1, 0.4]), np.array([3.0, 1.0, -2.0]), 0.0125
    S0[0:3], S1[0:3] = [0.1, 0.2, 0.3], np.array([0.1, 0.2, 0.3]) + v0 * dt + 0.5 * acc * dt ** 2
    S0[6:9], S1[6:9] = R.T @ v0, R.T @ (v0 + acc * dt)
    s = np.linspace(0, 1, 7)
    expected = S0[0:3] + np.outer(s * dt, v0) + 0.5 * np.outer((s * dt) ** 2, acc)
    np.testing.assert_allclose(interpolate_states(S0, S1, dt, s)[:, 0:3], expected, atol=1e-14)


def test_the_compiled_distances_are_the_numpy_ones():
    """distance_kernels (the run's clearance measures with them) against the
    numpy forms, on poses apart from, touching and inside the crate."""
    from cotransport.systems.model import box_separations, pose_rotations, sat_gaps, wall_distances
    from cotransport.systems.model.obstacles import separating_axis_gaps
    from cotransport.systems.model.rotations import rotation_matrices
    from cotransport.systems.model.signed_distance import box_box_separation
    S = _random_poses(3000, 7, CRATE.center, spread=0.4)
    R = pose_rotations(S)
    np.testing.assert_array_equal(R, rotation_matrices(S[:, 3:6]))
    gap = sat_gaps(S, R, HALF, CRATE.center, CRATE.half_size)
    np.testing.assert_allclose(gap, separating_axis_gaps(S, R, HALF, CRATE)[0], rtol=0, atol=1e-12)
    apart = gap > 0
    assert 300 < apart.sum() < 2900  # both sides of contact
    np.testing.assert_allclose(box_separations(S[apart, 0:3], R[apart], HALF, CRATE.center, CRATE.half_size),
                               box_box_separation(S[apart, 0:3], R[apart], HALF, CRATE), rtol=0, atol=1e-12)
    wall = Obstacle("wall", "wall", "robot", point=np.array([0.0, -0.2, 0.0]), normal=np.array([0.6, -0.8, 0.0]))
    np.testing.assert_allclose(wall_distances(S, R, HALF, wall.point, wall.normal),
                               wall_signed_distances(S, HALF, wall), rtol=0, atol=1e-12)
