"""The terms of problem (2)'s QP at one linearisation point, shared by the
fast (condensed) and the sparse planner: the linearised dynamics, the
obstacle, speed and tilt rows, the stage costs with the convexified I_O term,
the bounds on the first input, and the braking fallback. The step and its
Jacobians come from the model's compiled RK4 step
(:func:`cotransport.systems.model.rk4_with_jacobians`)."""

from __future__ import annotations

import numpy as np
from pydrake.solvers import MathematicalProgram

from cotransport.systems.model import (discrete_step, discrete_step_with_jacobians, rk4_with_jacobians,
                                       rotation_matrices_and_partials, separating_axis_gaps)
from cotransport.systems.mpc import kernels
from cotransport.systems.mpc.settings import BOX_ROWS, MpcSettings, Plan, wrapped_target


def shifted_guess(previous: Plan | None, S: np.ndarray, horizon: int):
    """Linearisation point: the previous plan shifted by one step, from S."""
    if previous is None or not previous.success:
        return np.tile(S, (horizon + 1, 1)), np.zeros((horizon, 6))
    x = np.vstack([S, previous.x[2:], previous.x[-1:]])
    u = np.vstack([previous.u[1:], previous.u[-1:]])
    return x, u


def step_with_jacobians(settings: MpcSettings, x: np.ndarray, u: np.ndarray):
    """f(x, u) and its exact Jacobians for the stages at once: the compiled
    kernel, or near the Euler singularity (and for non-finite states) the
    numpy reference, which raises EulerSingularityError there."""
    if not np.all(np.isfinite(x)) or np.any(np.abs(np.cos(x[:, 4])) < 0.05):
        return discrete_step_with_jacobians(x, u, settings.time_step_s, settings.params)
    p = settings.params
    return rk4_with_jacobians(np.ascontiguousarray(x), np.ascontiguousarray(u), settings.time_step_s, p.mass,
                              np.asarray(p.inertia_diagonal, float), np.asarray(p.gravity_W, float),
                              np.array([p.damping_N_s_per_m, p.rotational_damping_N_m_s_per_rad]))


def linearisation(settings: MpcSettings, S: np.ndarray, previous: Plan | None):
    """The linearisation point (x_bar, u_bar: the previous plan shifted from S)
    and the dynamics around it, x_{k+1} = A_k x_k + B_k u_k + c_k (k = 0..N-1)."""
    s, N = settings, settings.horizon
    x_bar, u_bar = shifted_guess(previous, S, N)
    with np.errstate(over="ignore", invalid="ignore"):
        f, A, B = step_with_jacobians(s, x_bar[:N], u_bar)
    finite = kernels.all_finite(f.ravel()) and kernels.all_finite(A.ravel()) and kernels.all_finite(B.ravel())
    if not finite:
        x_bar, u_bar = shifted_guess(None, S, N)  # a diverged warm start: linearise at S
        f, A, B = step_with_jacobians(s, x_bar[:N], u_bar)
    c = kernels.affine_offsets(f, A, B, np.ascontiguousarray(x_bar[:N]), np.ascontiguousarray(u_bar))
    if not (kernels.all_finite(c.ravel()) and kernels.all_finite(A.ravel()) and kernels.all_finite(B.ravel())):
        raise FloatingPointError("the linearised dynamics are not finite")
    return x_bar, u_bar, A, B, c


def obstacle_rows(settings: MpcSettings, x_bar: np.ndarray):
    """Linearised obstacle constraints a_r' S_k + slack >= lb_r at the predicted states.

    Walls and workspace faces: for every stage the ``rows_per_stage``
    (sample point, half-space) pairs of smallest distance on x_bar closer than
    ``activation_distance_m``, n' P_i(S_k) >= n' q + margin linearised in S_k
    (exact for a half-space: the corners are sample points). Boxes:
    ``BOX_ROWS`` rows per (stage, box) (:func:`box_rows`). Returns (a (N, R,
    12), lb (N, R)) with R = ``obstacle_rows_per_stage``; unused rows have
    a = 0 and lb = -inf.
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
        a, lb = box_rows(s, x_bar, Rm, dR, box)
        columns = slice(R_points + BOX_ROWS * j, R_points + BOX_ROWS * (j + 1))
        a_full[:, columns], lb_full[:, columns] = a, lb
    return a_full, lb_full


def free_step(settings: MpcSettings, S: np.ndarray) -> np.ndarray:
    """S one step on with no input (the plan's model): what the object does by itself."""
    return discrete_step(np.asarray(S, float), np.zeros(6), settings.time_step_s, settings.params)


def held_margin(now, after, margin: float, stage, N: int):
    """The gap asked of stage ``stage`` (0..N-1) from a separation that is
    ``now`` at S and ``after`` one free step on: the margin, or where S is
    inside it and not closing on it, (stage + 1)/N of it, the margin regained
    by the last stage (docs/mpc.md, *Inside the margin*). A row S closes on
    keeps the margin, so an approach is braked; from rest inside its margin
    the plan otherwise buys the least excess at its first stage, which no
    input can move, with the whole of U."""
    return np.where((now < margin) & (after >= now), (np.asarray(stage) + 1.0) / N * margin, margin)


def held_from_present(a: np.ndarray, lb: np.ndarray, S: np.ndarray, S_free: np.ndarray, margin: float) -> np.ndarray:
    """The rows' lower bounds with :func:`held_margin`: row a' S_k >= lb of
    stage k (lb = its linearised gap of 0 plus ``margin``); ``S_free`` is
    :func:`free_step` of S. ``a`` (N, R, 12), ``lb`` (N, R); unused rows (lb =
    -inf) stay."""
    touching = lb - margin
    return touching + held_margin(a @ S - touching, a @ S_free - touching, margin,
                                  np.arange(a.shape[0])[:, None], a.shape[0])


_SIGN_PAIRS = ((1.0, 1.0), (1.0, -1.0), (-1.0, 1.0), (-1.0, -1.0))


def box_rows(settings: MpcSettings, x_bar: np.ndarray, Rm, dR, box):
    """The separation g(S) = sigma L·(p - c) - sum_j a_j |L·R_j| - sum_j b_j |L_j|
    along the best separating axis L at x_bar, held fixed (a lower bound on
    the distance for any fixed L), kept >= margin: returns (a (N, BOX_ROWS,
    12), lb (N, BOX_ROWS)), boxes farther than ``activation_distance_m``
    unused (a = 0, lb = -inf).

    |L·R_j(theta)| has a kink where L·R_j = 0, which is where a level object
    facing a wall sits: linearised with its sign held it lets the QP rotate
    the object "through" the kink and gain a clearance of 2 a_j |dtheta|
    that does not exist. So each of the two smallest |L·R_j| enters as
    max(+L·R_j, -L·R_j), linearised: four rows, one per pair of signs, all
    >= margin (the largest |L·R_j| >= 1/sqrt(3) keeps its sign). At x_bar the
    rows with a flipped sign are slack by 2 a_j |L·R_j|.
    """
    s, N = settings, x_bar.shape[0]
    half = np.asarray(s.half_size, float)
    a = np.zeros((N, BOX_ROWS, 12))
    lb = np.full((N, BOX_ROWS), -np.inf)
    g, L, along, LR = separating_axis_gaps(x_bar, Rm, half, box)
    sigma = np.sign(along)
    dLR = np.stack([np.einsum("ni,nij->nj", L, dR[angle]) for angle in range(3)], axis=1)  # (N, angle, j)
    base = sigma * along - np.abs(L) @ box.half_size
    for k in np.flatnonzero(g <= s.activation_distance_m):
        largest = int(np.argmax(np.abs(LR[k])))
        small = [j for j in range(3) if j != largest]
        for r, flips in enumerate(_SIGN_PAIRS):
            signs = np.where(LR[k] >= 0.0, 1.0, -1.0)
            signs[small] *= flips
            a[k, r, 0:3] = sigma[k] * L[k]
            a[k, r, 3:6] = -dLR[k] @ (signs * half)
            gap = base[k] - (signs * LR[k]) @ half
            lb[k, r] = s.safety_margin - gap + a[k, r] @ x_bar[k]
    return a, lb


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


def state_cost_terms(settings: MpcSettings, S, x_bar, inferred_points, target=None):
    """The stage costs 0.5 S_k' Q_k S_k + b_k' S_k (k = 1..N) of problem (2),
    with the terminal cost on S_N and the convexified I_O term (see module doc)."""
    s = settings
    target = wrapped_target(s, S, target)
    Qs = s.Qs_full
    Q = np.broadcast_to(2 * Qs, (s.horizon, 12, 12)).copy()
    b = np.broadcast_to(-2 * Qs @ target, (s.horizon, 12)).copy()
    if s.terminal_P is not None:
        Q[-1] += 2 * s.terminal_P
        b[-1] -= 2 * s.terminal_P @ target
    if inferred_points is not None and len(inferred_points) and s.io_weight > 0:
        Rm, dR = rotation_matrices_and_partials(x_bar[:, 3:6])
        H = x_bar[:, 0:3] + Rm @ s.human_grasp_O  # (N, 3)
        G = np.zeros((s.horizon, 3, 12))
        G[:, :, 0:3] = np.eye(3)
        for a in range(3):
            G[:, :, 3 + a] = dR[a] @ s.human_grasp_O
        for o in np.asarray(inferred_points, float):
            diff = H - o
            dist = np.maximum(np.linalg.norm(diff, axis=1), 1e-3)
            nrm = diff / dist[:, None]
            grad_H = -s.io_weight * nrm / dist[:, None] ** 2
            hess_H = (2 * s.io_weight / dist**3)[:, None, None] * np.einsum("ki,kj->kij", nrm, nrm)
            # Second-order model in x around x_bar: g'(x - x_bar) + 1/2 (x - x_bar)' H (x - x_bar).
            Hx = np.einsum("kai,kab,kbj->kij", G, hess_H, G)
            gx = np.einsum("kai,ka->ki", G, grad_H)
            Q += Hx
            b += gx - np.einsum("kij,kj->ki", Hx, x_bar)
    return Q, b


def add_tilt_limit(prog: MathematicalProgram, settings: MpcSettings, states):
    """|roll|, |pitch| <= max_tilt + slack on every predicted state, one slack
    per angle shared by the horizon with an exact L1 penalty (soft, so that a
    start already tilted past it gives a plan back instead of an infeasible one)."""
    slack = prog.NewContinuousVariables(2, "tilt_slack")
    prog.AddLinearCost(settings.slack_weight * np.ones(2), 0.0, slack)
    prog.AddBoundingBoxConstraint(0.0, np.inf, slack)
    eye = np.eye(2)
    A = np.block([[eye, -eye], [-eye, -eye]])
    for x in states:
        prog.AddLinearConstraint(A, np.full(4, -np.inf), np.full(4, settings.max_tilt),
                                 np.concatenate([x[3:5], slack]))
    return slack


def require_finite(what: str, *arrays) -> None:
    """Raise FloatingPointError unless every entry of the arrays is finite.
    Drake aborts the process, rather than raising, when a binding is updated
    with non-finite coefficients, and DAQP would take them as numbers;
    raised here, the planner's caller (MpcPlanner) falls back to the shifted
    plan or brakes."""
    for array in arrays:
        if not kernels.all_finite(np.ravel(array)):
            raise FloatingPointError(f"{what} is not finite (the linearisation overflowed along the warm start)")


def require_no_nan(what: str, *arrays) -> None:
    """As :func:`require_finite` for bounds, which may be infinite."""
    for array in arrays:
        if kernels.any_nan(np.ravel(array)):
            raise FloatingPointError(f"{what} has NaN entries (the linearisation overflowed along the warm start)")


def first_input_bounds(settings: MpcSettings, u_previous):
    """Bounds on u_0: U^r (+) U^h, within the rate limit of the last applied wrench."""
    if settings.rate_limit is None or u_previous is None:
        return -settings.u_max, settings.u_max
    u_previous = np.clip(np.asarray(u_previous, float), -settings.u_max, settings.u_max)
    return (np.maximum(-settings.u_max, u_previous - settings.rate_limit),
            np.minimum(settings.u_max, u_previous + settings.rate_limit))


def braking_input(settings: MpcSettings, S: np.ndarray, time_constant_s: float = 0.5) -> np.ndarray:
    """A wrench that brings the object to rest: -M v_W / tau and -J w / tau, in bounds."""
    R, _ = rotation_matrices_and_partials(S[None, 3:6])
    v_W = R[0] @ S[6:9]
    u = np.concatenate([-settings.params.mass * v_W / time_constant_s,
                        -np.asarray(settings.params.inertia_diagonal) * S[9:12] / time_constant_s])
    return np.clip(u, -settings.u_max, settings.u_max)


def solver_iterations_and_time(result):
    details = result.get_solver_details()
    iterations = getattr(details, "iter", getattr(details, "iterations", 0))
    solve_time = getattr(details, "run_time", getattr(details, "solve_time", 0.0))
    return int(iterations), float(solve_time)

