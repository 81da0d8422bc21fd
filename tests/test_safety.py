"""The safety layer: the filter on a bare context, the barrier in closed loop at
its edge, the speed bound, the admittance follower and release detection."""

import math

import numpy as np
import pytest
from pydrake.common import RandomGenerator
from pydrake.systems.analysis import Simulator

from cotransport.cli import main as cli_main
from cotransport.diagrams.builder import MakeCollaborativeTransportDiagram
from cotransport.diagrams.run import simulate
from cotransport.diagrams.settings import arbiter_settings, half_size, transport_task
from cotransport.systems.arbitration import MODE_RELEASED, decide
from cotransport.systems.humans import ReplayHumanConfig
from cotransport.systems.obstacles import object_box_penetrations
from cotransport.systems.policies import FollowerConfig
from cotransport.systems.safety import SafetyFilter, SafetyStatus, barrier_constraints

from conftest import box, literal_controller, wall


def barrier_settings(scenario):
    """The default safety filter's settings for the scenario's task."""
    return scenario.controller.safety_filter.settings(transport_task(scenario))


def _filter_output(settings, S, nominal, measured=np.zeros(6)):
    system = SafetyFilter(settings)
    context = system.CreateDefaultContext()
    system.GetInputPort("object_state").FixValue(context, S)
    system.GetInputPort("nominal_robot_wrench").FixValue(context, nominal)
    system.GetInputPort("measured_human_wrench").FixValue(context, measured)
    return (system.GetOutputPort("robot_wrench").Eval(context).copy(),
            SafetyStatus(system.GetOutputPort("status").Eval(context).copy()))


def test_far_from_everything_the_filter_passes_the_policy_wrench_unchanged(scenario):
    scenario.obstacles = [wall("wall", [0, -0.6, 0], [0, -1, 0], known_by="robot")]
    settings = barrier_settings(scenario)
    S = scenario.start_state.copy()
    S[6:9] = [0.05, -0.1, 0.02]
    rng = np.random.default_rng(0)
    for _ in range(20):
        nominal = rng.uniform(-1, 1, 6) * [20, 20, 20, 0.5, 0.5, 0.5]  # within the angular speed bound
        u, status = _filter_output(settings, S, nominal)
        np.testing.assert_array_equal(u, nominal)
        assert status.active == 0 and status.feasible == 1 and status.min_barrier_m > 0.1


def test_near_a_wall_the_filter_takes_only_the_push_toward_it(scenario):
    scenario.obstacles = [wall("wall", [0, -0.2, 0], [0, -1, 0], known_by="robot")]
    settings = barrier_settings(scenario)
    S = scenario.start_state.copy()
    S[1] = -0.2 + 0.15 + 0.12  # the -y face 12 cm from the wall
    S[7] = -0.5  # approaching at 0.5 m/s
    u, status = _filter_output(settings, S, np.array([30.0, -60.0, 0, 0, 0, 0]))
    assert status.active == 1
    assert u[1] > 0  # it brakes instead of pushing on into the wall
    assert u[0] == pytest.approx(30.0)  # across the wall's normal, the policy's force stands


# The barrier holds exactly for translation; the torque-measurement error turns
# the object by up to rho sigma_tau Ts^2 / J a period (systems/safety.py): 1 mm
# covers it at 3 sigma.
ROTATION_TOLERANCE_M = 0.001


def _edge_run(scenario, S0, push, seconds=3.0, tmp_path=None):
    """A closed loop: the robot only follows (alpha = 0, the policy that adds the
    human's push) and a recorded human pushes with `push` throughout."""
    profile = tmp_path / "push.csv"
    profile.write_text("t,Fx,Fy,Fz,tx,ty,tz\n" + "\n".join(
        f"{t},{push[0]},{push[1]},{push[2]},0,0,0" for t in (0.0, 100.0)) + "\n")
    scenario.human.model = ReplayHumanConfig(csv=str(profile))
    scenario.controller.policy = FollowerConfig()
    diagram = MakeCollaborativeTransportDiagram(scenario)
    simulator = Simulator(diagram)
    context = simulator.get_mutable_context()
    diagram.SetRandomContext(context, RandomGenerator(0))
    for name in ("object", "object_sampler"):
        system = diagram.GetSubsystemByName(name)
        sub = system.GetMyMutableContextFromRoot(context)
        if name == "object":
            sub.SetContinuousState(S0)
        else:
            sub.SetDiscreteState(S0)
    states, barriers = [], []
    Ts = scenario.controller.time_step
    for k in range(1, int(seconds / Ts)):
        simulator.AdvanceTo(k * Ts)
        states.append(diagram.GetOutputPort("object_state").Eval(context).copy())
        barriers.append(SafetyStatus(diagram.GetOutputPort("safety_status").Eval(context)).min_barrier_m)
    return np.array(states), np.array(barriers)


@pytest.mark.slow
def test_at_1_m_per_s_toward_a_wall_with_the_human_pushing_all_of_U_h_the_barrier_holds(scenario, tmp_path):
    scenario.obstacles = [wall("wall", [0, -0.2, 0], [0, -1, 0], known_by="robot")]
    S0 = scenario.start_state.copy()
    S0[1] = -0.2 + 0.15 + 0.30  # 30 cm from the wall: h >= 0 at 1 m/s (braking 17 cm)
    S0[7] = -1.0
    settings = barrier_settings(scenario)
    assert min(c.barrier for c in barrier_constraints(settings, S0)) >= 0
    states, barriers = _edge_run(scenario, S0, (0.0, -70.0, 0.0), tmp_path=tmp_path)
    assert np.min(barriers) >= -ROTATION_TOLERANCE_M
    depth = object_box_penetrations(states, half_size(scenario), settings.walls[0])
    assert np.max(depth) <= -settings.margin + ROTATION_TOLERANCE_M  # the margin kept at every tick
    assert abs(states[-1, 7]) < 0.02  # held at rest against the 70 N push


@pytest.mark.slow
def test_under_a_panel_the_barrier_lets_the_object_pass_and_holds_the_gap_below_it(scenario, tmp_path):
    """3 cm below a robot-known panel, 3.5 cm in front of its face, the human
    pushes on under it (20 N) and up into it with all of U^h (70 N), and the
    robot follows (alpha = 0, it adds the push): the barrier holds at every
    tick while the separating direction it enforces changes from the face's
    to the one below the panel, and the object passes. (The filter of the
    previous session passes this scene too, within its 1 mm rotation
    tolerance; the direction choice was judged on the study's trials, where
    the face's row held the pair in front of the panel.)"""
    panel = box("panel", [0.55, 0.0, 0.45 + 0.05 + 0.03 + 0.15], [1.2, 0.02, 0.3], known_by="robot")
    scenario.obstacles = [panel]
    S0 = scenario.start_state.copy()
    S0[1] = 0.01 + 0.035 + 0.15
    settings = barrier_settings(scenario)
    assert min(c.barrier for c in barrier_constraints(settings, S0)) >= 0
    states, barriers = _edge_run(scenario, S0, (0.0, -20.0, 70.0), tmp_path=tmp_path)
    assert np.min(barriers) >= -ROTATION_TOLERANCE_M
    depth = object_box_penetrations(states, half_size(scenario), settings.boxes[0])
    assert np.max(depth) <= -settings.margin + ROTATION_TOLERANCE_M
    assert states[-1, 1] < -0.01 - 0.15  # all the way under the panel and out of its far side


@pytest.mark.slow
def test_pushed_down_at_all_of_U_h_the_object_stays_above_the_workspace_floor(scenario, tmp_path):
    S0 = scenario.start_state.copy()
    S0[2] = scenario.workspace.lower[2] + 0.05 + 0.25
    S0[8] = -0.5
    states, barriers = _edge_run(scenario, S0, (0.0, 0.0, -70.0), tmp_path=tmp_path)
    assert np.min(barriers) >= -ROTATION_TOLERANCE_M
    bottom = states[:, 2] - half_size(scenario)[2]
    assert np.min(bottom) >= scenario.workspace.lower[2] + barrier_settings(scenario).margin - ROTATION_TOLERANCE_M


@pytest.mark.slow
def test_a_steady_push_in_free_space_keeps_the_speed_bound(scenario, tmp_path):
    S0 = scenario.start_state.copy()
    S0[0] = 0.3
    states, _ = _edge_run(scenario, S0, (0.0, -35.0, 0.0), seconds=1.5, tmp_path=tmp_path)
    limit = scenario.controller.safety_filter.max_speed_m_per_s
    assert np.max(np.abs(states[:, 6:9])) <= limit / math.sqrt(3) + 1e-9
    assert np.max(np.linalg.norm(states[:, 6:9], axis=1)) <= limit


def test_the_follower_branch_is_a_damped_admittance(scenario):
    settings = arbiter_settings(scenario)
    S = scenario.start_state.copy()
    S[6:9] = [0.0, -0.3, 0.0]
    measured = np.array([0, -20.0, 0, 0, 0, 0])
    d = decide(settings, S, np.zeros(6), np.zeros(6), measured, latched=False)
    assert d.alpha == pytest.approx(1 - 20 / settings.delta_thr)
    follow = settings.K1 * measured[1] - (1 + settings.K1) * settings.follower_damping[1] * S[7]
    assert d.u_r[1] == pytest.approx((1 - d.alpha) * follow)
    # The paper's literal branch adds K1 u^h and no damping.
    literal_controller(scenario)
    literal = decide(arbiter_settings(scenario), S, np.zeros(6), np.zeros(6), measured, latched=False)
    assert literal.u_r[1] == pytest.approx((1 - d.alpha) * settings.K1 * measured[1])


@pytest.mark.slow
def test_a_push_then_let_go_comes_to_rest_and_is_taken_for_a_release(scenario, tmp_path):
    profile = tmp_path / "push_release.csv"
    profile.write_text("time,Fx,Fy,Fz,tx,ty,tz\n0,25,0,0,0,0,0\n0.999,25,0,0,0,0,0\n1.0,0,0,0,0,0,0\n30,0,0,0,0,0,0\n")
    scenario.human.model = ReplayHumanConfig(csv=str(profile))
    result = simulate(scenario, duration_s=6.0)
    log = result.log
    speed = np.linalg.norm(np.column_stack([log["vx"], log["vy"], log["vz"]]), axis=1)
    assert np.any(log["mode"] == MODE_RELEASED)
    assert np.all(log["alpha"][log["mode"] == MODE_RELEASED] == 1.0)
    # 1.5 s after the hand let go it is at rest (detected 0.5 s after, held 1.5 s).
    k = int(np.searchsorted(log["time"], 1.0 + 1.5))
    assert speed[k] < 0.01
    assert result.summary["collision_free"]


@pytest.mark.slow
def test_a_present_complying_human_is_never_taken_for_a_release(scenario):
    for share in (0.3, 0.5):
        scenario.human.model.follower_share = share
        summary = simulate(scenario, duration_s=10.0).summary
        assert summary["released_s"] == 0.0 and summary["min_alpha"] > 0.5 and summary["reached_target"]


def test_a_nan_reading_never_reaches_the_actuator(scenario):
    settings = arbiter_settings(scenario)
    S = scenario.start_state
    d = decide(settings, S, np.ones(6), np.ones(6), np.full(6, np.nan), latched=False)
    assert np.all(np.isfinite(d.u_r))
    u, _ = _filter_output(barrier_settings(scenario), S, np.full(6, np.nan), np.full(6, np.nan))
    assert np.all(np.isfinite(u))


@pytest.mark.slow
def test_a_box_the_robot_knows_is_kept_out_by_its_face_directions(scenario, tmp_path):
    scenario.obstacles = [box("panel", [0.55, -0.05, 0.45], [1.2, 0.02, 0.3], known_by="robot")]
    S0 = scenario.start_state.copy()
    S0[1] = -0.05 + 0.01 + 0.15 + 0.25
    S0[7] = -0.8
    states, barriers = _edge_run(scenario, S0, (0.0, -70.0, 0.0), tmp_path=tmp_path)
    assert np.min(barriers) >= -ROTATION_TOLERANCE_M
    depth = object_box_penetrations(states, half_size(scenario), barrier_settings(scenario).boxes[0])
    assert np.max(depth) < 0


def test_a_bad_safety_setting_is_one_line_and_exit_code_2(tmp_path, capsys):
    assert cli_main(["run", "--no-arm", "--no-html", "--out", str(tmp_path),
                     "--set", "controller.safety_filter.max_speed_m_per_s=2.5"]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "controller.safety_filter.max_speed_m_per_s" in err and "(0, 1]" in err


@pytest.mark.slow
def test_a_push_held_before_a_robot_known_wall_stalls_as_a_mutual_hold(scenario, tmp_path):
    scenario.obstacles = [wall("wall", [0, -0.2, 0], [0, -1, 0], known_by="robot")]
    profile = tmp_path / "push.csv"
    profile.write_text("t,Fx,Fy,Fz,tx,ty,tz\n0,0,-40,0,0,0,0\n100,0,-40,0,0,0,0\n")
    scenario.human.model = ReplayHumanConfig(csv=str(profile))
    scenario.target.xyz = [0.55, 0.2, 0.45]
    scenario.start.xyz = [0.55, 0.05, 0.45]
    scenario.simulation.stall_timeout_s = 2.0
    summary = simulate(scenario, duration_s=10.0).summary
    assert summary["end_reason"] == "stalled" and summary["collision_free"]
    assert summary["stall_cause"] == "mutual hold before a robot-known obstacle"
