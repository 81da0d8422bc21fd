"""The MPC planner: linearisation, closed loop, obstacles, fallback, reference planner."""

import dataclasses as dc

import numpy as np
import pytest

from cotransport.diagrams.scenario import ScenarioError, load_scenario
from cotransport.diagrams.settings import mpc_settings, obstacle_set
from cotransport.systems.mpc import (FastMpc, MpcDiagnostics, MpcPlanner, ReferencePlanner, SparseMpc, plan_cost,
                                     plan_overlap, plan_violation)
from cotransport.systems.mpc.system import FALLBACK_BRAKE, FALLBACK_SHIFTED
from cotransport.systems.mpc.terms import linearisation
from cotransport.systems.model.object_dynamics import discrete_step
from cotransport.systems.model.obstacles import object_box_penetrations, object_points_W, object_surface_points

from conftest import box, wall


def _closed_loop(settings, steps, S0):
    """The plan applied to the very model it plans with (the total input u*),
    advancing through the route's waypoints as MpcPlanner does."""
    planner = FastMpc(settings)
    route = settings.route if settings.route is not None else np.zeros((1, 3))
    S, previous, waypoint, history, inputs = np.asarray(S0, float), None, 0, [], []
    for _ in range(steps):
        if waypoint < len(route) - 1 and np.linalg.norm(S[0:3] - route[waypoint]) < 0.05:
            waypoint += 1
        plan = planner.solve(S, previous, None, settings.waypoint_target(waypoint))
        assert plan.success, plan.status
        previous = plan
        inputs.append(plan.u[0])
        S = discrete_step(S, plan.u[0], settings.time_step_s, settings.params)
        history.append(S)
    return np.array(history), np.array(inputs)


@pytest.mark.slow
def test_obstacle_free_closed_loop_reaches_the_target_at_rest_within_bounds(scenario):
    settings = mpc_settings(scenario)
    states, inputs = _closed_loop(settings, 200, scenario.start_state)
    final = states[-1]
    assert np.linalg.norm(final[0:3] - scenario.target_state[0:3]) < 0.01
    assert np.linalg.norm(final[6:12]) < 0.01
    assert np.all(np.abs(inputs) <= settings.u_max + 1e-6)
    # The speed limit holds (soft, so to within a mm/s).
    speeds = np.max(np.abs(states[:, 6:9]), axis=1)
    assert speeds.max() <= scenario.controller.mpc.speed_limit_m_per_s + 1e-3


@pytest.mark.slow
def test_plan_goes_around_a_wall_and_a_box_with_the_margin(scenario):
    # A panel 2 cm thick, thinner than the spacing of the sample points.
    scenario.obstacles = [box("block", [0.55, 0.0, 0.45], [1.2, 0.02, 0.3]),
                          wall("side", [0.0, 0.0, 0.0], [0.0, 0.0, -1.0])]  # the floor: z < 0 is a wall
    settings = mpc_settings(scenario)
    assert settings.route is not None and len(settings.route) >= 2
    states, _ = _closed_loop(settings, 260, scenario.start_state)
    half = 0.5 * np.asarray(scenario.object.size)
    points = object_surface_points(half, per_edge=5)
    obstacles = obstacle_set(scenario)
    clearance = min(obstacles.distances(object_points_W(S, points))[0].min() for S in states)
    assert clearance >= scenario.controller.mpc.safety_margin_m - 1e-3
    # And by the exact box-box test (a lower bound on the distance to the panel).
    panel = obstacles.all[0]
    assert -object_box_penetrations(states, half, panel).max() >= scenario.controller.mpc.safety_margin_m - 1e-3
    assert np.linalg.norm(states[-1, 0:3] - scenario.target_state[0:3]) < 0.02


def test_a_target_inside_an_obstacle_is_rejected_at_load_time(tmp_path):
    path = tmp_path / "target_in_box.yaml"
    path.write_text("obstacles:\n  - {name: crate, kind: box, known_by: robot, "
                    "center: [0.55, -0.35, 0.45], size: [0.3, 0.3, 0.3]}\n")
    with pytest.raises(ScenarioError, match=r"field 'target.xyz'.*inside obstacle 'crate'"):
        load_scenario(path)


@pytest.mark.slow
def test_plan_keeps_roll_and_pitch_within_the_tilt_bound(scenario):
    # A target rolled 1 rad and pitched -0.8 rad: the plan turns toward it only as far as the bound.
    settings = mpc_settings(scenario)
    target = settings.target.copy()
    target[3:5] = [1.0, -0.8]
    planner = FastMpc(settings)
    S = scenario.start_state.copy()
    previous, largest = None, 0.0
    for _ in range(60):
        plan = planner.solve(S, previous, None, target)
        assert plan.success, plan.status
        largest = max(largest, float(np.max(np.abs(plan.x[:, 3:5]))))
        previous = plan
        S = discrete_step(S, plan.u[0], settings.time_step_s, settings.params)
    bound = scenario.controller.mpc.max_tilt_rad
    assert bound - 0.05 < largest <= bound + 1e-6  # it leans against the bound, not past it


def test_linearisation_matches_finite_differences(scenario):
    """The QP's dynamics are the model's finite-difference Jacobians."""
    settings = mpc_settings(scenario)
    S = scenario.start_state + np.array([0, 0, 0, 0.1, -0.05, 0.2, 0.1, 0.0, -0.1, 0.2, 0.1, -0.3])
    x_bar, u_bar, A, B, c = linearisation(settings, S, None)  # a cold start: every stage at (S, u = 0)
    h = 1e-6
    step = lambda x, u: discrete_step(x, u, settings.time_step_s, settings.params)  # noqa: E731
    fd_x, fd_u = np.empty((12, 12)), np.empty((12, 6))
    for i in range(12):
        e = np.zeros(12)
        e[i] = h
        fd_x[:, i] = (step(x_bar[3] + e, u_bar[3]) - step(x_bar[3] - e, u_bar[3])) / (2 * h)
    for i in range(6):
        e = np.zeros(6)
        e[i] = h
        fd_u[:, i] = (step(x_bar[3], u_bar[3] + e) - step(x_bar[3], u_bar[3] - e)) / (2 * h)
    np.testing.assert_allclose(A[3], fd_x, atol=1e-7)
    np.testing.assert_allclose(B[3], fd_u, atol=1e-7)
    np.testing.assert_allclose(A[3] @ x_bar[3] + B[3] @ u_bar[3] + c[3], step(x_bar[3], u_bar[3]), atol=1e-12)


@pytest.mark.slow
def test_condensed_daqp_and_sparse_clarabel_plans_agree(scenario):
    """Two formulations of the same QP and two solvers: the plans coincide."""
    scenario.obstacles = [box("block", [0.55, 0.0, 0.45], [1.2, 0.04, 0.3], known_by="robot")]
    settings = mpc_settings(scenario)
    fast, sparse, condensed_clarabel = FastMpc(settings), SparseMpc(settings), FastMpc(settings, "clarabel")
    S, previous = scenario.start_state.copy(), None
    for k in range(40):
        target = settings.waypoint_target(0)
        plans = [planner.solve(S, previous, None, target) for planner in (fast, sparse, condensed_clarabel)]
        assert all(plan.success for plan in plans), [plan.status for plan in plans]
        costs = [plan_cost(settings, S, plan.u, plan.x, None, target) for plan in plans]
        assert costs[0] == pytest.approx(costs[1], rel=1e-3) and costs[0] == pytest.approx(costs[2], rel=1e-3)
        np.testing.assert_allclose(plans[0].u, plans[1].u, atol=0.05)  # N, of inputs up to ~100 N
        previous = plans[0]
        S = discrete_step(S, plans[0].u[0], settings.time_step_s, settings.params)


def test_failed_solve_falls_back_to_the_shifted_plan_then_brakes(scenario):
    settings = mpc_settings(scenario)
    fast = SparseMpc(settings)

    class FailingAfter:
        """A real planner that reports failure from the n-th call on (injected fault)."""

        def __init__(self, n):
            self.settings, self.calls, self.n = settings, 0, n

        def solve(self, S, previous=None, points=None, target=None, u_previous=None):
            self.calls += 1
            plan = fast.solve(S, previous, points, target, u_previous)
            if self.calls >= self.n:
                # Force the solver's infeasibility: an impossible bound on u_0.
                binding = fast._prog.AddBoundingBoxConstraint(1e9, 1e9, fast._u[0][0])
                bad = fast.solve(S, previous, points, target, u_previous)
                fast._prog.RemoveConstraint(binding)
                assert not bad.success
                return bad
            return plan

    from pydrake.systems.analysis import Simulator
    # No wall-clock budget: the fallbacks come from the injected failures, not the machine's load.
    system = MpcPlanner(FailingAfter(3), p=0.5, time_step=settings.time_step_s, solve_time_budget_s=np.inf)
    simulator = Simulator(system)
    context = simulator.get_mutable_context()
    S = scenario.start_state.copy()
    S[7] = -0.2  # moving
    system.GetInputPort("object_state").FixValue(context, S)
    system.GetInputPort("inferred_obstacle_points").FixValue(context, np.zeros((0, 3)))
    fallbacks = []
    for k in range(settings.horizon + 4):
        simulator.AdvanceTo(k * settings.time_step_s + 1e-6)  # the update at k Ts has run
        u = system.GetOutputPort("u_star").Eval(context)
        diagnostics = MpcDiagnostics(system.GetOutputPort("diagnostics").Eval(context))
        assert np.all(np.isfinite(u)) and np.all(np.isfinite(diagnostics[:5]))
        fallbacks.append(int(diagnostics.fallback))
    assert fallbacks[:2] == [0, 0]
    assert fallbacks[2] == FALLBACK_SHIFTED
    assert fallbacks[-1] == FALLBACK_BRAKE
    # The brake opposes the motion (v_y < 0, so F_y > 0).
    assert system.GetOutputPort("u_star").Eval(context)[1] > 0


@pytest.mark.parametrize("planner_class", [FastMpc, SparseMpc])
def test_reference_planner_agrees_with_the_fast_plan(scenario, planner_class):
    settings = mpc_settings(scenario)
    fast = planner_class(settings)
    S = scenario.start_state.copy()
    S[7] = -0.1
    plan = None
    for _ in range(4):  # let the real-time iteration converge at a fixed state
        plan = fast.solve(S, plan)
    reference = ReferencePlanner(settings).solve(S, initial_guess=plan)
    assert reference.success, reference.status
    fast_cost = plan_cost(settings, S, plan.u, plan.x)
    assert fast_cost <= 1.02 * reference.cost
    assert plan_violation(settings, reference.x) <= 1e-6


def _planner_tick(system, simulator, S, k):
    context = simulator.get_mutable_context()
    system.GetInputPort("object_state").FixValue(context, S)
    simulator.AdvanceTo(k * system.settings.time_step_s + 1e-6)
    return context.get_abstract_state(0).get_value()


def _route_scene(scenario):
    from pydrake.systems.analysis import Simulator
    scenario.obstacles = [box("panel", [0.55, 0.0, 0.40], [1.2, 0.02, 0.3], known_by="robot")]
    settings = mpc_settings(scenario)
    system = MpcPlanner(FastMpc(settings), p=0.5, time_step=settings.time_step_s, solve_time_budget_s=np.inf)
    simulator = Simulator(system)
    system.GetInputPort("inferred_obstacle_points").FixValue(simulator.get_mutable_context(), np.zeros((0, 3)))
    return settings, system, simulator


def test_the_route_follows_the_object_when_it_is_led_off_it(scenario):
    """The route over the boxes the robot knows is planned from where the
    object is: led 20 cm down (the human took the way under), it goes under."""
    settings, system, simulator = _route_scene(scenario)
    assert settings.route[0][2] > 0.6  # from the start (z = 0.45) the shorter detour is over the panel
    S = scenario.start_state.copy()
    memory = _planner_tick(system, simulator, S, 0)
    np.testing.assert_allclose(memory.route, settings.route)
    S[2] -= 0.20
    memory = _planner_tick(system, simulator, S, 1)
    assert memory.route[0][2] < 0.2 and memory.waypoint == 0  # now under the panel


def test_a_passed_box_drops_out_of_the_route_and_the_plan_pulls_toward_the_target(scenario):
    """As in seed 0's trial 2: the pair has gone past the panel (here on the
    route's last leg, without the planner having seen it reach the via
    points) and the human pushes on; the plan tracks the target (no via
    point left behind) and its wrench points at it."""
    settings, system, simulator = _route_scene(scenario)
    start = scenario.start_state.copy()
    memory = _planner_tick(system, simulator, start, 0)
    assert len(memory.route) - 1 - memory.waypoint == 2  # two via points ahead at the start
    S = start.copy()
    target = settings.target[0:3]
    exit_point = memory.route[1]
    S[0:3] = exit_point + 0.3 * (target - exit_point)  # on the route, past both via points
    S[6:9] = 0.1 * (target - S[0:3]) / np.linalg.norm(target - S[0:3])  # still moving on toward the target
    memory = None
    for k in range(1, 4):
        memory = _planner_tick(system, simulator, S, k)
    diagnostics = MpcDiagnostics(memory.diagnostics)
    assert diagnostics.waypoints_ahead == 0
    toward = (target - S[0:3]) / np.linalg.norm(target - S[0:3])
    u_star = system.GetOutputPort("u_star").Eval(simulator.get_context())[0:3]
    assert u_star @ toward > 0.5 * np.linalg.norm(u_star)


def test_the_compiled_rk4_and_its_jacobians_are_the_numpy_reference():
    from cotransport.systems.model.kernels import rk4_with_jacobians
    from cotransport.systems.model.object_dynamics import RigidBodyParameters, discrete_step_with_jacobians
    for damping in ((0.0, 0.0), (400.0, 1.0)):  # a free object, and the loop of the bench's admittance
        params = RigidBodyParameters(7.0, (0.05, 0.21, 0.3), (0.0, 0.1, -9.81), *damping)
        rng = np.random.default_rng(4)
        S, u = rng.normal(size=(30, 12)) * [1, 1, 1, 0.3, 0.3, 3, 1, 1, 1, 1, 1, 1], rng.normal(size=(30, 6)) * 20
        compiled = rk4_with_jacobians(S, u, 0.05, params.mass, np.array(params.inertia_diagonal),
                                      np.array(params.gravity_W), np.array(damping))
        for a, b in zip(compiled, discrete_step_with_jacobians(S, u, 0.05, params)):
            np.testing.assert_allclose(a, b, rtol=1e-12, atol=1e-12)


def test_condensing_is_the_rollout_of_the_linear_dynamics():
    from cotransport.systems.mpc.kernels import condense
    rng = np.random.default_rng(5)
    N = 7
    A, B, c = rng.normal(size=(N, 12, 12)) * 0.3, rng.normal(size=(N, 12, 6)), rng.normal(size=(N, 12))
    S0, U = rng.normal(size=12), rng.normal(size=6 * N)
    G, h = condense(S0, A, B, c)
    x = S0
    for k in range(N):
        x = A[k] @ x + B[k] @ U[6 * k:6 * k + 6] + c[k]
        np.testing.assert_allclose(G[k] @ U + h[k], x, rtol=1e-12, atol=1e-12)


def test_the_condensed_cost_is_the_sum_over_the_rolled_out_states():
    """H and the gradient by the backward recursion against the O(N^3) sum
    sum_k G[k]' Q_k G[k] (and the cost of a random U, which both must give)."""
    from cotransport.systems.mpc.kernels import condense, condensed_cost
    rng = np.random.default_rng(6)
    N = 9
    A, B, c = rng.normal(size=(N, 12, 12)) * 0.3, rng.normal(size=(N, 12, 6)), rng.normal(size=(N, 12))
    root = rng.normal(size=(N, 12, 12))
    Q, b = np.einsum("kij,klj->kil", root, root), rng.normal(size=(N, 12))
    Q[:-1, 6:, :], Q[:-1, :, 6:] = 0.0, 0.0  # the stage costs weigh the pose only, the terminal all
    weight = rng.uniform(0.1, 1.0, 6 * N)
    G, h = condense(rng.normal(size=12), A, B, c)
    H, gradient = condensed_cost(A, B, h, Q, b, weight)
    np.testing.assert_allclose(H, np.einsum("kai,kab,kbj->ij", G, Q, G) + np.diag(weight), rtol=1e-10, atol=1e-9)
    np.testing.assert_allclose(gradient, np.einsum("kai,kab,kb->i", G, Q, h) + np.einsum("kai,ka->i", G, b),
                               rtol=1e-10, atol=1e-9)
    assert np.array_equal(H, H.T)
    U = rng.normal(size=6 * N)
    x = G @ U + h
    direct = 0.5 * np.einsum("ka,kab,kb->", x, Q, x) + np.einsum("ka,ka->", b, x) + 0.5 * U @ (weight * U)
    constant = 0.5 * np.einsum("ka,kab,kb->", h, Q, h) + np.einsum("ka,ka->", b, h)
    assert 0.5 * U @ H @ U + gradient @ U + constant == pytest.approx(direct, rel=1e-10)


@pytest.mark.parametrize("seed", range(3))
def test_the_compiled_rows_are_the_numpy_reference(scenario, seed):
    """The obstacle rows (walls, workspace faces, boxes; ties between
    equidistant sample points broken alike) and the speed rows of the
    compiled kernels against terms.obstacle_rows / terms.speed_rows, at
    random poses near the obstacles and at level poses (exact ties)."""
    from cotransport.systems.mpc import kernels, terms
    scenario.obstacles = [wall("w", [0.75, 0.0, 0.0], [1.0, 0.0, 0.0]), box("b", [0.45, 0.3, 0.45], [0.1, 0.2, 0.3]),
                          box("c", [0.3, -0.35, 0.3], [0.05, 0.4, 0.05])]
    settings = mpc_settings(scenario)
    rng = np.random.default_rng(seed)
    x = np.zeros((40, 12))
    x[:, 0:3] = rng.uniform([0.3, -0.4, 0.2], [0.7, 0.4, 0.7], size=(40, 3))
    x[20:, 3:6] = rng.normal(size=(20, 3)) * [0.3, 0.3, 2.0]  # the first 20 level: ties
    x[:, 6:] = rng.normal(size=(40, 6))
    a_ref, lb_ref = terms.obstacle_rows(settings, x)
    walls = settings.half_spaces.all
    a, lb = kernels.wall_rows(x, settings.sample_points_O, np.array([o.point for o in walls]),
                              np.array([o.normal for o in walls]), settings.rows_per_stage,
                              settings.activation_distance_m, settings.safety_margin)
    a_box, lb_box = kernels.box_rows(x, settings.half_size, np.array([o.center for o in settings.boxes]),
                                     np.array([o.half_size for o in settings.boxes]),
                                     settings.activation_distance_m, settings.safety_margin)
    a, lb = np.concatenate([a, a_box], axis=1), np.concatenate([lb, lb_box], axis=1)
    assert np.array_equal(np.isfinite(lb), np.isfinite(lb_ref)) and np.isfinite(lb_ref).sum() > 100
    np.testing.assert_allclose(a, a_ref, atol=1e-12)
    np.testing.assert_allclose(lb[np.isfinite(lb)], lb_ref[np.isfinite(lb_ref)], atol=1e-12)
    for compiled, reference in zip(kernels.speed_rows(x), terms.speed_rows(x)):
        np.testing.assert_allclose(compiled, reference, atol=1e-12)


def test_the_smallest_values_come_in_a_stable_order():
    from cotransport.systems.mpc.kernels import smallest_indices
    rng = np.random.default_rng(7)
    for trial in range(300):
        n = int(rng.integers(1, 60))
        count = int(rng.integers(1, n + 1))
        values = rng.integers(0, 5, n).astype(float) if trial % 2 else rng.normal(size=n)
        assert np.array_equal(smallest_indices(values, count), np.argsort(values, kind="stable")[:count])


@pytest.mark.parametrize("all_rows", [False, True])
def test_gathered_rows_keep_their_coefficients_columns_and_bounds(all_rows):
    from cotransport.systems.mpc.kernels import gather_rows
    rng = np.random.default_rng(8)
    rows = rng.normal(size=(30, 11)) * (rng.uniform(size=(30, 11)) < 0.6)
    lower, upper, kept = rng.normal(size=30) - 5, rng.normal(size=30) + 5, rng.uniform(size=30) < 0.4
    columns = np.sort(rng.choice(16, size=11, replace=False))
    count = 30 if all_rows else int(kept.sum())
    out, bounds = np.zeros((count + 2, 16)), np.zeros((2, count + 2))
    assert gather_rows(rows, columns, lower, upper, kept, out, bounds, 2, all_rows) == count + 2
    placed = np.flatnonzero(kept) + 2 if all_rows else np.arange(2, count + 2)
    np.testing.assert_array_equal(out[placed][:, columns], rows[kept])
    np.testing.assert_array_equal(bounds[:, placed], [lower[kept], upper[kept]])
    assert not np.delete(out[placed], columns, axis=1).any() and not out[:2].any()
    if all_rows:
        empty = np.flatnonzero(~kept) + 2
        assert not out[empty].any() and np.all(np.isneginf(bounds[0, empty])) and np.all(np.isposinf(bounds[1, empty]))


def test_a_warm_start_whose_linearisation_overflows_is_refused_not_handed_to_drake(scenario):
    """A previous plan far off (as after a dynamic-arm run lost the object:
    states of ~1e5) makes the condensed QP overflow. Drake aborts the process
    on a binding updated with non-finite coefficients; FastMpc raises
    FloatingPointError first, and MpcPlanner falls back (here to the shifted
    plan) with a finite wrench."""
    from pydrake.systems.analysis import Simulator
    from cotransport.systems.mpc.settings import Plan
    settings = mpc_settings(scenario)
    rng = np.random.default_rng(9)
    S = scenario.start_state.copy()
    far = Plan(u=np.zeros((settings.horizon, 6)), x=S + rng.normal(size=(settings.horizon + 1, 12)) * 1e5,
               success=True)
    with pytest.raises(FloatingPointError, match="not finite"):
        FastMpc(settings).solve(S, far)
    planner = MpcPlanner(FastMpc(settings), p=0.5, time_step=settings.time_step_s, solve_time_budget_s=np.inf)
    context = planner.CreateDefaultContext()
    planner.GetInputPort("object_state").FixValue(context, S)
    planner.GetInputPort("inferred_obstacle_points").FixValue(context, np.zeros((0, 3)))
    memory = context.get_abstract_state(0).get_value()
    context.get_mutable_abstract_state(0).set_value(dc.replace(memory, plan=far))
    simulator = Simulator(planner, context)
    simulator.AdvanceTo(scenario.controller.time_step)
    u_star = planner.GetOutputPort("u_star").Eval(simulator.get_context())
    assert np.all(np.isfinite(u_star))
    assert MpcDiagnostics(planner.GetOutputPort("diagnostics").Eval(simulator.get_context())).fallback > 0


@pytest.fixture(scope="module")
def panel_approach_states():
    """The planner's inputs (state, warm start, target, last wrench) where
    fig4's human, unaware of the robot-known panel, drives the object at it:
    within 10 cm of it and closing at more than 0.1 m/s, from a closed-loop
    run of the shipped scene (the bench's run). The states that gave the
    fast plan its worst overlap with the panel (the QP rotating the object
    through the kink of its separation)."""
    from cotransport.studies.bench import sample_planner_inputs
    from cotransport.systems.model import rotation_matrices_and_partials
    _, samples, _, _ = sample_planner_inputs("fig4_wall_unknown_to_human", "trust_safe_stop", 3.0)
    settings = mpc_settings(samples[0][0])
    hard = []
    for sample in samples:
        S = sample[1]
        gap = -object_box_penetrations(S[None], settings.half_size, settings.boxes[0])[0]
        R, _ = rotation_matrices_and_partials(S[None, 3:6])
        if gap < 0.10 and (R[0] @ S[6:9])[1] < -0.1:  # the panel is at y = -0.2, the object at y > -0.2
            hard.append(sample[1:])
    assert len(hard) >= 3
    return settings, hard


@pytest.mark.slow
def test_the_fast_plan_is_within_10_percent_of_snopt_and_1_mm_of_its_overlap_on_hard_states(panel_approach_states):
    """On those states the fast plan (one QP) against SNOPT's (the nonlinear
    problem with the boxes' exact separation, the best of its own start and
    the fast plan's): its true cost at most 1.1 x SNOPT's, its rollout's
    overlap with the panel at most 1 mm more than SNOPT's (a start too fast
    to stop before the panel overlaps it whatever the plan: SNOPT's plan
    shows how much)."""
    settings, hard = panel_approach_states
    fast, reference = FastMpc(settings), ReferencePlanner(settings)
    for S, previous, points, target, u_previous in hard:
        plan = fast.solve(S, previous, points, target, u_previous)
        assert plan.success, plan.status
        rollout = _rollout(settings, S, plan.u)
        cost = plan_cost(settings, S, plan.u, rollout, points, target)
        best = None
        for start in (None, dc.replace(plan, x=rollout)):
            ref = reference.solve(S, previous, points, target, u_previous, initial_guess=start)
            assert ref.success, ref.status
            ref_rollout = _rollout(settings, S, ref.u)
            ref_cost = plan_cost(settings, S, ref.u, ref_rollout, points, target)
            if best is None or ref_cost < best[0]:
                best = (ref_cost, max(0.0, plan_overlap(settings, ref_rollout[1:])))
        assert cost <= 1.1 * best[0]
        assert max(0.0, plan_overlap(settings, rollout[1:])) <= best[1] + 1e-3


def _rollout(settings, S, u):
    x = [np.asarray(S, float)]
    for uk in u:
        x.append(discrete_step(x[-1], uk, settings.time_step, settings.params))
    return np.array(x)


def test_a_qp_daqp_does_not_finish_is_solved_by_the_sparse_planner(scenario, monkeypatch):
    """DAQP stopped at its iteration limit (here 1 active-set change, as
    states deep in a violation take thousands) is no plan: the warm start is
    dropped and the QP solved again, then the step goes to SparseMpc, whose
    plan (finite, within the input bounds) is the update's."""
    from cotransport.systems.mpc import fast as fast_module
    settings = mpc_settings(scenario)
    planner = FastMpc(settings)
    S = scenario.start_state.copy()
    S[7] = -0.2
    previous = planner.solve(S)
    assert previous.success and "then sparse" not in previous.status
    monkeypatch.setattr(fast_module, "_DAQP_ITERATION_LIMIT", 1)
    plan = planner.solve(S, previous)
    assert "then sparse" in plan.status and plan.success, plan.status
    assert np.all(np.isfinite(plan.u)) and np.all(np.abs(plan.u) <= settings.u_max + 1e-6)
    sparse = SparseMpc(settings).solve(S, previous)
    np.testing.assert_allclose(plan.u, sparse.u, atol=1e-9)


def _paper_planner_scene(scenario, obstacle):
    from cotransport.diagrams.scenario import apply_overrides
    apply_overrides(scenario, {"controller.mpc": "paper"})  # no rate limit: the whole of U is one step away
    scenario.obstacles = [obstacle]
    return mpc_settings(scenario)


def test_a_plan_from_rest_inside_its_margin_regains_it_over_the_horizon_without_the_whole_of_U(scenario):
    """At rest 1 cm from a box (the margin 2 cm) with the way along its face
    free: the plan goes its way and regains the margin by its last stage, as
    SNOPT's does, instead of buying the first stage's excess, which no input
    removes, with all of U (measured before: 170 N away from the box, every
    tick)."""
    settings = _paper_planner_scene(scenario, box("block", [0.96, 0.0, 0.45], [0.2, 0.3, 0.3], known_by="robot"))
    S = scenario.start_state.copy()
    S[1] = 0.05
    assert -plan_overlap(settings, S[None]) == pytest.approx(0.01, abs=1e-9)
    plan = None
    for _ in range(4):
        plan = FastMpc(settings).solve(S, plan)
    assert plan.success and plan.slack < 1e-6
    # Eased off the face (-x) with a small share of U's 170 N; on its way (-y).
    assert -0.1 * settings.u_max[0] < plan.u[0, 0] <= 0.0 and plan.u[0, 1] < -10.0
    gaps = np.array([-plan_overlap(settings, x[None]) for x in plan.x[1:]])
    assert gaps.min() >= 0.01 - 1e-5 and gaps[-1] >= settings.safety_margin - 1e-3  # no nearer; the margin regained
    sparse = None
    for _ in range(4):
        sparse = SparseMpc(settings).solve(S, sparse)
    np.testing.assert_allclose(sparse.u[0], plan.u[0], atol=0.05)  # the same bounds in the sparse QP
    reference = ReferencePlanner(settings).solve(S, initial_guess=plan)
    assert reference.success, reference.status
    assert plan_cost(settings, S, plan.u, plan.x) <= 1.02 * reference.cost
    assert -plan_overlap(settings, reference.x[1:]) >= 0.01 - 1e-5


@pytest.mark.parametrize("y0, vy", [(0.2, 0.0), (0.19, -0.2), (0.22, -0.3)])
def test_a_warm_start_through_a_box_does_not_trap_the_plan(scenario, y0, vy):
    """A previous plan whose states cross a panel (the object did not follow
    it) puts the panel's linearised separation on its far face: the warm
    plan's slack is then about 9 cm and it pushes 114-141 N back; the plan
    kept is the cold one's (slack 0)."""
    from cotransport.systems.mpc.settings import Plan
    settings = _paper_planner_scene(scenario, box("panel", [0.55, 0.0, 0.45], [1.2, 0.02, 0.3], known_by="robot"))
    N = settings.horizon
    S = scenario.start_state.copy()
    S[1], S[7] = y0, vy
    x = np.tile(S, (N + 1, 1))
    x[:, 1] = np.linspace(y0, -0.25, N + 1)
    through = Plan(u=np.zeros((N, 6)), x=x, success=True)
    plan = FastMpc(settings).solve(S, through)
    cold = FastMpc(settings).solve(S, None)
    assert plan.success and plan.slack <= cold.slack + 1e-9 and plan.slack < 1e-6
    np.testing.assert_allclose(plan.u, cold.u, atol=1e-6)
    assert "cold start" in plan.status
