"""FastMpc: the real-time iteration of problem (2) as one condensed QP per
step, solved by DAQP (see :mod:`cotransport.systems.mpc`)."""

import dataclasses as dc
import time
import typing

import numpy as np
from pydrake.solvers import ClarabelSolver, MathematicalProgram, SolverOptions

from cotransport.systems.daqp_qp import DaqpQpSolver
from cotransport.systems.mpc.settings import MpcSettings, Plan
from cotransport.systems.mpc.sparse import SparseMpc
from cotransport.systems.mpc.kernels import condense
from cotransport.systems.mpc.terms import (first_input_bounds, linearisation, near_bounds,
                                           obstacle_rows, solver_iterations_and_time, speed_rows,
                                           state_cost_terms)

_SLACK_CURVATURE = 1.0  # quadratic weight on the slacks, per m² (their L1 weight is slack_weight)

# Screening (FastMpc): a row enters the QP only if, at the linearisation
# point, it is within this of its bound: obstacle rows in metres, speed,
# tilt and rate rows as a fraction of their limit. A solution that violates a
# row left out is solved again with it, so the screening never changes the
# solution, only how many rows the solver carries.
_OBSTACLE_BAND_M = 0.20

# Beyond this many active-set changes (states already deep in a violation
# take thousands) FastMpc solves the step with SparseMpc instead.
_DAQP_ITERATION_LIMIT = 400

_BAND_FRACTION = 0.7



# The parts of FastMpc.solve whose wall time a Plan reports (Plan.timings).
FAST_UPDATE_PARTS = ("linearisation", "condensing", "cost", "rows", "coefficient_updates", "qp_assembly",
                     "daqp", "extraction")


@dc.dataclass
class FastMpcConfig:
    """``controller.planner: !FastMpcConfig {}`` (the default; shorthand ``fast``):
    :class:`FastMpc`."""

    # The QP solver: "daqp" (dual active set, the default) or "clarabel".
    qp_solver: str = "daqp"

    name: typing.ClassVar[str] = "fast"

    def problems(self):
        if self.qp_solver not in ("daqp", "clarabel"):
            yield "qp_solver", f"must be 'daqp' or 'clarabel', got {self.qp_solver!r}"

    def make(self, settings: MpcSettings) -> "FastMpc":
        return FastMpc(settings, qp_solver=self.qp_solver)


class FastMpc:
    """Real-time iteration of problem (2) as one condensed QP per step (see module doc).

    The states are eliminated through the linearised dynamics, S_{k+1} =
    G_k U + h_k, so the QP's variables are the N inputs and the slacks. The
    ``MathematicalProgram`` is built once; ``solve`` overwrites all of its
    coefficients from its arguments, so it carries nothing from call to call
    (the warm start is the ``previous`` plan the caller keeps in its Context).
    ``qp_solver`` "daqp" (default) solves it with DAQP's dual active set
    (:mod:`cotransport.systems.daqp_qp`), "clarabel" with Drake's Clarabel.
    """

    def __init__(self, settings: MpcSettings, qp_solver: str = "daqp"):
        self.settings = s = settings
        N = s.horizon
        nu = 6 * N
        prog = self._prog = MathematicalProgram()
        self._u = prog.NewContinuousVariables(nu, "u")
        # One slack for all obstacle rows, one per speed axis, one per tilt
        # angle, each shared by the horizon: the largest excess over the limit.
        self._slack = prog.NewContinuousVariables(1, "obstacle_slack")
        self._speed_slack = prog.NewContinuousVariables(6, "speed_slack")
        self._tilt_slack = prog.NewContinuousVariables(2, "tilt_slack")
        slacks = np.concatenate([self._slack, self._speed_slack, self._tilt_slack])
        self._cost = prog.AddQuadraticCost(np.eye(nu), np.zeros(nu), self._u, is_convex=True)
        # Exact L1 penalty on every slack, plus a small quadratic term that keeps
        # the Hessian positive definite (DAQP factorises it).
        prog.AddLinearCost(s.slack_weight * np.ones(len(slacks)), 0.0, slacks)
        prog.AddQuadraticCost(2 * _SLACK_CURVATURE * np.eye(len(slacks)), np.zeros(len(slacks)), slacks,
                              is_convex=True)
        prog.AddBoundingBoxConstraint(0.0, np.inf, slacks)
        self._input_bounds = prog.AddBoundingBoxConstraint(np.tile(-s.u_max, N), np.tile(s.u_max, N), self._u)
        if s.rate_limit is not None:
            D = np.zeros((6 * (N - 1), nu))
            for k in range(1, N):
                D[6 * (k - 1):6 * k, 6 * k:6 * k + 6] = np.eye(6)
                D[6 * (k - 1):6 * k, 6 * (k - 1):6 * k] = -np.eye(6)
            self._rate_A, self._rate_lower = D, np.tile(-s.rate_limit, N - 1)
            self._rate_rows = prog.AddLinearConstraint(D, self._rate_lower, -self._rate_lower, self._u)
        else:
            self._rate_rows = None
        # Where each group's variables sit in the program's decision vector.
        self._obstacle_columns = np.arange(nu + 1)
        self._speed_columns = np.concatenate([np.arange(nu), nu + 1 + np.arange(6)])
        self._tilt_columns = np.concatenate([np.arange(nu), nu + 7 + np.arange(2)])
        assert list(prog.FindDecisionVariableIndices(self._tilt_slack)) == list(nu + 7 + np.arange(2))
        R = s.obstacle_rows_per_stage
        self._obstacle_rows = prog.AddLinearConstraint(
            np.zeros((N * R, nu + 1)), np.full(N * R, -np.inf), np.full(N * R, np.inf),
            np.concatenate([self._u, self._slack]))
        self._speed_limits = np.concatenate([np.full(3, s.speed_limit), np.full(3, s.angular_speed_limit)])
        self._speed_rows = None
        if np.all(np.isfinite(self._speed_limits)):
            # |v_W,i| <= limit + slack_i and |w_B,i| <= limit + slack_i.
            self._speed_rows = prog.AddLinearConstraint(
                np.zeros((12 * N, nu + 6)), np.full(12 * N, -np.inf), np.zeros(12 * N),
                np.concatenate([self._u, self._speed_slack]))
        # |roll|, |pitch| <= max_tilt + slack.
        self._tilt_rows = prog.AddLinearConstraint(
            np.zeros((4 * N, nu + 2)), np.full(4 * N, -np.inf), np.zeros(4 * N),
            np.concatenate([self._u, self._tilt_slack]))
        if qp_solver not in ("daqp", "clarabel"):
            raise ValueError(f"qp_solver must be 'daqp' or 'clarabel', got {qp_solver!r}")
        self._daqp = DaqpQpSolver(prog, iter_limit=_DAQP_ITERATION_LIMIT) if qp_solver == "daqp" else None
        self._fallback = None  # a SparseMpc, built when first needed
        if qp_solver == "clarabel":
            self._clarabel = ClarabelSolver()
            self._options = SolverOptions()
            self._options.SetOption(ClarabelSolver.id(), "iterative_refinement_enable", False)

    def solve(self, S: np.ndarray, previous: Plan | None = None,
              inferred_points: np.ndarray | None = None, target: np.ndarray | None = None,
              u_previous: np.ndarray | None = None) -> Plan:
        """One real-time iteration from S; ``target`` overrides S_tar (a waypoint),
        ``u_previous`` is the wrench applied last (for the rate limit; None: free)."""
        s = self.settings
        N, nu = s.horizon, 6 * s.horizon
        S = np.asarray(S, float)
        if not np.all(np.isfinite(S)):
            raise FloatingPointError(f"object state is not finite: {S}")
        timings = dict.fromkeys(FAST_UPDATE_PARTS, 0.0)
        mark = time.perf_counter()

        def lap(part):
            nonlocal mark
            now = time.perf_counter()
            timings[part] += now - mark
            mark = now

        input_lower, input_upper = np.tile(-s.u_max, N), np.tile(s.u_max, N)
        input_lower[:6], input_upper[:6] = first_input_bounds(s, u_previous)
        self._input_bounds.evaluator().set_bounds(input_lower, input_upper)
        x_bar, u_bar, A, B, c = linearisation(s, S, previous)
        lap("linearisation")
        G, h = condense(S, A, B, c)
        lap("condensing")
        Q, b = state_cost_terms(s, S, x_bar[1:], inferred_points, target)
        GtQ = np.swapaxes(G, 1, 2) @ Q  # (N, nu, 12)
        H = GtQ.transpose(1, 0, 2).reshape(nu, 12 * N) @ G.reshape(12 * N, nu)
        H[np.diag_indices(nu)] += np.tile(2 * s.Q_i, N)
        gradient = np.einsum("kib,kb->i", GtQ, h) + np.einsum("kai,ka->i", G, b)
        lap("cost")
        self._cost.evaluator().UpdateCoefficients(0.5 * (H + H.T), gradient, 0.0, is_convex=True)
        lap("coefficient_updates")
        groups = self._row_groups(x_bar, G, h)

        guess = np.concatenate([u_bar.ravel(), np.zeros(self._prog.num_vars() - nu)])
        # Rows far from their bounds at the linearisation point are left out of
        # the QP; a solution that violates one of them is solved again with
        # every row of that group (so at most one solve more per group).
        keep = [near_bounds(rows @ guess[columns], lower, upper, band)
                for _, columns, rows, lower, upper, band in groups]
        lap("rows")
        for _ in range(len(groups) + 1):
            for (binding, _, rows, lower, upper, _), kept in zip(groups, keep):
                binding.evaluator().UpdateCoefficients(rows, np.where(kept, lower, -np.inf),
                                                       np.where(kept, upper, np.inf))
            lap("coefficient_updates")
            if self._daqp is not None:
                result = self._daqp.solve(initial_guess=guess)
                z, success, iterations, solve_time = result.z, result.success, result.iterations, result.solve_time_s
                lap("qp_assembly")
                timings["qp_assembly"] -= solve_time
                timings["daqp"] += solve_time
                cost, status = result.cost, result.status
                if not success:
                    # DAQP's iteration limit (states deep in a violation): the
                    # same iteration, sparse, with Clarabel.
                    if self._fallback is None:
                        self._fallback = SparseMpc(s)
                    plan = self._fallback.solve(S, previous, inferred_points, target, u_previous)
                    plan.status = f"{status}; then sparse: {plan.status}"
                    return plan
            else:
                result = self._clarabel.Solve(self._prog, guess, self._options)
                z, success = result.get_x_val(), bool(result.is_success())
                iterations, solve_time = solver_iterations_and_time(result)
                cost, status = float(result.get_optimal_cost()), str(result.get_solution_result())
            if not success:
                break
            violated_groups = [index for index, (_, columns, rows, lower, upper, _) in enumerate(groups)
                               if np.any(~keep[index] & ((rows @ z[columns] > upper + 1e-6)
                                                        | (rows @ z[columns] < lower - 1e-6)))]
            if not violated_groups:
                break
            for index in violated_groups:
                keep[index] = np.ones_like(keep[index])
            guess = z
            lap("rows")
        success = success and bool(np.all(np.isfinite(z)))
        u = z[:nu].reshape(N, 6)
        x = np.vstack([S, np.einsum("kai,i->ka", G, z[:nu]) + h])
        lap("extraction")
        return Plan(u=u, x=x, success=success, solve_time_s=solve_time, iterations=iterations,
                    cost=cost, status=status, timings=timings)

    def _row_groups(self, x_bar, G, h) -> list:
        """The QP's rows in the inputs (and slacks), by kind: (binding, its
        columns in the decision vector, rows, lower, upper, screening band)."""
        s = self.settings
        N, nu = s.horizon, 6 * s.horizon
        groups = []
        a, lb = obstacle_rows(s, x_bar[1:])  # (N, R, 12), (N, R)
        R = s.obstacle_rows_per_stage
        rows = np.zeros((N, R, nu + 1))
        rows[:, :, :nu] = np.einsum("kra,kai->kri", a, G)
        rows[:, :, nu] = np.isfinite(lb)
        groups.append((self._obstacle_rows, self._obstacle_columns, rows.reshape(N * R, nu + 1),
                       (lb - np.einsum("kra,ka->kr", a, h)).ravel(), np.full(N * R, np.inf), _OBSTACLE_BAND_M))
        if self._speed_rows is not None:
            J, offset = speed_rows(x_bar[1:])
            JG = np.einsum("kai,kij->kaj", J, G)
            Jh = np.einsum("kai,ki->ka", J, h) + offset
            rows = np.zeros((N, 12, nu + 6))
            rows[:, 0:6, :nu], rows[:, 6:12, :nu] = JG, -JG
            rows[:, :, nu:] = -np.vstack([np.eye(6), np.eye(6)])
            bound = np.concatenate([self._speed_limits - Jh, self._speed_limits + Jh], axis=1)
            groups.append((self._speed_rows, self._speed_columns, rows.reshape(12 * N, nu + 6),
                           np.full(12 * N, -np.inf), bound.ravel(), _BAND_FRACTION * np.tile(self._speed_limits, 2 * N)))
        tilt = G[:, 3:5, :]
        rows = np.zeros((N, 4, nu + 2))
        rows[:, 0:2, :nu], rows[:, 2:4, :nu] = tilt, -tilt
        rows[:, :, nu:] = -np.vstack([np.eye(2), np.eye(2)])
        bound = np.concatenate([s.max_tilt - h[:, 3:5], s.max_tilt + h[:, 3:5]], axis=1)
        groups.append((self._tilt_rows, self._tilt_columns, rows.reshape(4 * N, nu + 2),
                       np.full(4 * N, -np.inf), bound.ravel(), _BAND_FRACTION * s.max_tilt))
        if self._rate_rows is not None:
            groups.append((self._rate_rows, slice(0, nu), self._rate_A, self._rate_lower, -self._rate_lower,
                           -_BAND_FRACTION * self._rate_lower))
        return groups

