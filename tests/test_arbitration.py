"""The arbiter: equations (5)-(8) and (6) on fixed contexts, and the paper's two experiments."""

import dataclasses as dc

import numpy as np
import pytest
from hypothesis import given, settings as hsettings, strategies as st
from pydrake.systems.analysis import Simulator

from cotransport.diagrams.run import simulate
from cotransport.diagrams.scenario import load_scenario, shipped_scenario
from cotransport.diagrams.settings import arbiter_settings
from cotransport.systems.arbiter.arbitration import (MODE_NOMINAL, MODE_SAFE_STOP, TrustArbiter, decide,
                                             inferred_points_for, project_box)
from cotransport.systems.arbiter.policies import (FollowerConfig, MpcOnlyConfig, TrustConfig, TrustSafeStopConfig,
                                          trust)
from conftest import PAPER, literal_controller, wall


@pytest.fixture
def settings(scenario):
    # The paper's literal policy (no safety layer), and a wall the robot
    # knows: the half-space y < -0.2.
    literal_controller(scenario)
    scenario.obstacles = [wall("wall", [0, -0.2, 0], [0, -1, 0], known_by="robot")]
    return arbiter_settings(scenario)


def _near_wall(scenario, gap=0.10, speed=-0.2):
    S = scenario.start_state.copy()
    S[1] = -0.2 + 0.15 + gap  # the object's -y face `gap` from the wall
    S[7] = speed
    return S


def test_alpha_is_one_when_agreeing_zero_beyond_delta_thr_and_linear_between():
    u = np.array([3.0, -1, 2, 0.1, 0, 0])
    assert trust(u, u, 60.0) == 1.0
    assert trust(u, u + [70, 0, 0, 0, 0, 0], 60.0) == 0.0
    for gap in (6.0, 15.0, 30.0, 45.0):
        assert trust(u, u + [0, gap, 0, 0, 0, 0], 60.0) == pytest.approx(1 - gap / 60.0)


def test_nominal_branch_blends_mpc_and_human(settings, scenario):
    S = scenario.start_state
    u_star_r, u_hat = np.array([10.0, 0, 0, 0, 0, 0]), np.array([10.0, 0, 0, 0, 0, 0])
    measured = np.array([10.0, 0.5 * settings.delta_thr, 0, 0, 0, 0])  # alpha = 0.5
    d = decide(settings, S, u_star_r, u_hat, measured, latched=False)
    assert d.alpha == pytest.approx(0.5) and d.mode == MODE_NOMINAL
    np.testing.assert_allclose(d.u_r, 0.5 * u_star_r + settings.K1 * 0.5 * measured)


def _safe_stop_case(settings, scenario, **change):
    case = dict(S=_near_wall(scenario), measured=np.array([0, -50.0, 0, 0, 0, 0]))  # alpha ~ 0.17
    case.update(change)
    return decide(settings, case["S"], np.zeros(6), np.zeros(6), case["measured"], latched=False)


def test_safe_stop_fires_when_all_three_conditions_hold(settings, scenario):
    d = _safe_stop_case(settings, scenario)
    assert d.alpha < 0.5 and d.clearance <= settings.d_thr and d.approach_speed > settings.v_thr
    assert d.mode == MODE_SAFE_STOP
    # The brake: -K2 Rdot / Ts, minus the measured human force, projected on U^r.
    expected = np.clip(-settings.K2 * np.array([0, -0.2, 0]) / settings.time_step_s - [0, -50, 0], -100, 100)
    np.testing.assert_allclose(d.u_r[0:3], expected)
    np.testing.assert_allclose(d.u_r[3:6], 0)


def test_safe_stop_also_brakes_the_rotation_and_cancels_the_human_torque(settings, scenario):
    S = _near_wall(scenario)
    S[9:12] = [0.2, -0.1, 0.05]  # rad/s, body axes
    measured = np.array([0, -50.0, 0, 0.5, 0, -0.3])
    d = _safe_stop_case(settings, scenario, S=S, measured=measured)
    assert d.mode == MODE_SAFE_STOP
    J = settings.inertia_diagonal
    expected = -settings.K2 / settings.mass * J * S[9:12] / settings.time_step_s - measured[3:6]
    np.testing.assert_allclose(d.u_r[3:6], np.clip(expected, -settings.u_r_max[3:6], settings.u_r_max[3:6]))
    # The torque stops the spin in about one period (it opposes every axis).
    assert np.all(np.sign(d.u_r[3:6] + measured[3:6]) == -np.sign(S[9:12]))


def test_safe_stop_needs_low_trust(settings, scenario):
    d = _safe_stop_case(settings, scenario, measured=np.array([0, -10.0, 0, 0, 0, 0]))
    assert d.alpha >= 0.5 and d.mode == MODE_NOMINAL


def test_safe_stop_needs_the_obstacle_near(settings, scenario):
    d = _safe_stop_case(settings, scenario, S=_near_wall(scenario, gap=0.30))
    assert d.clearance > settings.d_thr and d.mode == MODE_NOMINAL


def test_safe_stop_needs_the_object_approaching_fast_enough(settings, scenario):
    d = _safe_stop_case(settings, scenario, S=_near_wall(scenario, speed=-0.03))
    assert 0 < d.approach_speed < settings.v_thr and d.mode == MODE_NOMINAL


def test_latched_safe_stop_holds_while_the_human_still_pushes(settings, scenario):
    S = _near_wall(scenario, speed=0.0)  # already stopped
    pushing = np.array([0, -50.0, 0, 0, 0, 0])
    assert decide(settings, S, np.zeros(6), np.zeros(6), pushing, latched=False).mode == MODE_NOMINAL
    assert decide(settings, S, np.zeros(6), np.zeros(6), pushing, latched=True).mode == MODE_SAFE_STOP
    literal = dc.replace(settings, safe_stop_latch=False)
    assert decide(literal, S, np.zeros(6), np.zeros(6), pushing, latched=True).mode == MODE_NOMINAL


def test_policies_switch_alpha_and_safe_stop(settings, scenario):
    S, measured = _near_wall(scenario), np.array([0, -50.0, 0, 0, 0, 0])
    for policy, alpha, mode in ((MpcOnlyConfig(), 1.0, MODE_NOMINAL), (FollowerConfig(), 0.0, MODE_NOMINAL),
                                (TrustConfig(), None, MODE_NOMINAL), (TrustSafeStopConfig(), None, MODE_SAFE_STOP)):
        d = decide(dc.replace(settings, policy=policy), S, np.zeros(6), np.zeros(6), measured, latched=False)
        assert d.mode == mode
        if alpha is not None:
            assert d.alpha == alpha


@hsettings(max_examples=200, deadline=None)
@given(st.lists(st.floats(-1e4, 1e4), min_size=6, max_size=6),
       st.lists(st.floats(-1e4, 1e4), min_size=6, max_size=6),
       st.floats(0.0, 1.0))
def test_the_policy_output_always_lies_in_U_r(u_star_r, measured, speed):
    from cotransport.diagrams.scenario import Scenario
    scenario = literal_controller(Scenario())
    scenario.obstacles = [wall("wall", [0, -0.2, 0], [0, -1, 0], known_by="robot")]
    s = arbiter_settings(scenario)
    S = scenario.start_state.copy()
    S[1], S[7] = 0.0, -speed
    d = decide(s, S, np.array(u_star_r), 0.5 * np.array(u_star_r), np.array(measured), latched=False)
    assert np.all(np.abs(d.u_r) <= s.u_r_max + 1e-9)
    # The projection is the Euclidean one onto the box: it is idempotent and moves no inside point.
    np.testing.assert_array_equal(project_box(d.u_r, s.u_r_max), d.u_r)


def test_inferred_points_only_under_io_where_equation_6_puts_them(settings, scenario):
    S = scenario.start_state
    u_hat = np.array([0, -10.0, 0, 0, 0, 0])
    opposite = np.array([0, 60.0, 0, 0, 0, 0])  # alpha = 0 and 180 degrees apart
    agreeing = np.array([0, -60.0, 0, 0, 0, 0])  # alpha = 0 but the same direction
    assert decide(settings, S, np.zeros(6), u_hat, opposite, False).io_condition
    assert not decide(settings, S, np.zeros(6), u_hat, agreeing, False).io_condition
    assert not decide(settings, S, np.zeros(6), u_hat, u_hat, False).io_condition  # alpha = 1
    offsets = np.full(3 * settings.n_inferred, 0.5)  # o_i = 0
    points = inferred_points_for(settings, S, opposite, offsets)
    H = S[0:3] + settings.human_grasp_O
    np.testing.assert_allclose(points, np.tile(H - settings.K3 * opposite[0:3], (settings.n_inferred, 1)))


def _arbiter_points(settings, scenario, seed):
    from pydrake.common import RandomGenerator
    from pydrake.systems.framework import DiagramBuilder
    from pydrake.systems.primitives import RandomSource
    from pydrake.common import RandomDistribution
    builder = DiagramBuilder()
    s = dc.replace(settings, policy=TrustSafeStopConfig(inferred_zone=True))
    arbiter = builder.AddSystem(TrustArbiter(s))
    source = builder.AddSystem(RandomSource(RandomDistribution.kUniform, 3 * s.n_inferred, s.time_step_s))
    builder.Connect(source.get_output_port(), arbiter.GetInputPort("random_offsets"))
    for name in ("object_state", "u_star_r", "u_hat_h", "measured_human_wrench"):
        builder.ExportInput(arbiter.GetInputPort(name), name)
    builder.ExportOutput(arbiter.GetOutputPort("inferred_obstacle_points"), "points")
    diagram = builder.Build()
    simulator = Simulator(diagram)
    context = simulator.get_mutable_context()
    diagram.SetRandomContext(context, RandomGenerator(seed))
    diagram.GetInputPort("object_state").FixValue(context, scenario.start_state)
    diagram.GetInputPort("u_star_r").FixValue(context, np.zeros(6))
    diagram.GetInputPort("u_hat_h").FixValue(context, np.array([0, -10.0, 0, 0, 0, 0]))
    diagram.GetInputPort("measured_human_wrench").FixValue(context, np.array([0, 60.0, 0, 0, 0, 0]))
    simulator.AdvanceTo(2.5 * s.time_step_s)
    return diagram.GetOutputPort("points").Eval(context).copy()


def test_same_seed_same_inferred_points(settings, scenario):
    a, b, c = (_arbiter_points(settings, scenario, seed) for seed in (3, 3, 4))
    assert len(a) >= settings.n_inferred
    np.testing.assert_array_equal(a, b)
    assert not np.array_equal(a, c)


def _run(name, policy, **overrides):
    scenario = load_scenario(shipped_scenario(name), check_reach=False,
                             **{"controller.policy": policy, **PAPER, **overrides})
    scenario.robot.simulate_arm = False
    return simulate(scenario, duration_s=30.0).summary


@pytest.mark.slow
def test_fig4_without_safe_stop_the_object_hits_the_wall():
    summary = _run("fig4_wall_unknown_to_human", "trust")
    assert not summary["collision_free"]
    assert summary["collisions"][0]["known_by"] == "robot"


@pytest.mark.slow
def test_fig4_with_safe_stop_the_object_stops_short_of_the_wall():
    summary = _run("fig4_wall_unknown_to_human", "trust_safe_stop")
    assert summary["collision_free"]
    assert summary["min_clearance_robot_known_m"] > 0.01
    assert summary["safe_stop_s"] > 0.5  # it braked, for a while, as in the paper's Fig. 4 (d)
    assert summary["reached_target"]  # and the human, stopped, gave way to the plan around it


@pytest.mark.slow
def test_fig3_mpc_only_hits_the_box_the_robot_does_not_know():
    # With the human whose repulsion acts on the perceived gap (Khatib's
    # potential), as the paper's Fig. 3 shows. The default, bracing human
    # steers the object around the box even against mpc_only (see the README).
    scenario = load_scenario(shipped_scenario("fig3_box_known_to_human"), check_reach=False,
                             **{"controller.policy": "mpc_only", "human.model.obstacle_reaction": "khatib", **PAPER})
    scenario.robot.simulate_arm = False
    summary = simulate(scenario, duration_s=30.0).summary
    assert not summary["collision_free"]
    assert any(c["known_by"] == "human" for c in summary["collisions"])


@pytest.mark.slow
@pytest.mark.parametrize("obstacle_reaction", ["brace", "khatib"])
def test_fig3_trust_safe_stop_avoids_the_box_with_alpha_below_half(obstacle_reaction):
    scenario = load_scenario(shipped_scenario("fig3_box_known_to_human"), check_reach=False,
                             **{"controller.policy": "trust_safe_stop",
                                "human.model.obstacle_reaction": obstacle_reaction, **PAPER})
    scenario.robot.simulate_arm = False
    result = simulate(scenario, duration_s=30.0)
    assert result.summary["collision_free"] and result.summary["reached_target"]
    log = result.log
    near_box = log["human_nearest_seen_obstacle_m"] < 0.15
    assert np.any(near_box)
    # Trust falls below 1/2 where the human leads around the box.
    assert np.min(log["alpha"][near_box]) < 0.5


@pytest.mark.slow
@pytest.mark.parametrize("policy", ["trust", "trust_safe_stop"])
def test_fig4_with_the_default_safety_layer_the_wall_is_never_touched(policy):
    summary = _run("fig4_wall_unknown_to_human", policy, **{"controller.safety_filter": "barrier", "controller.arbiter": "with_safety_layer"})
    assert summary["collision_free"] and summary["reached_target"]
    assert summary["min_clearance_robot_known_m"] >= 0.004  # the barrier's 5 mm margin, less 1 mm
    assert summary["safety"]["infeasible_steps"] == 0


def _run_arbiter(settings, S, u_hat_h, measured, seconds):
    """The arbiter on a fixed context for ``seconds``; alpha after each tick."""
    arbiter = TrustArbiter(settings)
    simulator = Simulator(arbiter)
    context = simulator.get_mutable_context()
    for name, value in (("object_state", S), ("u_star_r", u_hat_h), ("u_hat_h", u_hat_h),
                        ("measured_human_wrench", measured),
                        ("random_offsets", np.zeros(3 * max(settings.n_inferred, 1)))):
        arbiter.GetInputPort(name).FixValue(context, value)
    alphas = []
    for k in range(1, int(round(seconds / settings.time_step_s)) + 1):
        simulator.AdvanceTo(k * settings.time_step_s)
        alphas.append(arbiter.GetOutputPort("status").Eval(context)[0])
    return np.array(alphas)


def test_trust_that_sees_persistence_gives_a_human_who_keeps_opposing_authority(scenario):
    """The deadlock of seed 0's trial 2: the plan expects 6.5 N of the human
    one way, the human pushes 3 N the other. (5) alone reads 0.68 for ever;
    with the memory of opposition alpha falls below 1/2 within 2 s and to 0."""
    from cotransport.systems.arbiter import OppositionMemory
    scenario.obstacles = []
    literal = dc.replace(arbiter_settings(scenario), opposition=None)
    remembering = dc.replace(literal, opposition=OppositionMemory(window_s=2.0, impulse_Ns=6.0))
    S = scenario.start_state
    u_hat = np.array([0, 6.5, 0, 0, 0, 0])
    opposing = np.array([0, -3.0, 0, 0, 0, 0])
    assert np.allclose(_run_arbiter(literal, S, u_hat, opposing, 4.0), 1 - 9.5 / literal.delta_thr)
    alphas = _run_arbiter(remembering, S, u_hat, opposing, 8.0)
    assert alphas[int(2.0 / 0.05)] < 0.5 and alphas[-1] < 0.05
    assert np.all(np.diff(alphas[1:]) <= 1e-12)  # it only falls while the opposition lasts
    # A complying follower (a share of the plan's force, plus sensor noise) keeps its trust.
    rng = np.random.default_rng(0)
    complying = 0.3 / 0.5 * u_hat + np.concatenate([rng.normal(0, 0.2, 3), np.zeros(3)])
    follower = _run_arbiter(remembering, S, u_hat, complying, 8.0)
    np.testing.assert_allclose(follower, _run_arbiter(literal, S, u_hat, complying, 8.0))
    # mpc_only's alpha is fixed at 1 whatever the memory holds.
    fixed = dc.replace(remembering, policy=MpcOnlyConfig())
    assert np.all(_run_arbiter(fixed, S, u_hat, opposing, 4.0) == 1.0)
