"""The rotations module against Drake's RollPitchYaw and finite differences."""

import numpy as np
from pydrake.autodiffutils import AutoDiffXd, ExtractGradient, InitializeAutoDiff
from pydrake.math import RollPitchYaw

from cotransport.systems.model.object_dynamics import RigidBodyParameters, continuous_dynamics
from cotransport.systems.model.rotations import rotation_matrices_and_partials, rotation_matrix_WB


def _angles(n, seed=0):
    return np.random.default_rng(seed).uniform([-np.pi, -1.5, -np.pi], [np.pi, 1.5, np.pi], (n, 3))


def test_the_batched_rotations_are_drakes_roll_pitch_yaw():
    rpy = _angles(300)
    R, _ = rotation_matrices_and_partials(rpy)
    for k in range(len(rpy)):
        np.testing.assert_array_equal(R[k], RollPitchYaw(rpy[k]).ToRotationMatrix().matrix())
        np.testing.assert_array_equal(R[k], rotation_matrix_WB(rpy[k]))
    # Row-major, as numpy's own arrays: products with it sum in the same order.
    assert rotation_matrix_WB(rpy[0]).flags.c_contiguous


def test_the_partials_match_central_differences():
    rpy = _angles(50, seed=1)
    _, dR = rotation_matrices_and_partials(rpy)
    h = 1e-6
    for a in range(3):
        step = np.zeros(3)
        step[a] = h
        numeric = (rotation_matrices_and_partials(rpy + step)[0]
                   - rotation_matrices_and_partials(rpy - step)[0]) / (2 * h)
        np.testing.assert_allclose(dR[a], numeric, atol=1e-8)


def test_the_single_rotation_carries_autodiff_derivatives():
    rpy = np.array([0.3, -0.4, 1.1])
    R = rotation_matrix_WB(InitializeAutoDiff(rpy).ravel())
    _, dR = rotation_matrices_and_partials(rpy[None])
    for i in range(3):
        for j in range(3):
            np.testing.assert_allclose(R[i, j].derivatives(), [dR[a][0, i, j] for a in range(3)], atol=1e-14)
    assert isinstance(R[0, 0], AutoDiffXd)


def test_the_euler_rates_are_drakes_within_rounding():
    params = RigidBodyParameters(2.0, (0.1, 0.2, 0.3))
    rng = np.random.default_rng(2)
    for rpy in _angles(200, seed=3):
        S = np.concatenate([[0, 0, 0], rpy, rng.normal(size=3), rng.normal(size=3)])
        rates = continuous_dynamics(S, np.zeros(6), params)[3:6]
        drake = RollPitchYaw(rpy).CalcRpyDtFromAngularVelocityInChild(S[9:12])
        np.testing.assert_allclose(rates, drake, rtol=1e-12, atol=1e-12)
    gradient = ExtractGradient(continuous_dynamics(InitializeAutoDiff(S).ravel(), np.zeros(6), params))
    assert gradient.shape == (12, 12) and np.all(np.isfinite(gradient))


def test_the_one_compiled_rotation_is_the_python_face_bit_for_bit():
    """The compiled rotation every jitted caller uses (the planner's rows, the
    safety filter's decision: systems/model/kernels.py) is the numpy face's,
    partials included, to the last bit."""
    from cotransport.systems.model.kernels import rotation_and_partials, rotation_matrix
    rpy = np.vstack([_angles(2000, seed=4), np.random.default_rng(5).uniform(-1e3, 1e3, (200, 3))])
    R_batched, dR_batched = rotation_matrices_and_partials(rpy)
    R, dR = np.empty((3, 3)), np.empty((3, 3, 3))
    for k in range(len(rpy)):
        rotation_and_partials(rpy[k, 0], rpy[k, 1], rpy[k, 2], R, dR)
        np.testing.assert_array_equal(R, R_batched[k])
        for a in range(3):
            np.testing.assert_array_equal(dR[a], dR_batched[a][k])
        np.testing.assert_array_equal(rotation_matrix(rpy[k, 0], rpy[k, 1], rpy[k, 2]), R_batched[k])
