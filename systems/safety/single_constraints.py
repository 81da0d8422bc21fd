"""Each robot-known constraint alone (a workspace face, a wall, a box along
its best separating axis), with its braking barrier against the worst push
along it: the campaign's push directions and its judge of whether a single
violated constraint was preventable. The safety filter does not use these
(it keeps every constraint at once: ``docs/safety.md``)."""

import dataclasses as dc

import numpy as np

from cotransport.systems.model import (box_corners, box_separation_and_gradient, rotation_matrices_and_partials,
                                       rotation_matrix_WB)


@dc.dataclass(frozen=True)
class Constraint:
    """One robot-known constraint seen alone along a direction n."""

    label: str
    n: np.ndarray  # (3,) unit, W, from the object toward the obstacle
    gap: float  # the object's gap along n, m
    barrier: float  # the gap less the margin and the stop against the worst push along n, m
    preventable: bool  # U^r can out-brake U^h along n


def barrier_constraints(settings, S: np.ndarray) -> list:
    """Each workspace face, robot-known wall and robot-known box alone (a box
    along its best separating axis), with the braking barrier along n of a
    robot that brakes along n as hard as U^r allows against U^h's worst push
    along it; ``settings``: the filter's ``BarrierSettings``."""
    s = settings
    R = rotation_matrix_WB(S[3:6])
    corners = S[0:3] + box_corners(s.half_size) @ R.T
    lo, hi = corners.min(axis=0), corners.max(axis=0)
    eye = np.eye(3)
    directions = []
    if s.workspace_lower is not None:
        for i in range(3):
            directions.append((f"workspace_{'xyz'[i]}+", eye[i], float(s.workspace_upper[i] - hi[i])))
            directions.append((f"workspace_{'xyz'[i]}-", -eye[i], float(lo[i] - s.workspace_lower[i])))
    for o in s.walls:
        directions.append((o.name, o.normal, -float(np.max((corners - o.point) @ o.normal))))
    if s.boxes:
        Rb, dRb = rotation_matrices_and_partials(S[None, 3:6])
    for o in s.boxes:
        gap, _, axis = box_separation_and_gradient(S[None], s.half_size, o, dRb, Rb)
        n = -axis[0] / max(np.linalg.norm(axis[0]), 1e-12)
        directions.append((o.name, n, float(gap[0])))
    v_W = R @ S[6:9]
    out = []
    for label, n, gap in directions:
        n_abs = np.abs(n)
        a_b = (float(n_abs @ (s.u_r_max[0:3] - s.u_h_max[0:3])) - s.mass * float(s.gravity_W @ n)) / s.mass
        approach = max(float(n @ v_W), 0.0)
        if a_b <= 0:
            barrier = -np.inf if approach > 0 else gap - s.margin
        else:
            barrier = gap - s.margin - approach ** 2 / (2 * a_b)
        out.append(Constraint(label, np.asarray(n, float), gap, barrier, a_b > 0))
    return out
