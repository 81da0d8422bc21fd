"""FastMpc: the real-time iteration of problem (2) as one condensed QP per
step, solved by DAQP (see :mod:`cotransport.systems.mpc`)."""

import dataclasses as dc
import time
import typing

import numpy as np
from pydrake.solvers import ClarabelSolver, MathematicalProgram, SolverOptions
from scipy.sparse import csc_matrix

from cotransport.systems.mpc import kernels
from cotransport.systems.mpc.daqp_qp import DaqpQpSolver
from cotransport.systems.mpc.settings import MpcSettings, Plan
from cotransport.systems.mpc.sparse import SparseMpc
from cotransport.systems.mpc.terms import (first_input_bounds, linearisation, require_finite, require_no_nan,
                                           solver_iterations_and_time, state_cost_terms)

_SLACK_CURVATURE = 1.0  # quadratic weight on the slacks, per m² (their L1 weight is slack_weight)

# Screening (FastMpc): a row enters the QP only if, at the linearisation
# point, it is within a band of its bound: obstacle rows within this many
# metres, the speed, tilt, rate and input-bound rows within _BAND_FRACTION of
# their limit. A solution that violates a row left out is solved again with
# every row of its group, so the screening never changes the solution, only
# how many rows the solver carries (and so its speed).
_OBSTACLE_BAND_M = 0.05
_BAND_FRACTION = 0.7

# The rate rows of this many first stages, and the first input's bounds,
# enter unscreened: the plan's start changes most from tick to tick, and a
# row left out there was the cause of most second solves.
_RATE_ROWS_ALWAYS_KEPT = 8

# Beyond this many active-set changes (states already deep in a violation
# take thousands) FastMpc solves the step with SparseMpc instead.
_DAQP_ITERATION_LIMIT = 400

class _RowGroup(typing.NamedTuple):
    """One kind of row of the QP: its binding, its columns in the decision
    vector, the rows, their bounds and screening band, and whether the rows'
    coefficients are fixed (then only their bounds are written)."""

    binding: typing.Any
    columns: np.ndarray
    rows: np.ndarray
    lower: np.ndarray
    upper: np.ndarray
    band: np.ndarray
    fixed_rows: bool = False


# The parts of FastMpc.solve whose wall time a Plan reports (Plan.timings).
FAST_UPDATE_PARTS = ("linearisation", "condensing", "cost", "rows", "coefficient_updates", "qp_assembly",
                     "daqp", "extraction")


class _Solution(typing.NamedTuple):
    """The QP's solution (FastMpc._solve_screened)."""

    z: np.ndarray
    success: bool
    iterations: int
    solve_time_s: float
    cost: float
    status: str
    iteration_limit: bool = False  # DAQP stopped at its iteration limit


class _Laps:
    """Wall time per part of one update: each call adds the time since the last to a part."""

    def __init__(self):
        self.timings = dict.fromkeys(FAST_UPDATE_PARTS, 0.0)
        self._mark = time.perf_counter()

    def __call__(self, part: str) -> None:
        now = time.perf_counter()
        self.timings[part] += now - self._mark
        self._mark = now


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
    (:mod:`cotransport.systems.mpc.daqp_qp`), "clarabel" with Drake's Clarabel.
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
            self._rate_band = -_BAND_FRACTION * self._rate_lower
            self._rate_band[:6 * _RATE_ROWS_ALWAYS_KEPT] = np.inf
        else:
            self._rate_rows = None
        # Where each group's variables sit in the program's decision vector.
        self._obstacle_columns = np.arange(nu + 1)
        self._input_columns = np.arange(nu)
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
        self._input_weight = np.tile(2 * s.Q_i, N)
        # The bounds that do not change, and the screening bands, per row.
        self._obstacle_upper = np.full(N * R, np.inf)
        self._obstacle_band = np.full(N * R, _OBSTACLE_BAND_M)
        self._speed_lower = np.full(12 * N, -np.inf)
        self._speed_band = _BAND_FRACTION * np.tile(self._speed_limits, 2 * N)
        self._tilt_lower = np.full(4 * N, -np.inf)
        self._tilt_band = np.full(4 * N, _BAND_FRACTION * s.max_tilt)
        # The input bounds as rows (the identity), for the screening.
        self._input_rows = np.eye(nu)
        self._input_band = _BAND_FRACTION * np.tile(s.u_max, N)
        self._input_band[:6] = np.inf
        walls = s.half_spaces.all
        self._wall_points = np.array([o.point for o in walls], float).reshape(-1, 3)
        self._wall_normals = np.array([o.normal for o in walls], float).reshape(-1, 3)
        self._box_centers = np.array([o.center for o in s.boxes], float) if s.boxes else None
        self._box_half_sizes = np.array([o.half_size for o in s.boxes], float) if s.boxes else None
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
        laps = _Laps()
        x_bar, u_bar, A, B, c = linearisation(s, S, previous)
        laps("linearisation")
        G, h = kernels.condense(S, A, B, c)
        laps("condensing")
        self._update_cost(S, x_bar, A, B, h, inferred_points, target, laps)
        groups = self._row_groups(x_bar, G, h) + [self._input_group(u_previous)]
        for g in groups:
            require_finite("a row of the condensed QP", g.rows)
            require_no_nan("a bound of the condensed QP", g.lower, g.upper)
        guess = np.concatenate([u_bar.ravel(), np.zeros(self._prog.num_vars() - nu)])
        solution = self._solve_screened(groups, guess, laps)
        if solution.iteration_limit:  # states deep in a violation: the same iteration, sparse
            if self._fallback is None:
                self._fallback = SparseMpc(s)
            plan = self._fallback.solve(S, previous, inferred_points, target, u_previous)
            plan.status = f"{solution.status}; then sparse: {plan.status}"
            return plan
        z, solve_time, iterations, cost, status = (solution.z, solution.solve_time_s, solution.iterations,
                                                   solution.cost, solution.status)
        success = solution.success and bool(np.all(np.isfinite(z)))
        u = z[:nu].reshape(N, 6)
        x = np.vstack([S, (G.reshape(12 * N, nu) @ z[:nu]).reshape(N, 12) + h])
        laps("extraction")
        return Plan(u=u, x=x, success=success, solve_time_s=solve_time, iterations=iterations,
                    cost=cost, status=status, timings=laps.timings)

    def _update_cost(self, S, x_bar, A, B, h, inferred_points, target, laps) -> None:
        """The condensed cost 0.5 U' H U + gradient' U of the stage costs, written into the program."""
        Q, b = state_cost_terms(self.settings, S, x_bar[1:], inferred_points, target)
        H, gradient = kernels.condensed_cost(A, B, h, Q, b, self._input_weight)
        require_finite("the condensed QP's cost", H, gradient)
        laps("cost")
        self._cost.evaluator().UpdateCoefficients(H, gradient, 0.0, is_convex=True)
        laps("coefficient_updates")

    def _input_group(self, u_previous) -> "_RowGroup":
        """The input bounds as a row group: U^r (+) U^h, the first input within
        the rate limit of the wrench applied last."""
        s, N = self.settings, self.settings.horizon
        input_lower, input_upper = np.tile(-s.u_max, N), np.tile(s.u_max, N)
        input_lower[:6], input_upper[:6] = first_input_bounds(s, u_previous)
        return _RowGroup(self._input_bounds, self._input_columns, self._input_rows, input_lower, input_upper,
                         self._input_band, fixed_rows=True)

    def _write_rows(self, groups, keep) -> None:
        """Each group's kept rows into the program; a row left out is written
        as an empty row without bounds."""
        for g, kept in zip(groups, keep):
            if g.fixed_rows:
                g.binding.evaluator().set_bounds(np.where(kept, g.lower, -np.inf), np.where(kept, g.upper, np.inf))
            else:
                data, indices, indptr, lower, upper = kernels.screened_csc(g.rows, g.lower, g.upper, kept)
                g.binding.evaluator().UpdateCoefficients(
                    csc_matrix((data, indices, indptr), shape=g.rows.shape), lower, upper)

    def _solve_screened(self, groups, guess, laps):
        """Solve with the rows far from their bounds at the linearisation point
        left out; a solution that violates one of them is solved again with
        every row of that group (so at most one solve more per group).
        Returns a _Solution (``iteration_limit`` when DAQP hit it)."""
        keep = [kernels.rows_near_bounds(g.rows, guess[g.columns], g.lower, g.upper, g.band) for g in groups]
        laps("rows")
        for _ in range(len(groups) + 1):
            self._write_rows(groups, keep)
            laps("coefficient_updates")
            if self._daqp is not None:
                result = self._daqp.solve(initial_guess=guess)
                z, success, iterations, solve_time = result.z, result.success, result.iterations, result.solve_time_s
                laps("qp_assembly")
                laps.timings["qp_assembly"] -= solve_time
                laps.timings["daqp"] += solve_time
                cost, status = result.cost, result.status
                if not success:
                    return _Solution(z, success, iterations, solve_time, cost, status, iteration_limit=True)
            else:
                result = self._clarabel.Solve(self._prog, guess, self._options)
                z, success = result.get_x_val(), bool(result.is_success())
                iterations, solve_time = solver_iterations_and_time(result)
                cost, status = float(result.get_optimal_cost()), str(result.get_solution_result())
            if not success:
                break
            violated_groups = [index for index, g in enumerate(groups)
                               if np.any(~keep[index] & kernels.violated_rows(g.rows, z[g.columns], g.lower, g.upper,
                                                                              1e-6))]
            if not violated_groups:
                break
            for index in violated_groups:
                keep[index] = np.ones_like(keep[index])
            guess = z
            laps("rows")
        return _Solution(z, success, iterations, solve_time, cost, status)

    def _row_groups(self, x_bar, G, h) -> list:
        """The QP's rows in the inputs (and slacks), by kind (_RowGroup)."""
        s = self.settings
        x = np.ascontiguousarray(x_bar[1:])
        a, lb = kernels.wall_rows(x, s.sample_points_O, self._wall_points, self._wall_normals, s.rows_per_stage,
                                  s.activation_distance_m, s.safety_margin)
        if self._box_centers is not None:
            a_box, lb_box = kernels.box_rows(x, s.half_size, self._box_centers, self._box_half_sizes,
                                             s.activation_distance_m, s.safety_margin)
            a, lb = np.concatenate([a, a_box], axis=1), np.concatenate([lb, lb_box], axis=1)
        rows, lower = kernels.obstacle_group(a, lb, G, h)
        groups = [_RowGroup(self._obstacle_rows, self._obstacle_columns, rows, lower, self._obstacle_upper,
                            self._obstacle_band)]
        if self._speed_rows is not None:
            J, offset = kernels.speed_rows(x)
            rows, upper = kernels.speed_group(J, offset, G, h, self._speed_limits)
            groups.append(_RowGroup(self._speed_rows, self._speed_columns, rows, self._speed_lower, upper,
                                    self._speed_band))
        rows, upper = kernels.tilt_group(G, h, s.max_tilt)
        groups.append(_RowGroup(self._tilt_rows, self._tilt_columns, rows, self._tilt_lower, upper, self._tilt_band))
        if self._rate_rows is not None:
            groups.append(_RowGroup(self._rate_rows, self._input_columns, self._rate_A, self._rate_lower,
                                    -self._rate_lower, self._rate_band, fixed_rows=True))
        return groups
