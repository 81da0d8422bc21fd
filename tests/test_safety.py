"""The safety layer: the certified filter on a bare context, its compiled
kernel against the numpy reference, and the closed loop at the edges of what
it promises: a corner of the workspace pushed into diagonally at a corner of
U^h, a yawed and rolled object under a panel beside a workspace face, a
torque that flips between the wrist sensor's samples, a biased reading, a
state no robot could save. The states are checked at every filter period
with the exact separating-axis test."""

import dataclasses as dc
import math

import numpy as np
import pytest
from pydrake.common import RandomGenerator
from pydrake.systems.analysis import Simulator
from pydrake.systems.framework import LeafSystem

import safety_reference as reference
from cotransport.cli import main as cli_main
from cotransport.diagrams.builder import MakeCollaborativeTransportDiagram
from cotransport.diagrams.run import simulate
from cotransport.diagrams.scenario import ScenarioError, validate
from cotransport.diagrams.settings import arbiter_settings, half_size, obstacle_set, transport_task
from cotransport.diagrams.variants import HUMAN_MODELS
from cotransport.systems.arbiter.arbitration import MODE_RELEASED, decide as arbiter_decide
from cotransport.systems.humans import ReplayHumanConfig
from cotransport.systems.model.obstacles import object_box_penetrations
from cotransport.systems.arbiter.policies import FollowerConfig
from cotransport.systems.safety.filter import SafetyFilter, SafetyStatus, decide, filter_settings

from conftest import box, literal_controller, wall


def barrier_settings(scenario):
    """The default safety filter's settings for the scenario's task."""
    return scenario.controller.safety_filter.settings(transport_task(scenario))


def _filter_output(settings, S, nominal):
    """The filter's outputs after one update on a bare context."""
    system = SafetyFilter(settings)
    context = system.CreateDefaultContext()
    system.GetInputPort("object_state").FixValue(context, S)
    system.GetInputPort("nominal_robot_wrench").FixValue(context, nominal)
    context.SetDiscreteState(system.EvalUniquePeriodicDiscreteUpdate(context))
    return (system.GetOutputPort("robot_wrench").Eval(context).copy(),
            SafetyStatus(system.GetOutputPort("status").Eval(context).copy()))


def test_far_from_everything_the_filter_passes_the_policy_wrench_unchanged(scenario):
    scenario.obstacles = [wall("wall", [0, -0.6, 0], [0, -1, 0], known_by="robot")]
    settings = barrier_settings(scenario)
    S = scenario.start_state.copy()
    S[6:9] = [0.05, -0.1, 0.02]
    rng = np.random.default_rng(0)
    for _ in range(20):
        nominal = rng.uniform(-1, 1, 6) * [60, 60, 60, 5, 5, 5]
        u, status = _filter_output(settings, S, nominal)
        np.testing.assert_allclose(u, nominal, atol=1e-9)
        assert status.active == 0 and status.feasible == 1 and status.min_barrier_m > 0.1


def test_near_a_wall_the_filter_takes_only_the_push_toward_it(scenario):
    scenario.obstacles = [wall("wall", [0, -0.2, 0], [0, -1, 0], known_by="robot")]
    settings = barrier_settings(scenario)
    S = scenario.start_state.copy()
    S[1] = -0.2 + 0.15 + 0.0332  # 5 mm margin + 26.7 mm to stop + 0.8 mm for the worst turn + 0.7 mm
    S[7] = -0.4  # approaching at 0.4 m/s: 26.7 mm to stop against the worst push (3 m/s²)
    u, status = _filter_output(settings, S, np.array([30.0, -60.0, 0, 0, 0, 0]))
    assert status.active == 1 and status.feasible == 1
    assert u[1] > 0  # it brakes instead of pushing on into the wall
    assert u[0] == pytest.approx(30.0)  # across the wall's normal, the policy's force stands


def test_a_nan_wrench_never_reaches_the_actuator(scenario):
    settings = arbiter_settings(scenario)
    S = scenario.start_state
    d = arbiter_decide(settings, S, np.ones(6), np.ones(6), np.full(6, np.nan), latched=False)
    assert np.all(np.isfinite(d.u_r))
    u, _ = _filter_output(barrier_settings(scenario), S, np.full(6, np.nan))
    assert np.all(np.isfinite(u))


def test_a_state_no_robot_could_save_is_reported_as_not_preventable(scenario):
    """0.9 m/s toward a robot-known wall 1 mm away: against a human pushing
    toward it the best brake, 3 m/s², needs 135 mm, more than even turning
    the object's 0.1 m side to the wall could win (100 mm). At 0.4 m/s (27 mm
    to stop) such a turn might save it: outside every certificate, but not
    claimed lost. 4 cm out, the same approach is certified."""
    scenario.obstacles = [wall("wall", [0, -0.2, 0], [0, -1, 0], known_by="robot")]
    S = scenario.start_state.copy()
    S[1] = -0.2 + 0.15 + 0.001
    S[7] = -0.9
    u, status = _filter_output(barrier_settings(scenario), S, np.zeros(6))
    assert status.feasible == 0 and status.preventable == 0
    assert u[1] == pytest.approx(100.0)  # it still brakes as hard as U^r allows
    S[7] = -0.4
    _, status = _filter_output(barrier_settings(scenario), S, np.zeros(6))
    assert status.feasible == 0 and status.preventable == 1
    S[1] += 0.04
    _, status = _filter_output(barrier_settings(scenario), S, np.zeros(6))
    assert status.feasible == 1 and status.preventable == 1


def test_the_kernel_is_the_numpy_reference(scenario):
    scenario.obstacles = [box("panel", [0.55, -0.2, 0.45], [1.2, 0.02, 0.3], known_by="robot"),
                          box("crate", [0.3, 0.3, 0.2], [0.1, 0.2, 0.1], known_by="both"),
                          wall("slope", [1.6, 0.0, 0.0], [0.6, 0.8, 0.0], known_by="robot")]
    settings = filter_settings(barrier_settings(scenario))
    rng = np.random.default_rng(0)
    previous, certified = None, 0
    for _ in range(1500):
        S = scenario.start_state.copy()
        S[0:3] += rng.uniform(-0.25, 0.25, 3)
        S[3:6] = rng.uniform(-0.2, 0.2, 3) * (rng.random() < 0.7)
        S[6:9] = rng.uniform(-0.3, 0.3, 3) * (rng.random() < 0.7)
        S[9:12] = rng.uniform(-0.3, 0.3, 3) * (rng.random() < 0.5)
        nominal = rng.uniform(-1, 1, 6) * [100, 100, 100, 15, 15, 15]
        if rng.random() < 0.2:
            previous = None
        mine = reference.decide(settings, S, nominal, previous)
        compiled = decide(settings, S, nominal, previous)
        np.testing.assert_allclose(compiled.wrench, mine.wrench, atol=1e-8)
        np.testing.assert_allclose(np.nan_to_num(compiled.status, neginf=-1e9),
                                   np.nan_to_num(mine.status, neginf=-1e9), atol=1e-8)
        certified += int(compiled.status[3])
        if compiled.certificate is not None and rng.random() < 0.8:
            previous = compiled.certificate
    assert certified > 300  # the comparison covers certified states, not only the fallback


def test_the_decisions_named_settings_are_the_kernels_parameters_in_order(scenario):
    """DecideArguments, built once per filter, is splatted positionally into the
    compiled decision: its names are the kernel's parameters after the
    previous certificate, and decide_packed's after the net wrench, in order,
    and the margin it carries is the config's."""
    import inspect
    from cotransport.systems.safety import kernels
    from cotransport.systems.safety.filter import DecideArguments
    parameters = list(inspect.signature(kernels.decide.py_func).parameters)
    assert list(DecideArguments._fields) == parameters[parameters.index("has_previous") + 1:]
    packed = list(inspect.signature(kernels.decide_packed.py_func).parameters)
    assert list(DecideArguments._fields) == packed[packed.index("net_wrench") + 1:]
    settings = filter_settings(barrier_settings(scenario))
    assert settings.decide_arguments.margin == scenario.controller.safety_filter.margin_m
    assert settings.decide_arguments is settings.decide_arguments  # built once


def test_loading_refuses_a_rate_bound_the_rows_cannot_keep(scenario):
    scenario.controller.safety_filter.time_step_s = 0.01
    with pytest.raises(ScenarioError, match="max_angular_speed_rad_per_s.*must be >= "):
        validate(scenario)


def test_a_bad_safety_setting_is_one_line_and_exit_code_2(tmp_path, capsys):
    assert cli_main(["run", "--no-arm", "--no-html", "--out", str(tmp_path),
                     "--set", "controller.safety_filter.max_speed_m_per_s=2.5"]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "controller.safety_filter.max_speed_m_per_s" in err and "(0, 1]" in err


# ----------------------------------------------------------------------------
# Closed loop at the edges
# ----------------------------------------------------------------------------

@dc.dataclass
class _PushingHumanConfig:
    """A test adversary: a constant force (W, N) and torque (O, N·m), the
    torque's sign flipped every ``flip_period_s`` if given (between the
    wrist sensor's samples), from the first instant."""

    force: tuple = (0.0, 0.0, 0.0)
    torque: tuple = (0.0, 0.0, 0.0)
    flip_period_s: float = 0.0
    name = "pushing"
    bracing_distance_m = 0.0

    def problems(self):
        return ()

    def make(self, task):
        return _PushingHuman(self)


@pytest.fixture(autouse=True)
def _pushing_human_registered():
    """The test adversary registered as a human model, for these tests only."""
    HUMAN_MODELS.register(_PushingHumanConfig)
    yield
    HUMAN_MODELS.unregister(_PushingHumanConfig)


class _PushingHuman(LeafSystem):
    def __init__(self, config):
        super().__init__()
        self._config = config
        period = config.flip_period_s or 1.0
        self._sign = self.DeclareDiscreteState([1.0])
        self._wrench_index = self.DeclareDiscreteState(self._wrench(1.0))
        if config.flip_period_s:
            self.DeclarePeriodicDiscreteUpdateEvent(period, 0.0, self._flip)
        self.DeclareStateOutputPort("human_wrench", self._wrench_index)

    def _wrench(self, sign):
        return np.concatenate([self._config.force, sign * np.asarray(self._config.torque, float)])

    def _flip(self, context, state):
        if context.get_time() <= 0.0:
            return
        sign = -context.get_discrete_state(self._sign).GetAtIndex(0)
        state.set_value(self._sign, [sign])
        state.set_value(self._wrench_index, self._wrench(sign))


def _closed_loop(scenario, seconds):
    """Simulate, returning the object's state and the filter's status at
    every filter period."""
    diagram = MakeCollaborativeTransportDiagram(scenario)
    simulator = Simulator(diagram)
    context = simulator.get_mutable_context()
    diagram.SetRandomContext(context, RandomGenerator(0))
    simulator.Initialize()
    step = scenario.controller.safety_filter.time_step_s
    states, statuses = [], []
    for k in range(1, int(round(seconds / step)) + 1):
        # Just past the tick: its updates handled, the object 1 ns on.
        simulator.AdvanceTo(k * step + 1e-9)
        states.append(diagram.GetOutputPort("object_state").Eval(context).copy())
        statuses.append(SafetyStatus(diagram.GetOutputPort("safety_status").Eval(context).copy()))
    return np.array(states), statuses


def _assert_safe(scenario, states, statuses):
    """Nothing the robot knows entered (beyond the filter's margin less
    1 µm of rounding), the workspace kept, the speed bound kept, and a
    certificate held at every period."""
    half = half_size(scenario)
    margin = scenario.controller.safety_filter.margin_m
    for o in obstacle_set(scenario).known_to("robot").all:
        assert np.max(object_box_penetrations(states, half, o)) <= -margin + 1e-6, o.name
    violation = max(obstacle_set(scenario).workspace_violation(s, half) for s in states)
    assert violation <= -margin + 1e-6
    speed = np.linalg.norm(states[:, 6:9], axis=1)
    assert np.max(speed) <= scenario.controller.safety_filter.max_speed_m_per_s + 1e-9
    assert all(s.feasible == 1 for s in statuses)


def _adversary(scenario, force, torque=(0.0, 0.0, 0.0), flip_period_s=0.0):
    scenario.human.model = _PushingHumanConfig(tuple(force), tuple(torque), flip_period_s)
    scenario.controller.policy = FollowerConfig()  # the robot adds the human's push: the worst policy


@pytest.mark.slow
def test_pushed_diagonally_into_a_corner_of_the_workspace_at_a_corner_of_U_h(scenario):
    """The issue's simplest failure of the earlier filter: (70, -70, 70) N from
    t = 0 on the default scene, and the robot adding the push."""
    _adversary(scenario, (70.0, -70.0, 70.0))
    states, statuses = _closed_loop(scenario, 4.0)
    _assert_safe(scenario, states, statuses)
    corner = np.asarray(scenario.workspace.upper) * [1, 0, 1] + np.asarray(scenario.workspace.lower) * [0, 1, 0]
    assert np.linalg.norm(states[-1, 0:3] - corner) < 0.5  # it was driven into the corner and held there


@pytest.mark.slow
def test_a_yawed_and_rolled_object_under_a_panel_beside_a_workspace_face(scenario):
    """0.5 deg of yaw and roll, the object 3 cm below a robot-known panel and
    2 cm from the workspace's -y face, the human pushing up into the panel,
    out through the face and along the panel at the corner of U^h, with a
    full torque."""
    lower = np.asarray(scenario.workspace.lower)
    half = half_size(scenario)
    scenario.start.xyz = [0.55, lower[1] + half[1] + 0.025, 0.45]
    scenario.start.rpy_deg = [0.5, 0.0, 0.5]
    top = 0.45 + half[2] + 0.03
    scenario.obstacles = [box("panel", [0.55, lower[1] + 0.3, top + 0.01], [1.2, 0.6, 0.02], known_by="robot")]
    validate(scenario, check_reach=False)
    _adversary(scenario, (70.0, -70.0, 70.0), (10.0, 10.0, 10.0))
    states, statuses = _closed_loop(scenario, 3.0)
    _assert_safe(scenario, states, statuses)


@pytest.mark.slow
def test_a_torque_flipped_between_the_sensors_samples_with_a_full_push(scenario):
    """10 N·m on every axis, its sign flipped every 2 ms (the wrist sensor
    samples every 50 ms), with 70 N toward a robot-known panel."""
    scenario.obstacles = [box("panel", [0.55, -0.2, 0.45], [1.2, 0.02, 0.3], known_by="robot")]
    _adversary(scenario, (0.0, -70.0, 0.0), (10.0, 10.0, 10.0), flip_period_s=0.002)
    states, statuses = _closed_loop(scenario, 3.0)
    _assert_safe(scenario, states, statuses)
    assert np.max(np.abs(states[:, 3:5])) < 0.2  # not tipped over


@pytest.mark.slow
def test_a_torque_bias_on_the_wrist_reading_changes_nothing_the_filter_allows(scenario):
    """A 10 N·m bias on the reading and a steady push down at all of U^h. The
    policy reads the biased sensor; the filter reads no sensor at all, so
    the floor holds as without the bias."""
    _adversary(scenario, (0.0, 0.0, -70.0))
    scenario.sensor.torque_bias_Nm = [10.0, 10.0, 10.0]
    scenario.sensor.force_bias_N = [0.0, 0.0, -10.0]
    states, statuses = _closed_loop(scenario, 3.0)
    _assert_safe(scenario, states, statuses)
    system = SafetyFilter(barrier_settings(scenario))
    assert [system.get_input_port(i).get_name() for i in range(system.num_input_ports())] == \
        ["object_state", "nominal_robot_wrench"]


@pytest.mark.slow
def test_a_steady_push_in_free_space_keeps_the_speed_bound(scenario):
    _adversary(scenario, (0.0, -35.0, 0.0))
    states, statuses = _closed_loop(scenario, 1.5)
    _assert_safe(scenario, states, statuses)
    limit = scenario.controller.safety_filter.max_speed_m_per_s
    assert np.max(np.abs(states[:, 6:9])) <= limit / math.sqrt(3) + 1e-9


# ----------------------------------------------------------------------------
# The policy's side of the layer (the arbiter)
# ----------------------------------------------------------------------------

def test_the_follower_branch_is_a_damped_admittance(scenario):
    settings = arbiter_settings(scenario)
    S = scenario.start_state.copy()
    S[6:9] = [0.0, -0.3, 0.0]
    measured = np.array([0, -20.0, 0, 0, 0, 0])
    d = arbiter_decide(settings, S, np.zeros(6), np.zeros(6), measured, latched=False)
    assert d.alpha == pytest.approx(1 - 20 / settings.delta_thr)
    follow = settings.K1 * measured[1] - (1 + settings.K1) * settings.follower_damping[1] * S[7]
    assert d.u_r[1] == pytest.approx((1 - d.alpha) * follow)
    # The paper's literal branch adds K1 u^h and no damping.
    literal_controller(scenario)
    literal = arbiter_decide(arbiter_settings(scenario), S, np.zeros(6), np.zeros(6), measured, latched=False)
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


@pytest.mark.slow
@pytest.mark.parametrize("push_N", [15.0, 35.0, 60.0])
def test_after_a_push_toward_a_panel_a_passive_hand_is_carried_to_the_target(scenario, tmp_path, push_N):
    """The human pushes toward the panel only the robot knows (Fig. 4's) for
    4.5 s, then holds on without pushing: the robot brings the object to rest
    once, then carries it on to the target instead of taking every quiet
    wrist for a new release (which stalled it 25 cm short)."""
    scenario.obstacles = [box("wall", [0.55, -0.2, 0.45], [1.2, 0.02, 0.3], known_by="robot")]
    scenario.target.xyz = [0.55, -0.55, 0.45]
    profile = tmp_path / "push.csv"
    profile.write_text(f"t,Fx,Fy,Fz,tx,ty,tz\n0,0,{-push_N},0,0,0,0\n4.499,0,{-push_N},0,0,0,0\n"
                       "4.5,0,0,0,0,0,0\n100,0,0,0,0,0,0\n")
    scenario.human.model = ReplayHumanConfig(csv=str(profile))
    scenario.simulation.stall_timeout_s = 0.0
    summary = simulate(scenario, duration_s=4.5 + 15.0).summary
    assert summary["reached_target"] and summary["collision_free"]
    assert summary["time_to_target_s"] <= 4.5 + 15.0


# ----------------------------------------------------------------------------
# The red team's breaks of the first certified filter, kept broken-proof
# ----------------------------------------------------------------------------

@pytest.mark.slow
def test_riding_the_speed_bound_while_turning_keeps_the_certificate(scenario):
    """A corner push with torques flipped every 3-6 ms: the body-frame
    integration drifts the world velocity by ~1e-9 m/s a period, which
    broke the speed rows when they had no buffer."""
    scenario.obstacles = []
    _adversary(scenario, (-70.0, 70.0, 70.0), (10.0, 10.0, 10.0), flip_period_s=0.006)
    states, statuses = _closed_loop(scenario, 1.0)
    _assert_safe(scenario, states, statuses)


def test_a_lower_face_at_its_buffer_gives_a_finite_full_push_away():
    """The corridor's lower face within ROW_BUFFER while approaching it: the
    row is the full push away, not +inf (which dropped a holding certificate)."""
    from cotransport.systems.safety.certificate_kernels import ROW_BUFFER, axis_interval
    lo, hi, _, _ = axis_interval(0.3, 0.5 * ROW_BUFFER, -1e-4, -10.0, 10.0, 7.0, 0.002, 0.577)
    assert lo == hi == 10.0


@pytest.mark.slow
def test_a_steady_pitch_torque_cannot_tip_the_object_past_the_tilt_bound(scenario):
    _adversary(scenario, (0.0, 0.0, 0.0), (0.0, 10.0, 0.0))
    states, statuses = _closed_loop(scenario, 4.0)
    _assert_safe(scenario, states, statuses)
    from cotransport.systems.model.rotations import rotation_matrices
    tilt = np.arccos(np.clip(rotation_matrices(states[:, 3:6])[:, 2, 2], -1, 1))
    assert np.max(tilt) <= scenario.controller.safety_filter.max_tilt_rad + 1e-6


@pytest.mark.parametrize("human_N", [100.0, 120.0])
def test_a_human_as_strong_as_the_robot_is_never_certified_and_never_raises(scenario, human_N):
    scenario.human.force_limit_N = human_N
    S = scenario.start_state.copy()
    S[8] = -0.2
    u, status = _filter_output(barrier_settings(scenario), S, np.full(6, 5.0))
    assert status.feasible == 0 and status.preventable == 0 and np.all(np.isfinite(u))


def test_loading_refuses_a_speed_bound_gravity_makes_too_tight(scenario):
    scenario.simulation.gravity = [0.0, 0.0, -9.81]
    scenario.robot.force_limit_N = 200.0
    scenario.controller.safety_filter.time_step_s = 0.005
    scenario.controller.safety_filter.max_angular_speed_rad_per_s = 1.6
    scenario.controller.safety_filter.max_speed_m_per_s = 0.236
    with pytest.raises(ScenarioError, match="max_speed_m_per_s.*must be >= "):
        validate(scenario)


def test_loading_refuses_a_filter_period_below_its_buffers(scenario):
    scenario.controller.safety_filter.time_step_s = 1e-4
    with pytest.raises(ScenarioError, match="time_step_s"):
        validate(scenario)
