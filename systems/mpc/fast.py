"""FastMpc: the real-time iteration of problem (2) as one condensed QP per
step, solved by DAQP (see :mod:`cotransport.systems.mpc`)."""

import dataclasses as dc
import time
import typing

import numpy as np
from pydrake.solvers import ClarabelSolver, MathematicalProgram, SolverOptions

from cotransport.systems.mpc import kernels
from cotransport.systems.mpc.daqp_qp import DenseQp
from cotransport.systems.mpc.settings import MpcSettings, Plan
from cotransport.systems.mpc.sparse import SparseMpc
from cotransport.systems.mpc.terms import (first_input_bounds, free_step, held_from_present, linearisation,
                                           require_finite, require_no_nan, solver_iterations_and_time,
                                           state_cost_terms)

# A warm plan whose slacks sum above this (m, m/s, rad) is solved again cold (FastMpc.solve).
_RETRY_SLACK = 1e-4
_SLACK_CURVATURE = 1.0  # quadratic weight on the slacks, per m² (their L1 weight is slack_weight)

# Screening (FastMpc): a row enters the QP only if, at the linearisation
# point, it is within a band of its bound: obstacle rows within this many
# metres, the speed, tilt, rate and input-bound rows within _BAND_FRACTION of
# their limit. A solution that violates a row left out is solved again with
# the rows near their bounds at that solution (after _INCREMENTAL_ROUNDS such
# rounds, with every row of its group), so the screening never changes the
# solution, only how many rows the solver carries (and so its speed).
_OBSTACLE_BAND_M = 0.05
_BAND_FRACTION = 0.7
_INCREMENTAL_ROUNDS = 2

# The rate rows of this many first stages, and the first input's bounds,
# enter unscreened: the plan's start changes most from tick to tick, and a
# row left out there was the cause of most second solves.
_RATE_ROWS_ALWAYS_KEPT = 8

# Beyond this many active-set changes (states already deep in a violation
# take thousands) FastMpc solves the step with SparseMpc instead.
_DAQP_ITERATION_LIMIT = 400


class _RowGroup(typing.NamedTuple):
    """One kind of row of the QP, with its bounds and screening band (per row).

    On the predicted states (``stage`` given): lower_r <= c_r' S_{stage_r + 1}
    + sigma_r z[slack_r] <= upper_r, with c_r = ``rows[r]`` (12,), sigma_r =
    ``slack_coefficient[r]`` and slack_r = ``slack_column[r]`` in the QP's
    variables z = [U, obstacle slack, 6 speed slacks, 2 tilt slacks]. On the
    inputs (``stage`` None): lower <= rows[r]' z[columns] <= upper;
    ``variable_bounds``: rows is the identity, bounds on the variables."""

    rows: np.ndarray
    lower: np.ndarray
    upper: np.ndarray
    band: np.ndarray
    stage: np.ndarray | None = None
    slack_column: np.ndarray | None = None
    slack_coefficient: np.ndarray | None = None
    columns: np.ndarray | None = None
    variable_bounds: bool = False
    name: str = ""  # the key of its multipliers in Plan.duals
    per_stage: int = 0  # rows per stage, in stage order (the warm start shifts them by one stage)

    def values(self, x: np.ndarray, z: np.ndarray) -> np.ndarray:
        """The rows' values at the predicted states x (N, 12) and variables z."""
        if self.stage is None:
            return self.rows @ z[self.columns]
        return kernels.state_row_values(self.stage, self.rows, self.slack_column, self.slack_coefficient, x, z)


# The slacks' bounds (>= 0), whose multipliers the warm start keeps too.
_SLACK_BOUNDS = _RowGroup(np.zeros((9, 0)), np.zeros(9), np.full(9, np.inf), np.zeros(9), name="slack")

# The parts of FastMpc.solve whose wall time a Plan reports (Plan.timings).
FAST_UPDATE_PARTS = ("linearisation", "condensing", "cost", "rows", "qp_assembly", "daqp", "extraction")


class _Solution(typing.NamedTuple):
    """The QP's solution (FastMpc._solve_screened), x the predicted states S_1..S_N."""

    z: np.ndarray
    x: np.ndarray
    success: bool
    iterations: int
    solve_time_s: float
    cost: float
    status: str
    iteration_limit: bool = False  # DAQP stopped at its iteration limit
    duals: dict | None = None  # the multipliers per row group (Plan.duals)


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
    G_k U + h_k, so the QP's variables are the N inputs and the slacks:
    z = [U, one obstacle slack, six speed slacks, two tilt slacks], each
    slack shared by the horizon (the largest excess over its limit) with an
    exact L1 penalty. ``solve`` forms the QP's dense arrays from its
    arguments alone, so it carries nothing from call to call (the warm start
    is the ``previous`` plan the caller keeps in its Context). ``qp_solver``
    "daqp" (default) hands them to DAQP's dual active set
    (:class:`cotransport.systems.mpc.daqp_qp.DenseQp`); "clarabel" writes them
    into a ``MathematicalProgram`` built once and solves it with Drake's
    Clarabel (the check of the DAQP path).
    """

    def __init__(self, settings: MpcSettings, qp_solver: str = "daqp"):
        self.settings = s = settings
        N = s.horizon
        self._nu = nu = 6 * N
        self._n = n = nu + 9
        if qp_solver not in ("daqp", "clarabel"):
            raise ValueError(f"qp_solver must be 'daqp' or 'clarabel', got {qp_solver!r}")
        self._qp_solver = qp_solver
        # The slacks' part of the cost: an exact L1 penalty, plus a small
        # quadratic term that keeps the Hessian positive definite (DAQP
        # factorises it); and their bounds, >= 0.
        self._slack_gradient = np.full(9, s.slack_weight)
        self._slack_lower, self._slack_upper = np.zeros(9), np.full(9, np.inf)
        if s.rate_limit is not None:
            D = np.zeros((6 * (N - 1), nu))
            for k in range(1, N):
                D[6 * (k - 1):6 * k, 6 * k:6 * k + 6] = np.eye(6)
                D[6 * (k - 1):6 * k, 6 * (k - 1):6 * k] = -np.eye(6)
            self._rate_A, self._rate_lower = D, np.tile(-s.rate_limit, N - 1)
            self._rate_band = -_BAND_FRACTION * self._rate_lower
            self._rate_band[:6 * _RATE_ROWS_ALWAYS_KEPT] = np.inf
        else:
            self._rate_A = None
        # The rows on the states: each row's stage, its slack's column in z
        # and coefficient (obstacle rows: + slack >= lb; speed and tilt rows:
        # - slack <= limit), and the tilt rows, which do not change.
        R = s.obstacle_rows_per_stage
        self._input_columns = np.arange(nu)
        self._obstacle_layout = (np.repeat(np.arange(N), R), np.full(N * R, nu), np.ones(N * R))
        self._speed_layout = (np.repeat(np.arange(N), 12), nu + 1 + np.tile(np.arange(6), 2 * N), -np.ones(12 * N))
        tilt = np.zeros((N, 4, 12))
        tilt[:, [0, 1], [3, 4]], tilt[:, [2, 3], [3, 4]] = 1.0, -1.0
        self._tilt_group = _RowGroup(tilt.reshape(4 * N, 12), np.full(4 * N, -np.inf), np.full(4 * N, s.max_tilt),
                                     np.full(4 * N, _BAND_FRACTION * s.max_tilt), np.repeat(np.arange(N), 4),
                                     nu + 7 + np.tile(np.arange(2), 2 * N), -np.ones(4 * N), name="tilt",
                                     per_stage=4)
        self._speed_limits = np.concatenate([np.full(3, s.speed_limit), np.full(3, s.angular_speed_limit)])
        self._has_speed_rows = bool(np.all(np.isfinite(self._speed_limits)))
        self._input_weight = np.tile(2 * s.Q_i, N)
        # The bounds that do not change, and the screening bands, per row.
        self._obstacle_upper = np.full(N * R, np.inf)
        self._obstacle_band = np.full(N * R, _OBSTACLE_BAND_M)
        self._speed_lower = np.full(12 * N, -np.inf)
        self._speed_band = _BAND_FRACTION * np.tile(self._speed_limits, 2 * N)
        # The input bounds as rows (the identity), for the screening.
        self._input_rows = np.eye(nu)
        self._input_band = _BAND_FRACTION * np.tile(s.u_max, N)
        self._input_band[:6] = np.inf
        walls = s.half_spaces.all
        self._wall_points = np.array([o.point for o in walls], float).reshape(-1, 3)
        self._wall_normals = np.array([o.normal for o in walls], float).reshape(-1, 3)
        self._box_centers = np.array([o.center for o in s.boxes], float) if s.boxes else None
        self._box_half_sizes = np.array([o.half_size for o in s.boxes], float) if s.boxes else None
        self._fallback = None  # a SparseMpc, built when first needed
        if qp_solver == "clarabel":
            self._build_program()

    def _build_program(self) -> None:
        """The QP as a MathematicalProgram for Clarabel, built once: one
        quadratic cost, the variables' bounds and every row the screening may
        keep; ``_solve_clarabel`` writes its numbers."""
        s, N, n = self.settings, self.settings.horizon, self._n
        rows = (N * s.obstacle_rows_per_stage + (12 * N if self._has_speed_rows else 0) + 4 * N
                + (0 if self._rate_A is None else len(self._rate_A)))
        prog = self._prog = MathematicalProgram()
        z = prog.NewContinuousVariables(n, "z")
        self._program_cost = prog.AddQuadraticCost(np.eye(n), np.zeros(n), z, is_convex=True)
        self._program_bounds = prog.AddBoundingBoxConstraint(np.zeros(n), np.zeros(n), z)
        self._program_rows = prog.AddLinearConstraint(np.zeros((rows, n)), np.full(rows, -np.inf),
                                                      np.full(rows, np.inf), z)
        self._clarabel = ClarabelSolver()
        self._options = SolverOptions()
        self._options.SetOption(ClarabelSolver.id(), "iterative_refinement_enable", False)

    def solve(self, S: np.ndarray, previous: Plan | None = None,
              inferred_points: np.ndarray | None = None, target: np.ndarray | None = None,
              u_previous: np.ndarray | None = None) -> Plan:
        """One real-time iteration from S; ``target`` overrides S_tar (a waypoint),
        ``u_previous`` is the wrench applied last (for the rate limit; None: free).

        A warm-started plan that cannot meet its soft constraints (slack above
        ``_RETRY_SLACK``) is solved again from a cold linearisation at S, and
        the plan with the smaller slack is kept: the previous plan's states,
        where the object did not follow them, can put a box's linearised
        distance on the wrong face (docs/mpc.md, *The warm start's trap*)."""
        S = np.asarray(S, float)
        if not np.all(np.isfinite(S)):
            raise FloatingPointError(f"object state is not finite: {S}")
        S_free = free_step(self.settings, S)  # the margin's rule reads it (terms.held_from_present)
        plan = self._solve_from(S, S_free, previous, inferred_points, target, u_previous)
        if previous is None or not plan.slack > _RETRY_SLACK:
            return plan
        cold = self._solve_from(S, S_free, None, inferred_points, target, u_previous)
        if cold.success and cold.slack < plan.slack - _RETRY_SLACK:
            cold.status = f"{cold.status}; cold start (the warm plan's slack {plan.slack:.3g})"
            cold.solve_time_s += plan.solve_time_s
            return cold
        return plan

    def _solve_from(self, S, S_free, previous, inferred_points, target, u_previous) -> Plan:
        """:meth:`solve`'s one real-time iteration, linearised at ``previous`` shifted (None: at S)."""
        s = self.settings
        N, nu = s.horizon, self._nu
        laps = _Laps()
        x_bar, u_bar, A, B, c = linearisation(s, S, previous)
        laps("linearisation")
        G, h = kernels.condense(S, A, B, c)
        require_finite("the condensed dynamics", G, h)
        laps("condensing")
        hessian, gradient = self._cost(S, x_bar, A, B, h, inferred_points, target)
        laps("cost")
        groups = self._row_groups(S, S_free, x_bar) + [self._input_group(u_previous)]
        for g in groups:
            require_finite("a row of the condensed QP", g.rows)
            require_no_nan("a bound of the condensed QP", g.lower, g.upper)
        guess = np.concatenate([u_bar.ravel(), np.zeros(self._n - nu)])
        solution = self._solve_screened(hessian, gradient, groups, guess, G, h, laps,
                                        self._shifted_duals(previous, groups))
        if solution.iteration_limit:  # states deep in a violation: the same iteration, sparse
            if self._fallback is None:
                self._fallback = SparseMpc(s)
            plan = self._fallback.solve(S, previous, inferred_points, target, u_previous)
            plan.status = f"{solution.status}; then sparse: {plan.status}"
            return plan
        success = solution.success and bool(np.all(np.isfinite(solution.z)))
        x = np.vstack([S, solution.x])
        laps("extraction")
        return Plan(u=solution.z[:nu].reshape(N, 6), x=x, success=success, solve_time_s=solution.solve_time_s,
                    iterations=solution.iterations, cost=solution.cost, status=solution.status,
                    timings=laps.timings, duals=solution.duals, slack=float(np.sum(solution.z[nu:])))

    @staticmethod
    def _shifted_duals(previous: Plan | None, groups) -> dict | None:
        """The previous plan's multipliers moved one stage on, as the plan
        itself is (the last stage's repeated): DAQP's starting active set."""
        if previous is None or not previous.success or not previous.duals:
            return None
        duals = {}
        for g in groups + [_SLACK_BOUNDS]:
            old = previous.duals.get(g.name)
            if old is None or len(old) != len(g.rows):
                return None
            p = g.per_stage
            duals[g.name] = np.concatenate([old[p:], old[len(old) - p:]]) if p else old
        return duals

    def _predicted_states(self, G, h, z) -> np.ndarray:
        """S_1..S_N (N, 12) of the condensed dynamics for the inputs in z."""
        N, nu = self.settings.horizon, self._nu
        return (G.reshape(12 * N, nu) @ z[:nu]).reshape(N, 12) + h

    def _cost(self, S, x_bar, A, B, h, inferred_points, target):
        """The QP's cost 0.5 z' H z + f' z: the condensed stage costs on U
        and the slacks' penalty. Returns (H (n, n), f (n,))."""
        Q, b = state_cost_terms(self.settings, S, x_bar[1:], inferred_points, target)
        H_u, gradient_u = kernels.condensed_cost(A, B, h, Q, b, self._input_weight)
        require_finite("the condensed QP's cost", H_u, gradient_u)
        nu, n = self._nu, self._n
        H = np.zeros((n, n))
        H[:nu, :nu] = H_u
        H[np.arange(nu, n), np.arange(nu, n)] = 2 * _SLACK_CURVATURE
        return H, np.concatenate([gradient_u, self._slack_gradient])

    def _input_group(self, u_previous) -> "_RowGroup":
        """The input bounds as a row group: U^r (+) U^h, the first input within
        the rate limit of the wrench applied last."""
        s, N = self.settings, self.settings.horizon
        input_lower, input_upper = np.tile(-s.u_max, N), np.tile(s.u_max, N)
        input_lower[:6], input_upper[:6] = first_input_bounds(s, u_previous)
        return _RowGroup(self._input_rows, input_lower, input_upper, self._input_band, columns=self._input_columns,
                         variable_bounds=True, name="input", per_stage=6)

    def _assemble(self, groups, keep, G, h, all_rows: bool = False):
        """The kept rows as the dense QP's constraints, the rows on the states
        projected on the condensed inputs (S_k+1 = G[k] U + h[k]): (bounds on z
        (2, n), rows A (m, n), their bounds (2, m)); ``all_rows``: every row of
        every group, the ones left out empty and without bounds (the program's
        fixed shape)."""
        nu = self._nu
        variable_bounds = np.empty((2, self._n))
        variable_bounds[0, nu:], variable_bounds[1, nu:] = self._slack_lower, self._slack_upper
        general = [(g, kept) for g, kept in zip(groups, keep) if not g.variable_bounds]
        for g, kept in zip(groups, keep):
            if g.variable_bounds:
                variable_bounds[0, g.columns] = np.where(kept, g.lower, -np.inf)
                variable_bounds[1, g.columns] = np.where(kept, g.upper, np.inf)
        count = sum(len(g.rows) if all_rows else int(np.count_nonzero(kept)) for g, kept in general)
        rows = np.zeros((count, self._n))
        row_bounds = np.empty((2, count))
        offset = 0
        for g, kept in general:
            if g.stage is None:
                offset = kernels.gather_rows(g.rows, g.columns, g.lower, g.upper, kept, rows, row_bounds, offset,
                                             all_rows)
            else:
                offset = kernels.gather_state_rows(g.stage, g.rows, g.slack_column, g.slack_coefficient, g.lower,
                                                   g.upper, kept, G, h, rows, row_bounds, offset, all_rows)
        return variable_bounds, rows, row_bounds

    def _solve_screened(self, hessian, gradient, groups, guess, G, h, laps, duals=None):
        """Solve with the rows far from their bounds at the linearisation point
        (the condensed dynamics' states for the guess) left out; a solution
        that violates one of them is solved again with the rows near their
        bounds at that solution added (after _INCREMENTAL_ROUNDS such rounds,
        every row of the groups still violated), until no row left out is
        violated: the solution of the QP with every row. Returns a _Solution
        (``iteration_limit`` when DAQP hit it)."""
        x = self._predicted_states(G, h, guess)
        keep = []
        for g in groups:
            value = g.values(x, guess)
            keep.append((value > g.upper - g.band) | (value < g.lower + g.band))
        laps("rows")
        if self._qp_solver == "daqp":
            start = time.perf_counter()
            qp = DenseQp(hessian, gradient)  # factorised once for every solve below
            solve_time = time.perf_counter() - start
            laps("daqp")
        for round_ in range(_INCREMENTAL_ROUNDS + 2):
            if self._qp_solver == "daqp":
                variable_bounds, rows, row_bounds = self._assemble(groups, keep, G, h)
                require_finite("the condensed QP's rows", rows)
                laps("qp_assembly")
                lower = np.concatenate([variable_bounds[0], row_bounds[0]])
                upper = np.concatenate([variable_bounds[1], row_bounds[1]])
                dual_start = None if duals is None else self._dual_start(groups, keep, duals)
                result = qp.solve(rows, lower, upper, initial_guess=guess, dual_start=dual_start,
                                  iter_limit=_DAQP_ITERATION_LIMIT)
                if not result.success and dual_start is not None:  # the warm start, not the QP, may be the cause
                    solve_time += result.solve_time_s
                    result = qp.solve(rows, lower, upper, initial_guess=guess, iter_limit=_DAQP_ITERATION_LIMIT)
                z, success, iterations = result.z, result.success, result.iterations
                solve_time += result.solve_time_s
                cost, status = result.cost, result.status
                laps("daqp")
                if not success:
                    return _Solution(z, x, success, iterations, solve_time, cost, status, iteration_limit=True)
                duals = self._group_duals(groups, keep, result.dual)
            else:
                z, success, iterations, solve_time, cost, status = self._solve_clarabel(hessian, gradient, groups,
                                                                                        keep, guess, G, h)
                laps("daqp")
            x = self._predicted_states(G, h, z)
            if not success:
                break
            violated = False
            for index, g in enumerate(groups):
                value = g.values(x, z)
                left_out_violated = ~keep[index] & ((value > g.upper + 1e-6) | (value < g.lower - 1e-6))
                if np.any(left_out_violated):
                    violated = True
                    # The rows near their bounds at this solution enter, or
                    # after _INCREMENTAL_ROUNDS rounds every row of the group.
                    keep[index] = (np.ones_like(keep[index]) if round_ >= _INCREMENTAL_ROUNDS else
                                   keep[index] | left_out_violated | (value > g.upper - g.band)
                                   | (value < g.lower + g.band))
            if not violated:
                break
            guess = z
            laps("rows")
        return _Solution(z, x, success, iterations, solve_time, cost, status,
                         duals=duals if self._qp_solver == "daqp" else None)

    def _dual_start(self, groups, keep, duals) -> np.ndarray:
        """Multipliers per group (full length) to DAQP's layout for the kept
        rows: the variables' bounds (inputs, slacks), then the rows in the
        order ``_assemble`` writes them."""
        nu, n = self._nu, self._n
        parts = [np.zeros(n)]
        parts[0][nu:] = duals[_SLACK_BOUNDS.name]
        for g, kept in zip(groups, keep):
            if g.variable_bounds:
                parts[0][g.columns] = np.where(kept, duals[g.name], 0.0)
            else:
                parts.append(duals[g.name][kept])
        return np.concatenate(parts)

    def _group_duals(self, groups, keep, dual) -> dict:
        """DAQP's multipliers (see ``_dual_start``) per group, full length
        (zero on the rows left out)."""
        nu, n = self._nu, self._n
        duals = {_SLACK_BOUNDS.name: dual[nu:n].copy()}
        offset = n
        for g, kept in zip(groups, keep):
            full = np.zeros(len(g.rows))
            if g.variable_bounds:
                full[kept] = dual[g.columns][kept]
            else:
                count = int(np.count_nonzero(kept))
                full[kept] = dual[offset:offset + count]
                offset += count
            duals[g.name] = full
        return duals

    def _solve_clarabel(self, hessian, gradient, groups, keep, guess, G, h):
        """The same QP through the program (see ``_build_program``)."""
        variable_bounds, rows, row_bounds = self._assemble(groups, keep, G, h, all_rows=True)
        require_finite("the condensed QP's rows", rows)
        self._program_cost.evaluator().UpdateCoefficients(hessian, gradient, 0.0, is_convex=True)
        self._program_bounds.evaluator().set_bounds(variable_bounds[0], variable_bounds[1])
        self._program_rows.evaluator().UpdateCoefficients(rows, row_bounds[0], row_bounds[1])
        result = self._clarabel.Solve(self._prog, guess, self._options)
        iterations, solve_time = solver_iterations_and_time(result)
        return (result.get_x_val(), bool(result.is_success()), iterations, solve_time,
                float(result.get_optimal_cost()), str(result.get_solution_result()))

    def _row_groups(self, S, S_free, x_bar) -> list:
        """The QP's rows on the predicted states and on the inputs, by kind (_RowGroup);
        the obstacle rows' margin held from S (terms.held_from_present)."""
        s, N = self.settings, self.settings.horizon
        x = np.ascontiguousarray(x_bar[1:])
        a, lb = kernels.wall_rows(x, s.sample_points_O, self._wall_points, self._wall_normals, s.rows_per_stage,
                                  s.activation_distance_m, s.safety_margin)
        if self._box_centers is not None:
            a_box, lb_box = kernels.box_rows(x, s.half_size, self._box_centers, self._box_half_sizes,
                                             s.activation_distance_m, s.safety_margin)
            a, lb = np.concatenate([a, a_box], axis=1), np.concatenate([lb, lb_box], axis=1)
        R = s.obstacle_rows_per_stage
        lb = held_from_present(a, lb, S, S_free, s.safety_margin)
        groups = [_RowGroup(a.reshape(N * R, 12), lb.reshape(N * R), self._obstacle_upper, self._obstacle_band,
                            *self._obstacle_layout, name="obstacle", per_stage=R)]
        if self._has_speed_rows:
            J, offset = kernels.speed_rows(x)  # (v_W, w_B) = J S + offset: rows +J and -J per stage
            groups.append(_RowGroup(np.concatenate([J, -J], axis=1).reshape(12 * N, 12), self._speed_lower,
                                    np.concatenate([self._speed_limits - offset, self._speed_limits + offset],
                                                   axis=1).reshape(12 * N), self._speed_band, *self._speed_layout,
                                    name="speed", per_stage=12))
        groups.append(self._tilt_group)
        if self._rate_A is not None:
            groups.append(_RowGroup(self._rate_A, self._rate_lower, -self._rate_lower, self._rate_band,
                                    columns=self._input_columns, name="rate", per_stage=6))
        return groups
