"""Solve a dense convex QP, or one held in a Drake ``MathematicalProgram``, with DAQP.

DAQP (Arnström, Bemporad and Axehill, "A dual active-set solver for embedded
quadratic programming using recursive LDL' updates", IEEE TAC 2022) is a
dense dual active-set solver: for the small dense QPs of a condensed MPC,
warm started from the previous step's active set, it takes a few iterations
of microseconds each, where an interior-point method refactors a large sparse
KKT system some 20 times. Drake does not ship it. :class:`DenseQp` takes the
dense problem

    min 0.5 z' H z + f' z   s.t.   lower <= z <= upper,
                                   lower <= A z <= upper (equalities flagged as such)

(the MPC forms its arrays directly), factorises H once with LAPACK and
hands DAQP the least-distance form, for as many row sets as asked on the
same factor, started from a primal point or from multipliers: the same
solution, and at the MPC's size (129 variables) faster than DAQP's own,
unblocked setup. :class:`DaqpQpSolver` reads a program's bindings into
that dense problem.

Only the binding types a QP has are accepted (quadratic and linear costs;
bounding-box, linear and linear-equality constraints); anything else raises,
so the adapter never silently drops part of a problem. The variable indices
of every binding are looked up once: the program's structure must not change
after the first solve (its coefficients may). Rows whose two bounds are
infinite are left out.
"""

from __future__ import annotations

import dataclasses as dc
import time

import numpy as np
from pydrake.solvers import MathematicalProgram
from scipy.linalg.lapack import dpotrf, dtrtrs

_SENSE_EQUALITY = 5
_INFINITY = 1e30


@dc.dataclass
class QpResult:
    z: np.ndarray
    success: bool
    iterations: int
    cost: float
    status: str
    solve_time_s: float
    exitflag: int = 0
    # The multipliers of [z; A z]'s bounds (n + m; > 0 an upper bound
    # active, < 0 a lower one), as DAQP's dual_start takes them.
    dual: np.ndarray | None = None


class DenseQp:
    """min 0.5 z'Hz + f'z s.t. lower <= [z; A z] <= upper, for one H and f
    and any number of row sets (:meth:`solve`), by DAQP on the least-distance
    form: with H = L L' (LAPACK, once) and z = L'^-1 v the problem is min
    0.5 v'v + (L^-1 f)'v s.t. the rows [I_b; A] L'^-1 v within the same
    bounds (the bounded variables' bounds become rows). DAQP's own setup
    factorises H and forms those rows with unblocked loops; here one
    triangular solve with BLAS does it. Same solution and cost; a Hessian
    that is not positive definite goes to DAQP as it is (it regularises)."""

    def __init__(self, H: np.ndarray, f: np.ndarray):
        import daqp
        self._daqp = daqp
        self._H, self._f = H, np.asarray(f, float)
        self._L, info = dpotrf(H, lower=1, clean=1)
        if info != 0:
            self._L = None
        else:
            self._f_v, _ = dtrtrs(self._L, self._f, lower=1)

    def solve(self, A, lower, upper, sense=None, initial_guess=None, dual_start=None, **settings) -> QpResult:
        """Bounds beyond ±1e30 are none; ``sense`` 5 marks an equality row;
        ``settings`` are DAQP's (``iter_limit``, ...); ``initial_guess`` a
        primal point, ``dual_start`` multipliers (n + m, as
        :attr:`QpResult.dual`), either of which sets DAQP's starting active
        set (the multipliers, when both are given)."""
        n, L = len(self._f), self._L
        sense = np.zeros(n + len(A), dtype=np.int32) if sense is None else np.asarray(sense, dtype=np.int32)
        lower = np.clip(np.asarray(lower, float), -_INFINITY, _INFINITY)
        upper = np.clip(np.asarray(upper, float), -_INFINITY, _INFINITY)
        start = time.perf_counter()
        kwargs = dict(settings)
        if L is None:
            if initial_guess is not None:
                kwargs["primal_start"] = np.ascontiguousarray(initial_guess, float)
            if dual_start is not None:
                kwargs["dual_start"] = np.ascontiguousarray(dual_start, float)
            z, fval, exitflag, details = self._daqp.solve(np.ascontiguousarray(self._H), self._f,
                                                          np.ascontiguousarray(A), upper, lower, sense, **kwargs)
            z = np.asarray(z, float)
            keep = np.arange(n + len(A))
        else:
            # Variables without bounds give no row.
            bounded = np.flatnonzero((lower[:n] > -_INFINITY) | (upper[:n] < _INFINITY))
            keep = np.concatenate([bounded, n + np.arange(len(A))])
            E = np.zeros((len(bounded) + len(A), n))
            E[np.arange(len(bounded)), bounded] = 1.0
            E[len(bounded):] = A
            rows_T, _ = dtrtrs(L, E.T, lower=1)  # L^-1 E' (n, rows): its transpose is C-ordered
            if initial_guess is not None:
                kwargs["primal_start"] = np.ascontiguousarray(L.T @ np.asarray(initial_guess, float))
            if dual_start is not None:
                kwargs["dual_start"] = np.ascontiguousarray(np.asarray(dual_start, float)[keep])
            v, fval, exitflag, details = self._daqp.solve(_identity(n), self._f_v, rows_T.T, upper[keep],
                                                          lower[keep], sense[keep], **kwargs)
            z, _ = dtrtrs(L, np.asarray(v, float), lower=1, trans=1)
        dual = np.zeros(n + len(A))
        if details.get("lam") is not None:
            dual[keep] = details["lam"]
        elapsed = time.perf_counter() - start
        success = exitflag == 1 and bool(np.all(np.isfinite(z)))
        return QpResult(z=z, success=success, iterations=int(details.get("iterations", 0)), cost=float(fval),
                        status=f"daqp exitflag {exitflag}", solve_time_s=elapsed, exitflag=int(exitflag), dual=dual)


_IDENTITIES = {}


def _identity(n: int) -> np.ndarray:
    if n not in _IDENTITIES:
        _IDENTITIES[n] = np.eye(n)
    return _IDENTITIES[n]


class DaqpQpSolver:
    """Assemble and solve; see the module doc."""

    def __init__(self, prog: MathematicalProgram, **settings):
        import daqp  # noqa: F401 (here, so that a missing DAQP fails at construction and the rest works without it)
        self._prog = prog
        self._settings = {"iter_limit": 2000, **settings}
        supported = (len(prog.quadratic_costs()) + len(prog.linear_costs())
                     + len(prog.bounding_box_constraints()) + len(prog.linear_constraints())
                     + len(prog.linear_equality_constraints()))
        total = len(prog.GetAllCosts()) + len(prog.GetAllConstraints())
        if supported != total:
            raise ValueError("DaqpQpSolver takes quadratic and linear costs and bounding-box, linear "
                             "and linear-equality constraints only")

        def index(binding):
            """The binding's columns: a slice when contiguous (as numpy indexes
            them fastest), and the same as an np.ix_ pair for its square block."""
            columns = np.asarray(prog.FindDecisionVariableIndices(binding.variables()))
            if len(columns) and np.array_equal(columns, np.arange(columns[0], columns[0] + len(columns))):
                block = slice(int(columns[0]), int(columns[0]) + len(columns))
                return block, (block, block)
            return columns, np.ix_(columns, columns)

        # Each entry: (binding, (its columns, its square block of H)).
        self._quadratic = [(b, index(b)) for b in prog.quadratic_costs()]
        self._linear_costs = [(b, index(b)) for b in prog.linear_costs()]
        self._boxes = [(b, index(b)) for b in prog.bounding_box_constraints()]
        self._rows = [(b, index(b), False) for b in prog.linear_constraints()]
        self._rows += [(b, index(b), True) for b in prog.linear_equality_constraints()]

    def solve(self, initial_guess: np.ndarray | None = None) -> QpResult:
        """Solve with the program's current coefficients; ``initial_guess``
        (a primal point) sets DAQP's starting active set."""
        n = self._prog.num_vars()
        H = np.zeros((n, n))
        f = np.zeros(n)
        constant = 0.0
        for binding, idx in self._quadratic:
            e = binding.evaluator()
            H[idx[1]] += e.Q()
            f[idx[0]] += e.b()
            constant += e.c()
        for binding, idx in self._linear_costs:
            e = binding.evaluator()
            f[idx[0]] += e.a()
            constant += e.b()
        lower, upper = np.full(n, -np.inf), np.full(n, np.inf)
        for binding, idx in self._boxes:
            e = binding.evaluator()
            np.maximum.at(lower, idx[0], e.lower_bound())
            np.minimum.at(upper, idx[0], e.upper_bound())
        blocks, row_lower, row_upper, senses = [], [], [], []
        for binding, idx, equality in self._rows:
            e = binding.evaluator()
            lb, ub = e.lower_bound(), e.upper_bound()
            keep = np.isfinite(lb) | np.isfinite(ub)
            if not np.any(keep):
                continue
            block = np.zeros((int(np.count_nonzero(keep)), n))
            block[:, idx[0]] = e.GetDenseA()[keep]
            blocks.append(block)
            row_lower.append(lb[keep])
            row_upper.append(ub[keep])
            senses.append(np.full(block.shape[0], _SENSE_EQUALITY if equality else 0, dtype=np.int32))
        A = np.vstack(blocks) if blocks else np.zeros((0, n))
        blower = np.clip(np.concatenate([lower] + row_lower), -_INFINITY, _INFINITY)
        bupper = np.clip(np.concatenate([upper] + row_upper), -_INFINITY, _INFINITY)
        sense = np.concatenate([np.zeros(n, dtype=np.int32)] + senses)
        start = time.perf_counter()
        result = DenseQp(H, f).solve(A, blower, bupper, sense, initial_guess, **self._settings)
        result.cost += constant
        result.solve_time_s = time.perf_counter() - start  # with the factorisation
        return result
