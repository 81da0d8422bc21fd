"""The numpy references of the MPC's compiled kernels (systems/mpc/kernels.py),
for the tests that check the kernels against them: the same rows, written
with numpy's array operations."""

import numpy as np

from cotransport.systems.mpc.settings import MpcSettings
from cotransport.systems.obstacles import box_separation_and_gradient
from cotransport.systems.rotations import rotation_matrices_and_partials


def obstacle_rows(settings: MpcSettings, x_bar: np.ndarray):
    """The numpy reference of systems/mpc/terms.py:obstacle_rows. Linearised obstacle constraints a_r' S_k + slack >= lb_r at the predicted states.

    Walls and workspace faces: for every stage the ``rows_per_stage``
    (sample point, half-space) pairs of smallest distance on x_bar closer than
    ``activation_distance_m``, n' P_i(S_k) >= n' q + margin linearised in S_k
    (exact for a half-space: the corners are sample points). Boxes: one row
    per (stage, box), the separation along the best separating axis at x_bar
    (:func:`box_separation_and_gradient`) >= margin, linearised with the axis
    held, so that a panel thinner than the points' spacing is kept out too.
    Returns (a (N, R, 12), lb (N, R)) with R = ``obstacle_rows_per_stage``;
    unused rows have a = 0 and lb = -inf.
    """
    s = settings
    N, R_points = x_bar.shape[0], s.rows_per_stage
    a_full = np.zeros((N, s.obstacle_rows_per_stage, 12))
    lb_full = np.full((N, s.obstacle_rows_per_stage), -np.inf)
    Rm, dR = rotation_matrices_and_partials(x_bar[:, 3:6])
    if len(s.half_spaces):
        points_O = s.sample_points_O
        P = x_bar[:, None, 0:3] + np.einsum("kij,mj->kmi", Rm, points_O)  # (N, m, 3)
        m = P.shape[1]
        d, q, n = s.half_spaces.distances(P.reshape(-1, 3))
        n_obs = d.shape[1]
        d, q, n = d.reshape(N, m * n_obs), q.reshape(N, m * n_obs, 3), n.reshape(N, m * n_obs, 3)
        # dP_i/dS = [I, dR/droll r_i, dR/dpitch r_i, dR/dyaw r_i, 0] for each point
        dP_drpy = np.stack([np.einsum("kij,mj->kmi", dR[a], points_O) for a in range(3)], axis=-1)
        R = min(R_points, m * n_obs)
        order = np.argsort(d, axis=1, kind="stable")[:, :R]
        stage = np.repeat(np.arange(N), R)
        pair = order.ravel()
        point = pair // n_obs
        normal = n[stage, pair]
        a = np.zeros((N * R, 12))
        a[:, 0:3] = normal
        a[:, 3:6] = np.einsum("ri,rij->rj", normal, dP_drpy[stage, point])
        lb = (s.safety_margin + np.einsum("ri,ri->r", normal, q[stage, pair] - P[stage, point])
              + np.einsum("ri,ri->r", a, x_bar[stage]))
        unused = d[stage, pair] > s.activation_distance_m
        a[unused], lb[unused] = 0.0, -np.inf
        a_full[:, :R], lb_full[:, :R] = a.reshape(N, R, 12), lb.reshape(N, R)
    for j, box in enumerate(s.boxes):
        g, gradient, _ = box_separation_and_gradient(x_bar, s.half_size, box, dR, Rm)
        used = g <= s.activation_distance_m
        column = R_points + j
        a_full[used, column] = gradient[used]
        lb_full[used, column] = (s.safety_margin - g + np.einsum("ki,ki->k", gradient, x_bar))[used]
    return a_full, lb_full


def speed_rows(x_bar: np.ndarray):
    """(v_W, w_B) of the predicted states linearised: J_k S_k + offset_k.
    Returns (J (N, 6, 12), offset (N, 6)); v_W = R v_B, so turning the body
    does not buy speed."""
    N = x_bar.shape[0]
    Rm, dR = rotation_matrices_and_partials(x_bar[:, 3:6])
    v_B = x_bar[:, 6:9]
    J = np.zeros((N, 6, 12))
    for a in range(3):
        J[:, 0:3, 3 + a] = np.einsum("kij,kj->ki", dR[a], v_B)
    J[:, 0:3, 6:9] = Rm
    J[:, 3:6, 9:12] = np.eye(3)
    value = np.concatenate([np.einsum("kij,kj->ki", Rm, v_B), x_bar[:, 9:12]], axis=1)
    return J, value - np.einsum("kai,ki->ka", J, x_bar)
