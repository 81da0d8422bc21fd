"""Solve a convex QP held in a Drake ``MathematicalProgram`` with DAQP.

DAQP (Arnström, Bemporad and Axehill, "A dual active-set solver for embedded
quadratic programming using recursive LDL' updates", IEEE TAC 2022) is a
dense dual active-set solver: for the small dense QPs of a condensed MPC,
warm started from the previous step's active set, it takes a few iterations
of microseconds each, where an interior-point method refactors a large sparse
KKT system some 20 times. Drake does not ship it, so this adapter reads the
program's bindings and hands DAQP the dense problem

    min 0.5 z' H z + f' z   s.t.   lower <= z <= upper (bounding boxes),
                                   lower <= A z <= upper (linear constraints,
                                   equalities flagged as such).

Only the binding types a QP has are accepted (quadratic and linear costs;
bounding-box, linear and linear-equality constraints); anything else raises,
so the adapter never silently drops part of a problem. The variable indices
of every binding are looked up once: the program's structure must not change
after the first solve (its coefficients may, which is how the MPC uses it).
Rows whose two bounds are infinite are left out.
"""

from __future__ import annotations

import dataclasses as dc
import time

import numpy as np
from pydrake.solvers import MathematicalProgram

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


class DaqpQpSolver:
    """Assemble and solve; see the module doc."""

    def __init__(self, prog: MathematicalProgram, **settings):
        import daqp  # imported here so that the rest of the package works without it
        self._daqp = daqp
        self._prog = prog
        self._settings = {"iter_limit": 2000, **settings}
        supported = (len(prog.quadratic_costs()) + len(prog.linear_costs())
                     + len(prog.bounding_box_constraints()) + len(prog.linear_constraints())
                     + len(prog.linear_equality_constraints()))
        total = len(prog.GetAllCosts()) + len(prog.GetAllConstraints())
        if supported != total:
            raise ValueError("DaqpQpSolver takes quadratic and linear costs and bounding-box, linear "
                             "and linear-equality constraints only")
        index = prog.FindDecisionVariableIndices
        self._quadratic = [(b, np.asarray(index(b.variables()))) for b in prog.quadratic_costs()]
        self._linear_costs = [(b, np.asarray(index(b.variables()))) for b in prog.linear_costs()]
        self._boxes = [(b, np.asarray(index(b.variables()))) for b in prog.bounding_box_constraints()]
        self._rows = [(b, np.asarray(index(b.variables())), False) for b in prog.linear_constraints()]
        self._rows += [(b, np.asarray(index(b.variables())), True)
                       for b in prog.linear_equality_constraints()]

    def solve(self, initial_guess: np.ndarray | None = None) -> QpResult:
        """Solve with the program's current coefficients; ``initial_guess``
        (a primal point) sets DAQP's starting active set."""
        n = self._prog.num_vars()
        H = np.zeros((n, n))
        f = np.zeros(n)
        constant = 0.0
        for binding, idx in self._quadratic:
            e = binding.evaluator()
            H[np.ix_(idx, idx)] += e.Q()
            f[idx] += e.b()
            constant += e.c()
        for binding, idx in self._linear_costs:
            e = binding.evaluator()
            f[idx] += e.a()
            constant += e.b()
        lower, upper = np.full(n, -np.inf), np.full(n, np.inf)
        for binding, idx in self._boxes:
            e = binding.evaluator()
            np.maximum.at(lower, idx, e.lower_bound())
            np.minimum.at(upper, idx, e.upper_bound())
        blocks, row_lower, row_upper, senses = [], [], [], []
        for binding, idx, equality in self._rows:
            e = binding.evaluator()
            lb, ub = e.lower_bound(), e.upper_bound()
            keep = np.isfinite(lb) | np.isfinite(ub)
            if not np.any(keep):
                continue
            block = np.zeros((int(np.count_nonzero(keep)), n))
            block[:, idx] = e.GetDenseA()[keep]
            blocks.append(block)
            row_lower.append(lb[keep])
            row_upper.append(ub[keep])
            senses.append(np.full(block.shape[0], _SENSE_EQUALITY if equality else 0, dtype=np.int32))
        A = np.vstack(blocks) if blocks else np.zeros((0, n))
        blower = np.concatenate([lower] + row_lower)
        bupper = np.concatenate([upper] + row_upper)
        sense = np.concatenate([np.zeros(n, dtype=np.int32)] + senses)
        blower = np.clip(np.nan_to_num(blower, neginf=-_INFINITY), -_INFINITY, _INFINITY)
        bupper = np.clip(np.nan_to_num(bupper, posinf=_INFINITY), -_INFINITY, _INFINITY)
        kwargs = dict(self._settings)
        if initial_guess is not None:
            kwargs["primal_start"] = np.ascontiguousarray(initial_guess, float)
        start = time.perf_counter()
        z, fval, exitflag, info = self._daqp.solve(np.ascontiguousarray(H), f, np.ascontiguousarray(A),
                                                    bupper, blower, sense, **kwargs)
        elapsed = time.perf_counter() - start
        z = np.asarray(z, float)
        success = exitflag == 1 and bool(np.all(np.isfinite(z)))
        return QpResult(z=z, success=success, iterations=int(info.get("iterations", 0)),
                        cost=float(fval) + constant, status=f"daqp exitflag {exitflag}",
                        solve_time_s=elapsed)
