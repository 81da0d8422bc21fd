"""Z-Y-X (roll-pitch-yaw) rotations of the object, one state or many at once.

``R_WB = Rz(yaw) Ry(pitch) Rx(roll)``: Drake's ``RollPitchYaw`` convention.
The single-state function is Drake's own (``RollPitchYaw_[T]``, for float,
AutoDiffXd and symbolic Expression); the batched one, with the partials the
MPC linearises with, is written out here because Drake has no batched form,
and is tested against ``RollPitchYaw`` and finite differences
(``tests/test_rotations.py``).
"""

from __future__ import annotations

import numpy as np
from pydrake.autodiffutils import AutoDiffXd
from pydrake.math import RollPitchYaw, RollPitchYaw_
from pydrake.symbolic import Expression


def rotation_matrix_WB(rpy) -> np.ndarray:
    """R_WB of Z-Y-X angles (roll, pitch, yaw) as a 3×3 array, for float,
    AutoDiffXd or Expression entries."""
    rpy = np.asarray(rpy)
    if rpy.dtype != object:
        # Drake returns Eigen's column-major layout; row-major keeps the
        # products R @ v on numpy's usual path (the same sums in the same order).
        return np.ascontiguousarray(RollPitchYaw(rpy.astype(float)).ToRotationMatrix().matrix())
    scalar = AutoDiffXd if any(isinstance(a, AutoDiffXd) for a in rpy) else Expression
    return RollPitchYaw_[scalar](rpy).ToRotationMatrix().matrix()


def rotation_matrices_and_partials(rpy: np.ndarray):
    """R_WB for n angle triples at once, and its partials with respect to
    roll, pitch and yaw.

    Args:
        rpy: (n, 3) roll, pitch, yaw, rad.
    Returns:
        (R (n, 3, 3), (dR/droll, dR/dpitch, dR/dyaw), each (n, 3, 3)).
    """
    cr, sr = np.cos(rpy[:, 0]), np.sin(rpy[:, 0])
    cp, sp = np.cos(rpy[:, 1]), np.sin(rpy[:, 1])
    cy, sy = np.cos(rpy[:, 2]), np.sin(rpy[:, 2])
    n = rpy.shape[0]
    R = np.empty((n, 3, 3))
    R[:, 0, 0], R[:, 0, 1], R[:, 0, 2] = cy * cp, cy * sp * sr - sy * cr, cy * sp * cr + sy * sr
    R[:, 1, 0], R[:, 1, 1], R[:, 1, 2] = sy * cp, sy * sp * sr + cy * cr, sy * sp * cr - cy * sr
    R[:, 2, 0], R[:, 2, 1], R[:, 2, 2] = -sp, cp * sr, cp * cr
    d_roll = np.zeros((n, 3, 3))
    d_roll[:, 0, 1], d_roll[:, 0, 2] = cy * sp * cr + sy * sr, -cy * sp * sr + sy * cr
    d_roll[:, 1, 1], d_roll[:, 1, 2] = sy * sp * cr - cy * sr, -sy * sp * sr - cy * cr
    d_roll[:, 2, 1], d_roll[:, 2, 2] = cp * cr, -cp * sr
    d_pitch = np.empty((n, 3, 3))
    d_pitch[:, 0, 0], d_pitch[:, 0, 1], d_pitch[:, 0, 2] = -cy * sp, cy * cp * sr, cy * cp * cr
    d_pitch[:, 1, 0], d_pitch[:, 1, 1], d_pitch[:, 1, 2] = -sy * sp, sy * cp * sr, sy * cp * cr
    d_pitch[:, 2, 0], d_pitch[:, 2, 1], d_pitch[:, 2, 2] = -cp, -sp * sr, -sp * cr
    d_yaw = np.zeros((n, 3, 3))
    d_yaw[:, 0, :] = -R[:, 1, :]
    d_yaw[:, 1, :] = R[:, 0, :]
    return R, (d_roll, d_pitch, d_yaw)


def rotation_matrices(rpy: np.ndarray) -> np.ndarray:
    """R_WB for n angle triples, (n, 3, 3)."""
    return rotation_matrices_and_partials(rpy)[0]
