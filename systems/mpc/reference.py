"""ReferencePlanner: problem (2) as a full nonlinear program for SNOPT, the
yardstick of the fast planners."""

import dataclasses as dc
import time
import typing

import numpy as np
from pydrake.autodiffutils import ExtractGradient, ExtractValue, InitializeAutoDiff
from pydrake.solvers import IpoptSolver, MathematicalProgram, SnoptSolver, SolverOptions

from cotransport.systems.model import (discrete_step, discrete_step_with_jacobians, rotation_matrices_and_partials,
                                       separating_axis_gaps)
from cotransport.systems.mpc.settings import BOX_ROWS, MpcSettings, Plan, plan_cost, points_W, wrapped_target
from cotransport.systems.mpc.terms import add_tilt_limit, first_input_bounds, free_step, held_margin, shifted_guess


@dc.dataclass
class ReferencePlannerConfig:
    """``controller.planner: !ReferencePlannerConfig {}`` (shorthand ``reference``):
    :class:`ReferencePlanner` (SNOPT, tens to hundreds of ms a step)."""

    # Rounds of adding the (stage, point, obstacle) pairs a solution violates.
    max_outer: int = 3

    name: typing.ClassVar[str] = "reference"

    def problems(self):
        if not self.max_outer >= 1:
            yield "max_outer", f"must be >= 1, got {self.max_outer}"

    def make(self, settings: MpcSettings) -> "ReferencePlanner":
        return ReferencePlanner(settings, max_outer=self.max_outer)


class ReferencePlanner:
    """Problem (2) as a full nonlinear program, solved by SNOPT (see module doc)."""

    def __init__(self, settings: MpcSettings, solver=None, max_outer: int = 3):
        self.settings = settings
        self._solver = solver or (SnoptSolver() if SnoptSolver().available() else IpoptSolver())
        self._max_outer = max_outer
        self._points_O = settings.sample_points_O

    def solve(self, S: np.ndarray, previous: Plan | None = None,
              inferred_points: np.ndarray | None = None, target: np.ndarray | None = None,
              u_previous: np.ndarray | None = None, initial_guess: Plan | None = None) -> Plan:
        s = self.settings
        N = s.horizon
        S = np.asarray(S, float)
        if initial_guess is not None:
            x0, u0 = initial_guess.x.copy(), initial_guess.u.copy()
        else:
            x0, u0 = shifted_guess(previous, S, N)
            for k in range(N):
                x0[k + 1] = discrete_step(x0[k], u0[k], s.time_step_s, s.params)
        active, axes = self._active_pairs(x0[1:]), self._box_axes(x0)
        start = time.perf_counter()
        for _ in range(self._max_outer):
            plan = self._solve_once(S, x0, u0, inferred_points, active, axes, target, u_previous)
            # Add every (stage, point, wall) pair the solution violates, take
            # the boxes' separating axes at the solution, and resolve.
            new_active = active | self._active_pairs(plan.x[1:], distance=s.safety_margin - 1e-6)
            new_axes = self._box_axes(plan.x)
            if new_active == active and _same_axes(axes, new_axes):
                break
            active, axes, x0, u0 = new_active, new_axes, plan.x, plan.u
        plan.solve_time_s = time.perf_counter() - start
        return plan

    def _active_pairs(self, x, distance=None) -> set:
        """(stage, sample point, wall) triples closer than ``distance``
        (default: the activation distance); walls and workspace faces only."""
        s = self.settings
        if not len(s.half_spaces):
            return set()
        P = points_W(s, x)
        d, _, _ = s.half_spaces.distances(P.reshape(-1, 3))
        d = d.reshape(P.shape[0], P.shape[1], -1)
        limit = s.activation_distance_m if distance is None else distance
        return {tuple(i) for i in np.argwhere(d < limit)}

    def _box_axes(self, x) -> dict:
        """{(stage, box): (signed axis sigma L, its largest |L·R_j|'s j and
        sign)} on the plan x (S_0..S_N; stages 0..N-1 are S_1..S_N) for the
        boxes within the activation distance: the best separating axis
        (:func:`separating_axis_gaps`), held while SNOPT solves (terms.box_rows'
        separation, without linearising). Where x overlaps the box the best
        axis is the one of least overlap, which may point through the box (up
        a wall panel), so the axis of the last stage before it that does not
        overlap (S_0's at the latest) is held instead."""
        s = self.settings
        axes = {}
        R, _ = rotation_matrices_and_partials(x[:, 3:6])
        for b, box in enumerate(s.boxes):
            g, L, along, LR = separating_axis_gaps(x, R, np.asarray(s.half_size, float), box)
            source = 0
            for k in range(1, len(x)):
                if g[k] >= 0.0 or g[source] < 0.0:
                    source = k
                if g[k] > s.activation_distance_m:
                    continue
                Ls = np.sign(along[source]) * L[source]
                largest = int(np.argmax(np.abs(Ls @ R[k])))
                axes[(k - 1, b)] = (Ls, largest, 1.0 if Ls @ R[k][:, largest] >= 0 else -1.0)
        return axes

    def _solve_once(self, S, x0, u0, inferred_points, active, axes, target=None, u_previous=None) -> Plan:
        s = self.settings
        N = s.horizon
        prog = MathematicalProgram()
        U = prog.NewContinuousVariables(N, 6, "u")
        X = prog.NewContinuousVariables(N, 12, "x")
        target = wrapped_target(s, S, target)
        Qs = s.Qs_full
        for k in range(N):
            prog.AddQuadraticErrorCost(Qs, target, X[k])
            prog.AddQuadraticCost(np.diag(2 * s.Q_i), np.zeros(6), U[k], is_convex=True)
            if k == 0:
                prog.AddBoundingBoxConstraint(*first_input_bounds(s, u_previous), U[0])
            else:
                prog.AddBoundingBoxConstraint(-s.u_max, s.u_max, U[k])
                if s.rate_limit is not None:
                    prog.AddLinearConstraint(np.hstack([np.eye(6), -np.eye(6)]), -s.rate_limit,
                                             s.rate_limit, np.concatenate([U[k], U[k - 1]]))
        if s.terminal_P is not None:
            prog.AddQuadraticErrorCost(s.terminal_P, target, X[N - 1])
        limits = np.concatenate([np.full(3, s.speed_limit), np.full(3, s.angular_speed_limit)])
        if np.all(np.isfinite(limits)):
            speed_slack = prog.NewContinuousVariables(6, "speed_slack")
            prog.AddLinearCost(s.slack_weight * np.ones(6), 0.0, speed_slack)
            prog.AddBoundingBoxConstraint(0.0, np.inf, speed_slack)
            for k in range(N):
                prog.AddConstraint(lambda z: self._speed_excess(z, limits), np.full(12, -np.inf),
                                   np.zeros(12), np.concatenate([X[k], speed_slack]))
        params, h = s.params, s.time_step_s

        def dynamics_residual(z):
            """x_{k+1} - f(x_k, u_k) for k = 0..N-1 at once (x_0 = S); z = [U, X] row-major."""
            zv = ExtractValue(z).ravel() if z.dtype == object else z
            u, x = zv[:6 * N].reshape(N, 6), zv[6 * N:].reshape(N, 12)
            x_prev = np.vstack([S, x[:-1]])
            fx, Ax, Bx = discrete_step_with_jacobians(x_prev, u, h, params)
            value = (x - fx).ravel()
            if z.dtype != object:
                return value
            J = np.zeros((12 * N, 18 * N))
            for k in range(N):
                rows = slice(12 * k, 12 * k + 12)
                J[rows, 6 * k:6 * k + 6] = -Bx[k]
                J[rows, 6 * N + 12 * k:6 * N + 12 * k + 12] = np.eye(12)
                if k > 0:
                    J[rows, 6 * N + 12 * (k - 1):6 * N + 12 * k] = -Ax[k]
            return InitializeAutoDiff(value, J @ ExtractGradient(z))

        prog.AddConstraint(dynamics_residual, np.zeros(12 * N), np.zeros(12 * N),
                           np.concatenate([U.ravel(), X.ravel()]))
        by_stage = {}
        for k, i, j in active:
            by_stage.setdefault(k, []).append((i, j))
        # Soft, as in the fast planners: one slack for every (stage, point,
        # obstacle) pair with the same exact L1 penalty, so that a start
        # already inside the margin has a solution (the least violation, then
        # the least cost) instead of none.
        S_free = free_step(s, S)
        obstacle_slack = prog.NewContinuousVariables(1, "obstacle_slack")
        prog.AddLinearCost(s.slack_weight * np.ones(1), 0.0, obstacle_slack)
        prog.AddBoundingBoxConstraint(0.0, np.inf, obstacle_slack)
        for k, pairs in by_stage.items():
            pairs = np.array(sorted(pairs))
            prog.AddConstraint(lambda z, pairs=pairs: self._pair_distances(z[:12], pairs) + z[12],
                               self._held_margin(self._pair_distances(S, pairs),
                                                 self._pair_distances(S_free, pairs), k), np.full(len(pairs), np.inf),
                               np.concatenate([X[k], obstacle_slack]))
        for (k, b), axis in axes.items():
            prog.AddConstraint(lambda z, box=s.boxes[b], axis=axis: self._box_separations(z[:12], box, axis) + z[12],
                               self._held_margin(self._box_separations(S, s.boxes[b], axis),
                                                 self._box_separations(S_free, s.boxes[b], axis), k),
                               np.full(BOX_ROWS, np.inf), np.concatenate([X[k], obstacle_slack]))
        if inferred_points is not None and len(inferred_points) and s.io_weight > 0:
            pts = np.asarray(inferred_points, float)
            for k in range(N):
                prog.AddCost(lambda xk: self._io_cost(xk, pts), X[k])
        add_tilt_limit(prog, s, X)
        # Keep the iterates off the Euler singularity at pitch = ±90 deg.
        prog.AddBoundingBoxConstraint(-1.4, 1.4, X[:, 4])
        prog.SetInitialGuess(U, u0)
        prog.SetInitialGuess(X, x0[1:])
        options = SolverOptions()
        if self._solver.solver_id() == SnoptSolver.id():
            options.SetOption(SnoptSolver.id(), "Major optimality tolerance", 1e-6)
            options.SetOption(SnoptSolver.id(), "Major feasibility tolerance", 1e-7)
        result = self._solver.Solve(prog, None, options)
        u = result.GetSolution(U)
        x = np.vstack([S, result.GetSolution(X)])
        return Plan(u=u, x=x, success=bool(result.is_success()),
                    cost=plan_cost(s, S, u, x, inferred_points, target),
                    status=str(result.get_solution_result()))

    @staticmethod
    def _speed_excess(z, limits):
        """[v_W - limit - slack; -v_W - limit - slack] and the same for w_B (<= 0)."""
        zv = ExtractValue(z).ravel() if z.dtype == object else z
        Rm, dR = rotation_matrices_and_partials(zv[None, 3:6])
        v_W = Rm[0] @ zv[6:9]
        speeds = np.concatenate([v_W, zv[9:12]])
        slack = zv[12:18]
        value = np.concatenate([speeds - limits - slack, -speeds - limits - slack])
        if z.dtype != object:
            return value
        J = np.zeros((6, 18))
        for a in range(3):
            J[0:3, 3 + a] = dR[a][0] @ zv[6:9]
        J[0:3, 6:9] = Rm[0]
        J[3:6, 9:12] = np.eye(3)
        grad = np.vstack([J, -J])
        grad[:, 12:18] = np.vstack([-np.eye(6), -np.eye(6)])
        return InitializeAutoDiff(value, grad @ ExtractGradient(z))

    def _held_margin(self, now, after, k: int) -> np.ndarray:
        """The lower bounds at stage k of separations ``now`` at S and ``after`` one free step on."""
        s = self.settings
        return held_margin(np.asarray(now, float), np.asarray(after, float), s.safety_margin, k, s.horizon)

    def _box_separations(self, xk, box, axis):
        """The object's separation from ``box`` along the held signed axis,
        sigma L·(p - c) - sum_j a_j |L·R_j| - sum_j b_j |L_j|, with |L·R_j| of
        the two smaller j written as max(+, -): the BOX_ROWS values whose
        minimum it is (smooth, as SNOPT needs; terms.box_rows)."""
        Ls, largest, sign = axis
        half = np.asarray(self.settings.half_size, float)
        xv = ExtractValue(xk).ravel() if xk.dtype == object else xk
        Rm, dR = rotation_matrices_and_partials(xv[None, 3:6])
        LR = Ls @ Rm[0]
        dLR = np.array([Ls @ dR[angle][0] for angle in range(3)])  # (angle, j)
        small = [j for j in range(3) if j != largest]
        values, gradients = np.empty(BOX_ROWS), np.zeros((BOX_ROWS, 12))
        for r, flips in enumerate(((1.0, 1.0), (1.0, -1.0), (-1.0, 1.0), (-1.0, -1.0))):
            signs = np.empty(3)
            signs[largest] = sign
            signs[small] = flips
            values[r] = Ls @ (xv[0:3] - box.center) - (signs * LR) @ half - np.abs(Ls) @ box.half_size
            gradients[r, 0:3] = Ls
            gradients[r, 3:6] = -dLR @ (signs * half)
        if xk.dtype != object:
            return values
        return InitializeAutoDiff(values, gradients @ ExtractGradient(xk))

    def _pair_distances(self, xk, pairs):
        s = self.settings
        xv = ExtractValue(xk).ravel() if xk.dtype == object else xk
        Rm, dR = rotation_matrices_and_partials(xv[None, 3:6])
        r = self._points_O[pairs[:, 0]]
        P = xv[0:3] + r @ Rm[0].T
        d_all, _, n_all = s.half_spaces.distances(P)
        rows = np.arange(len(pairs))
        d = d_all[rows, pairs[:, 1]]
        if xk.dtype != object:
            return d
        n = n_all[rows, pairs[:, 1]]  # (rows, 3)
        grad = np.zeros((len(pairs), 12))
        grad[:, 0:3] = n
        for a in range(3):
            grad[:, 3 + a] = np.einsum("ri,ri->r", n, r @ dR[a][0].T)
        return InitializeAutoDiff(d, grad @ ExtractGradient(xk))

    def _io_cost(self, xk, pts):
        s = self.settings
        xv = ExtractValue(xk).ravel() if xk.dtype == object else xk
        Rm, dR = rotation_matrices_and_partials(xv[None, 3:6])
        H = xv[0:3] + Rm[0] @ s.human_grasp_O
        diff = H - pts
        dist = np.maximum(np.linalg.norm(diff, axis=1), 1e-6)
        value = s.io_weight * np.sum(1.0 / dist)
        if xk.dtype != object:
            return value
        grad_H = -s.io_weight * np.sum(diff / dist[:, None] ** 3, axis=0)
        G = np.zeros((3, 12))
        G[:, 0:3] = np.eye(3)
        for a in range(3):
            G[:, 3 + a] = dR[a][0] @ s.human_grasp_O
        return InitializeAutoDiff(np.array([value]), (grad_H @ G)[None, :] @ ExtractGradient(xk))[0, 0]


def _same_axes(a: dict, b: dict) -> bool:
    """The same (stage, box) keys, each with its axis within 1e-3 rad and the same signs."""
    return a.keys() == b.keys() and all(
        a[key][1:] == b[key][1:] and float(a[key][0] @ b[key][0]) > np.cos(1e-3) for key in a)
