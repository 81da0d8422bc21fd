"""SparseMpc: the same real-time iteration as FastMpc with the states kept as
variables, a sparse QP for Drake's Clarabel."""

import dataclasses as dc
import typing

import numpy as np
from pydrake.solvers import ClarabelSolver, MathematicalProgram, SolverOptions

from cotransport.systems.mpc.settings import MpcSettings, Plan
from cotransport.systems.mpc.terms import (add_tilt_limit, first_input_bounds, free_step, held_from_present,
                                           linearisation, obstacle_rows, require_finite, require_no_nan,
                                           solver_iterations_and_time, speed_rows, state_cost_terms)


@dc.dataclass
class SparseMpcConfig:
    """``controller.planner: !SparseMpcConfig {}`` (shorthand ``sparse``): :class:`SparseMpc`."""

    name: typing.ClassVar[str] = "sparse"

    def problems(self):
        return ()

    def make(self, settings: MpcSettings) -> "SparseMpc":
        return SparseMpc(settings)


class SparseMpc:
    """The same real-time iteration as :class:`FastMpc`, with the states kept
    as variables: a sparse QP (dynamics as equality constraints) for Drake's
    Clarabel interior-point solver. Slower (see ``cotransport bench mpc``); a
    second planner to compare against, selected by ``controller.planner: sparse``.
    """

    def __init__(self, settings: MpcSettings, solver_options: SolverOptions | None = None):
        self.settings = s = settings
        N = s.horizon
        self._solver = ClarabelSolver()
        if solver_options is None:
            solver_options = SolverOptions()
            solver_options.SetOption(ClarabelSolver.id(), "iterative_refinement_enable", False)
        self._options = solver_options
        prog = self._prog = MathematicalProgram()
        self._u = [prog.NewContinuousVariables(6, f"u{k}") for k in range(N)]
        self._x = [prog.NewContinuousVariables(12, f"x{k + 1}") for k in range(N)]
        self._slack = prog.NewContinuousVariables(N, "slack")
        # One slack per velocity axis, shared by the horizon: the largest
        # excess over the limit on that axis, with an exact L1 penalty.
        self._speed_slack = prog.NewContinuousVariables(6, "speed_slack")
        Qs = s.Qs_full
        self._state_costs = [prog.AddQuadraticCost(2 * Qs, np.zeros(12), self._x[k], is_convex=True)
                             for k in range(N)]
        self._input_bounds = []
        for k in range(N):
            prog.AddQuadraticCost(2 * np.diag(s.Q_i), np.zeros(6), self._u[k], is_convex=True)
            self._input_bounds.append(prog.AddBoundingBoxConstraint(-s.u_max, s.u_max, self._u[k]))
        if s.rate_limit is not None:
            difference = np.hstack([np.eye(6), -np.eye(6)])
            for k in range(1, N):
                prog.AddLinearConstraint(difference, -s.rate_limit, s.rate_limit,
                                         np.concatenate([self._u[k], self._u[k - 1]]))
        prog.AddLinearCost(s.slack_weight * np.ones(N), 0.0, self._slack)
        prog.AddBoundingBoxConstraint(0.0, np.inf, self._slack)
        prog.AddLinearCost(s.slack_weight * np.ones(6), 0.0, self._speed_slack)
        prog.AddBoundingBoxConstraint(0.0, np.inf, self._speed_slack)
        self._speed_limits = np.concatenate([np.full(3, s.speed_limit), np.full(3, s.angular_speed_limit)])
        self._speed_rows = []
        if np.all(np.isfinite(self._speed_limits)):
            for k in range(N):
                self._speed_rows.append(prog.AddLinearConstraint(
                    np.zeros((12, 18)), np.full(12, -np.inf), np.zeros(12),
                    np.concatenate([self._x[k], self._speed_slack])))
        add_tilt_limit(prog, s, self._x)
        eye = np.eye(12)
        self._dynamics = [prog.AddLinearEqualityConstraint(
            np.hstack([eye, np.zeros((12, 6))]), np.zeros(12),
            np.concatenate([self._x[0], self._u[0]]))]
        for k in range(1, N):
            self._dynamics.append(prog.AddLinearEqualityConstraint(
                np.hstack([eye, -eye, np.zeros((12, 6))]), np.zeros(12),
                np.concatenate([self._x[k], self._x[k - 1], self._u[k]])))
        R = s.obstacle_rows_per_stage
        self._obstacle_rows = [prog.AddLinearConstraint(
            np.zeros((R, 13)), -np.inf * np.ones(R), np.inf * np.ones(R),
            np.concatenate([self._x[k], [self._slack[k]]])) for k in range(N)]

    def solve(self, S: np.ndarray, previous: Plan | None = None,
              inferred_points: np.ndarray | None = None, target: np.ndarray | None = None,
              u_previous: np.ndarray | None = None) -> Plan:
        """As :meth:`FastMpc.solve`."""
        s = self.settings
        N = s.horizon
        S = np.asarray(S, float)
        if not np.all(np.isfinite(S)):
            raise FloatingPointError(f"object state is not finite: {S}")
        self._input_bounds[0].evaluator().set_bounds(*first_input_bounds(s, u_previous))
        x_bar, u_bar, A, B, c = linearisation(s, S, previous)
        self._dynamics[0].evaluator().UpdateCoefficients(np.hstack([np.eye(12), -B[0]]), c[0] + A[0] @ S)
        for k in range(1, N):
            self._dynamics[k].evaluator().UpdateCoefficients(np.hstack([np.eye(12), -A[k], -B[k]]), c[k])
        a, lb = obstacle_rows(s, x_bar[1:])
        lb = held_from_present(a, lb, S, free_step(s, S), s.safety_margin)
        require_finite("an obstacle row", a)
        require_no_nan("an obstacle bound", lb)
        slack_column = np.isfinite(lb)[:, :, None].astype(float)
        for k in range(N):
            self._obstacle_rows[k].evaluator().UpdateCoefficients(
                np.hstack([a[k], slack_column[k]]), lb[k], np.full(s.obstacle_rows_per_stage, np.inf))
        if self._speed_rows:
            J, offset = speed_rows(x_bar[1:])
            require_finite("a speed row", J, offset)
            for k, binding in enumerate(self._speed_rows):
                rows = np.zeros((12, 18))
                rows[0:6, 0:12], rows[6:12, 0:12] = J[k], -J[k]
                rows[0:6, 12:18] = rows[6:12, 12:18] = -np.eye(6)
                bound = np.concatenate([self._speed_limits - offset[k], self._speed_limits + offset[k]])
                binding.evaluator().UpdateCoefficients(rows, np.full(12, -np.inf), bound)
        Q, b = state_cost_terms(s, S, x_bar[1:], inferred_points, target)
        require_finite("a stage cost", Q, b)
        for k in range(N):
            self._state_costs[k].evaluator().UpdateCoefficients(Q[k], b[k], 0.0, is_convex=True)

        guess = np.concatenate([u_bar.ravel(), x_bar[1:].ravel(), np.zeros(self._prog.num_vars() - 18 * N)])
        result = self._solver.Solve(self._prog, guess, self._options)
        z = result.get_x_val()
        u = z[:6 * N].reshape(N, 6)
        x = np.vstack([S, z[6 * N:18 * N].reshape(N, 12)])
        success = bool(result.is_success()) and bool(np.all(np.isfinite(z)))
        iterations, solve_time = solver_iterations_and_time(result)
        return Plan(u=u, x=x, success=success, solve_time_s=solve_time, iterations=iterations,
                    cost=float(result.get_optimal_cost()), status=str(result.get_solution_result()))

