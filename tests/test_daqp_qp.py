"""The DAQP adapter against Drake's Clarabel on the same MathematicalProgram."""

import numpy as np
import pytest
from pydrake.solvers import ClarabelSolver, MathematicalProgram

from cotransport.systems.mpc.daqp_qp import DaqpQpSolver


def _random_qp(seed, n=12, m=20):
    rng = np.random.default_rng(seed)
    prog = MathematicalProgram()
    x = prog.NewContinuousVariables(n, "x")
    y = prog.NewContinuousVariables(3, "y")
    L = rng.normal(size=(n, n))
    prog.AddQuadraticCost(L @ L.T + np.eye(n), rng.normal(size=n), 1.5, x, is_convex=True)
    prog.AddQuadraticCost(np.eye(3), np.zeros(3), y, is_convex=True)
    prog.AddLinearCost(rng.normal(size=3), 0.25, y)
    prog.AddBoundingBoxConstraint(-1.0, 1.0, x)
    prog.AddBoundingBoxConstraint(-0.5, np.inf, y)
    A = rng.normal(size=(m, n + 3))
    prog.AddLinearConstraint(A, np.full(m, -np.inf), rng.uniform(0.1, 1.0, m), np.concatenate([x, y]))
    E = rng.normal(size=(2, n))
    prog.AddLinearEqualityConstraint(E, 0.1 * rng.normal(size=2), x)
    prog.AddLinearConstraint(np.zeros((2, n)), np.full(2, -np.inf), np.full(2, np.inf), x)  # no bounds: left out
    return prog


@pytest.mark.parametrize("seed", range(5))
def test_daqp_matches_clarabel_on_random_qps(seed):
    prog = _random_qp(seed)
    reference = ClarabelSolver().Solve(prog)
    assert reference.is_success()
    result = DaqpQpSolver(prog).solve()
    assert result.success, result.status
    np.testing.assert_allclose(result.z, reference.get_x_val(), atol=1e-5)
    assert result.cost == pytest.approx(reference.get_optimal_cost(), rel=1e-6, abs=1e-6)


def test_coefficients_updated_in_place_are_read_at_each_solve():
    prog = MathematicalProgram()
    x = prog.NewContinuousVariables(2, "x")
    cost = prog.AddQuadraticCost(np.eye(2), np.array([-1.0, 0.0]), x, is_convex=True)
    solver = DaqpQpSolver(prog)
    np.testing.assert_allclose(solver.solve().z, [1.0, 0.0], atol=1e-9)
    cost.evaluator().UpdateCoefficients(np.eye(2), np.array([0.0, -2.0]), 0.0, is_convex=True)
    np.testing.assert_allclose(solver.solve().z, [0.0, 2.0], atol=1e-9)


def test_an_infeasible_program_is_reported_not_solved():
    prog = MathematicalProgram()
    x = prog.NewContinuousVariables(2, "x")
    prog.AddQuadraticCost(np.eye(2), np.zeros(2), x, is_convex=True)
    prog.AddLinearConstraint(np.array([[1.0, 1.0]]), [2.0], [np.inf], x)
    prog.AddBoundingBoxConstraint(-0.5, 0.5, x)
    assert not DaqpQpSolver(prog).solve().success


def test_a_program_with_a_nonlinear_part_is_refused():
    prog = MathematicalProgram()
    x = prog.NewContinuousVariables(2, "x")
    prog.AddCost(lambda z: z[0] ** 4, x[:1])
    with pytest.raises(ValueError, match="quadratic and linear costs"):
        DaqpQpSolver(prog)


def test_a_semidefinite_hessian_is_handed_to_daqp_as_it_is():
    """No Cholesky factor (the least-distance form needs one): DAQP
    regularises the problem itself, and the answer is Clarabel's."""
    prog = MathematicalProgram()
    x = prog.NewContinuousVariables(3, "x")
    prog.AddQuadraticCost(np.diag([2.0, 1.0, 0.0]), np.array([-1.0, 0.5, 1.0]), x, is_convex=True)
    prog.AddBoundingBoxConstraint(-1.0, 1.0, x)
    result = DaqpQpSolver(prog).solve()
    assert result.success, result.status
    np.testing.assert_allclose(result.z, ClarabelSolver().Solve(prog).get_x_val(), atol=1e-6)


def test_variables_without_bounds_and_a_warm_start_give_the_same_solution():
    prog = _random_qp(11)
    free = prog.NewContinuousVariables(2, "free")
    prog.AddQuadraticCost(np.eye(2), np.array([1.0, -2.0]), free, is_convex=True)
    reference = ClarabelSolver().Solve(prog)
    solver = DaqpQpSolver(prog)
    cold = solver.solve()
    warm = solver.solve(initial_guess=reference.get_x_val())
    for result in (cold, warm):
        assert result.success, result.status
        np.testing.assert_allclose(result.z, reference.get_x_val(), atol=1e-5)
    np.testing.assert_allclose(cold.z[-2:], [-1.0, 2.0], atol=1e-9)
