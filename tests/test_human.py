"""Humans and the wrist sensor, each on its own and in the closed loop."""

import numpy as np
import pytest
from pydrake.common import RandomGenerator
from pydrake.systems.analysis import Simulator

from cotransport.diagrams.builder import MakeCollaborativeTransportDiagram
from cotransport.diagrams.run import simulate
from cotransport.systems.arm.force_sensor import ForceTorqueSensor
from cotransport.diagrams.settings import human_task
from cotransport.systems.humans import (BlendedHuman, HumanIntent, ReplayError, ReplayHuman, load_force_profile,
                                        plan_waypoints)

from conftest import box, literal_controller


@pytest.mark.slow
@pytest.mark.parametrize("share", [0.3, 0.5])  # the default, and p of Assumption 1
def test_follower_supplies_its_share_of_the_input_and_stays_gentle(scenario, share):
    scenario.human.model.follower_share = share
    literal_controller(scenario)  # the paper's robot: (1 - p) u* and K1 u^h
    result = simulate(scenario, duration_s=8.0)
    log = result.log
    F_h = np.column_stack([log[f"uh_F{a}"] for a in "xyz"])
    F_total = F_h + np.column_stack([log[f"ur_F{a}"] for a in "xyz"])
    pushing = np.linalg.norm(F_total, axis=1) > 1.0  # where the pair accelerates or brakes it
    measured = np.sum(F_h[pushing] * F_total[pushing]) / np.sum(F_total[pushing] ** 2)
    # A little less than its share: the follower lags (0.15 s delay, 0.1 s low-pass)
    # and does not feed the motion its arm damps.
    assert share - 0.1 < measured <= share + 0.02
    assert result.summary["peak_human_force_N"] < 10.0
    assert result.summary["min_alpha"] > 0.5
    assert result.summary["reached_target"]


def test_a_box_only_the_human_knows_turns_its_force_away_within_its_limits(scenario):
    scenario.obstacles = [box("crate", [0.40, 0.0, 0.46], [0.2, 0.1, 0.22], known_by="human")]
    human = BlendedHuman(scenario.human.model, human_task(scenario))
    context = human.CreateDefaultContext()
    human.GetInputPort("noise").FixValue(context, np.zeros(6))
    # The object 4 cm from the crate's +y face, moving toward it.
    S = scenario.start_state.copy()
    S[1] = 0.05 + 0.15 + 0.04
    S[7] = -0.25
    human.GetInputPort("object_state").FixValue(context, S)
    for _ in range(12):  # long enough to pass the reaction delay and the blend
        context.SetDiscreteState(human.EvalUniquePeriodicDiscreteUpdate(context))
    force = human.GetOutputPort("human_wrench").Eval(context)
    intent = HumanIntent(human.GetOutputPort("intent").Eval(context))
    leadership, nearest = intent.leadership, intent.nearest_seen_obstacle_m
    assert nearest < 0.1 and leadership > 0.5
    # It does not push on into the crate (-y): it brakes and steers over or under it.
    assert force[1] > 0 or abs(force[2]) > abs(force[1])
    assert np.all(np.abs(force[0:3]) <= scenario.human.force_limit_N + 1e-9)


def _held_leader(scenario, **config):
    """A leader pulling toward its goal (the default target) while the object
    is held still at the start: what a robot that will not move feels like."""
    scenario.human.model.leadership = 1.0
    for key, value in config.items():
        setattr(scenario.human.model, key, value)
    human = BlendedHuman(scenario.human.model, human_task(scenario))
    context = human.CreateDefaultContext()
    human.GetInputPort("noise").FixValue(context, np.zeros(6))
    return human, context


def _ticks(human, context, S, seconds):
    human.GetInputPort("object_state").FixValue(context, S)
    for _ in range(int(round(seconds / 0.05))):
        context.SetTime(context.get_time() + 0.05)
        context.SetDiscreteState(human.EvalUniquePeriodicDiscreteUpdate(context))
    return HumanIntent(human.GetOutputPort("intent").Eval(context))


def test_a_held_leader_yields_then_plans_its_route_again_from_where_it_is_carried(scenario):
    human, context = _held_leader(scenario)
    S = scenario.start_state.copy()
    intent = _ticks(human, context, S, 1.0)
    assert intent.resolve == 1 and intent.resistance_s > 0.5  # held, still trying
    intent = _ticks(human, context, S, 1.5)
    assert intent.resolve == 0 and intent.route_changes == 0  # yielded: follows its partner
    force = human.GetOutputPort("human_wrench").Eval(context)
    assert np.linalg.norm(force[0:3]) < 5.0  # it has stopped pulling along its plan
    S[0:3] += [0.0, 0.0, 0.10]  # carried 10 cm: not far enough to try again
    intent = _ticks(human, context, S, 0.5)
    assert intent.resolve == 0
    S[0:3] += [0.0, 0.0, 0.10]  # 20 cm from where it yielded
    intent = _ticks(human, context, S, 0.5)
    assert intent.resolve == 1 and intent.route_changes == 1
    route = human.route(context)
    np.testing.assert_allclose(route[0], S[0:3], atol=1e-9)  # planned from where it now is
    np.testing.assert_allclose(route[-1], scenario.target.xyz)
    # around what stopped it: a felt box just ahead of where it yielded, along its pull (-y, to the goal)
    (felt,) = human.felt(context)
    start = scenario.start_state
    assert felt.center[1] < start[1] - 0.15 and abs(felt.center[2] - start[2]) < 1e-9
    np.testing.assert_allclose(route, plan_waypoints(human_task(scenario), S[0:3], [felt]))
    for a, b in zip(route[:-1], route[1:]):
        for t in np.linspace(0, 1, 40):
            p = a + t * (b - a)
            assert not np.all(np.abs(p - felt.center) < felt.half_size + human_task(scenario).half_size)
    # and it leads along the new route toward its goal, at its pace
    S[6:9] = 0.0
    _ticks(human, context, S, 0.3)
    force = human.GetOutputPort("human_wrench").Eval(context)
    toward = route[1] - S[0:3]
    assert force[0:3] @ toward > 0.5 * np.linalg.norm(force[0:3]) * np.linalg.norm(toward)


def test_a_felt_box_at_the_goal_does_not_turn_the_route_away_from_it(scenario):
    """Stopped just short of its goal (seed 2's trial 37: held 4 cm above the
    target), the human must not take the goal itself for blocked; a box felt
    early on the way is routed around."""
    from cotransport.systems.humans.blended import felt_box
    task = human_task(scenario)
    above_goal = scenario.target_state.copy()
    above_goal[2] += 0.04
    at_goal = felt_box(above_goal, task.half_size, np.array([0.0, 0.0, -5.0]))
    np.testing.assert_allclose(plan_waypoints(task, above_goal[0:3], [at_goal]),
                               plan_waypoints(task, above_goal[0:3]))
    early = scenario.start_state.copy()  # a quarter of the way, pushing on toward the goal (-y)
    early[0:3] = 0.75 * scenario.start_state[0:3] + 0.25 * scenario.target_state[0:3]
    before = early.copy()
    before[1] += 0.2
    in_the_way = felt_box(early, task.half_size, np.array([0.0, -5.0, 0.0]))
    assert len(plan_waypoints(task, before[0:3], [in_the_way])) > len(plan_waypoints(task, before[0:3]))


def test_with_change_intent_off_a_gentle_held_push_never_yields(scenario):
    """The human of earlier versions: it yields only from a pull above half
    of U^h, and never plans again."""
    human, context = _held_leader(scenario, change_intent=False, stiffness_N_per_m=20.0, damping_Ns_per_m=0.0)
    S = scenario.start_state.copy()
    intent = _ticks(human, context, S, 4.0)
    assert intent.resolve == 1 and intent.route_changes == 0
    # The same gentle push with change_intent: it yields.
    human, context = _held_leader(scenario, change_intent=True, stiffness_N_per_m=20.0, damping_Ns_per_m=40.0)
    intent = _ticks(human, context, S, 4.0)
    assert intent.resolve == 0


def _forces(scenario, seed):
    diagram = MakeCollaborativeTransportDiagram(scenario)
    simulator = Simulator(diagram)
    context = simulator.get_mutable_context()
    diagram.SetRandomContext(context, RandomGenerator(seed))
    forces = []
    for k in range(1, 21):
        simulator.AdvanceTo(k * scenario.controller.time_step)
        forces.append(diagram.GetOutputPort("human_wrench").Eval(context).copy())
    return np.array(forces)


@pytest.mark.slow
def test_same_seed_same_forces_other_seed_other_noise(scenario):
    a, b, c = _forces(scenario, 7), _forces(scenario, 7), _forces(scenario, 8)
    np.testing.assert_array_equal(a, b)
    assert np.max(np.abs(a - c)) > 1e-3


def test_replay_reproduces_the_csv_at_its_samples(tmp_path):
    rows = np.array([[0.0, 1, 2, 3, 0.1, 0.2, 0.3], [0.1, -4, 5, 6, 0.0, 0.0, 0.1], [0.25, 7, 8, -9, 0.3, 0.2, 0.1]])
    path = tmp_path / "push.csv"
    path.write_text("t,Fx,Fy,Fz,tx,ty,tz\n" + "\n".join(",".join(str(v) for v in r) for r in rows) + "\n")
    profile = load_force_profile(path)
    human = ReplayHuman(profile, time_step=0.05)
    for row in rows:
        np.testing.assert_allclose(human.wrench_at(row[0]), row[1:], rtol=0, atol=1e-12)
    np.testing.assert_allclose(human.wrench_at(0.05), 0.5 * (rows[0, 1:] + rows[1, 1:]))
    np.testing.assert_allclose(human.wrench_at(9.0), rows[-1, 1:], rtol=0, atol=1e-12)  # held after the end
    simulator = Simulator(human)
    simulator.AdvanceTo(0.1 + 1e-6)
    np.testing.assert_allclose(human.GetOutputPort("human_wrench").Eval(simulator.get_context()), rows[1, 1:],
                               rtol=0, atol=1e-12)


@pytest.mark.parametrize("text, reason", [
    ("t,Fx,Fy,Fz,tx,ty\n0,1,2,3,4,5\n", "missing column(s) tz"),
    ("t,Fx,Fy,Fz,tx,ty,tz\n0,1,2,3,4,5,6\n0,1,2,3,4,5,6\n", "time must increase strictly"),
    ("t,Fx,Fy,Fz,tx,ty,tz\n0,1,2,nan,4,5,6\n", "column Fz is not finite"),
    ("t,Fx,Fy,Fz,tx,ty,tz\n0,1,2,three,4,5,6\n", "must be a number"),
    ("t,Fx,Fy,Fz,tx,ty,tz\n", "no data rows"),
])
def test_bad_replay_files_are_rejected_with_their_reason(tmp_path, text, reason):
    path = tmp_path / "bad.csv"
    path.write_text(text)
    with pytest.raises(ReplayError) as info:
        load_force_profile(path)
    assert reason in str(info.value) and str(path) in str(info.value)


def test_sensor_delays_one_sample_and_adds_bias_and_noise():
    sensor = ForceTorqueSensor(0.05, force_noise=0.5, bias=np.array([1.0, 0, 0, 0, 0, 0]),
                               dropout_probability=0.5)
    context = sensor.CreateDefaultContext()
    true = np.array([10.0, -5, 2, 0.1, 0.2, 0.3])
    sensor.GetInputPort("true_wrench").FixValue(context, true)
    sensor.GetInputPort("noise").FixValue(context, np.ones(6))
    sensor.GetInputPort("dropout").FixValue(context, [0.9])  # kept
    np.testing.assert_array_equal(sensor.GetOutputPort("measured_wrench").Eval(context), np.zeros(6))
    context.SetDiscreteState(sensor.EvalUniquePeriodicDiscreteUpdate(context))
    expected = true + np.array([1.0, 0, 0, 0, 0, 0]) + np.array([0.5, 0.5, 0.5, 0, 0, 0])
    np.testing.assert_allclose(sensor.GetOutputPort("measured_wrench").Eval(context), expected)
    sensor.GetInputPort("true_wrench").FixValue(context, 2 * true)
    sensor.GetInputPort("dropout").FixValue(context, [0.1])  # lost: the last sample stands
    context.SetDiscreteState(sensor.EvalUniquePeriodicDiscreteUpdate(context))
    np.testing.assert_allclose(sensor.GetOutputPort("measured_wrench").Eval(context), expected)


def _updates(system, context, n):
    outputs = []
    for _ in range(n):
        context.SetTime(context.get_time() + 0.05)
        context.SetDiscreteState(system.EvalUniquePeriodicDiscreteUpdate(context))
        outputs.append(system.GetOutputPort("human_wrench").Eval(context).copy())
    return np.array(outputs)


def test_live_human_reads_the_meshcat_sliders_and_ramps_like_a_hand():
    from pydrake.geometry import Meshcat
    from cotransport.systems.humans import LiveHuman
    meshcat = Meshcat()
    human = LiveHuman(meshcat, 0.05, np.array([70.0] * 3 + [10.0] * 3))
    meshcat.SetSliderValue("human Fy [N]", -21.0)  # on the 0.7 N slider grid
    meshcat.SetSliderValue("human tz [Nm]", 3.0)
    meshcat.SetSliderValue("human Fz [N]", 500.0)  # the slider clamps to its range, U^h
    context = human.CreateDefaultContext()
    wrenches = _updates(human, context, 10)
    # At most 200 N/s and 20 N·m/s: 10 N and 1 N·m a period, never a step of 70 N.
    assert np.all(np.abs(np.diff(np.vstack([np.zeros(6), wrenches]), axis=0)) <= [10, 10, 10, 1, 1, 1] + np.full(6, 1e-9))
    np.testing.assert_allclose(wrenches[-1], [0, -21, 70, 0, 0, 3])


def _click(meshcat, name):
    """What a browser sends when a button is clicked (or its key pressed): a
    msgpack map {type: button, name: ...}."""
    def text(value):
        data = value.encode()
        return (bytes([0xA0 | len(data)]) if len(data) < 32 else bytes([0xD9, len(data)])) + data
    meshcat._InjectWebsocketMessage(message=b"\x82" + text("type") + text("button") + text("name") + text(name))


def test_a_held_key_pushes_along_its_axis_and_lets_go_after_it_is_released():
    from pydrake.geometry import Meshcat
    from cotransport.systems.humans import LiveHuman, LiveHumanConfig
    meshcat = Meshcat()
    config = LiveHumanConfig()
    human = LiveHuman(meshcat, 0.05, np.array([70.0] * 3 + [10.0] * 3), config)
    context = human.CreateDefaultContext()
    pushes = []
    for _ in range(8):  # W held: the browser repeats its key-down, here every 0.2 s
        _click(meshcat, "push +x (W)")
        pushes.append(_updates(human, context, 4))
    pushes = np.vstack(pushes)
    assert np.all(pushes[:, 1:] == 0)
    np.testing.assert_allclose(pushes[:3, 0], [10, 20, 30])  # ramps at 200 N/s
    np.testing.assert_allclose(pushes[3:, 0], config.key_force_N)  # and holds while the key repeats
    after = _updates(human, context, 20)[:, 0]  # released: it holds key_hold_s after the last key-down, then lets go
    held = int(round(config.key_hold_s / 0.05))
    assert np.all(after[:held - 4] == config.key_force_N) and after[-1] == 0
    _click(meshcat, "turn -yaw (E)")
    turn = _updates(human, context, 6)
    assert np.all(turn[:, 0:5] == 0) and turn[-1, 5] == -config.key_torque_Nm


def test_an_effortful_leader_held_still_pushes_harder_up_to_its_limit_and_eases_once_followed(scenario):
    """max_push_N: the integral of its leading force, capped; it falls once
    the object goes its way (the leading force then turns against it)."""
    plain, plain_context = _held_leader(scenario, yield_after_s=0.0, stiffness_N_per_m=20.0)
    S = scenario.start_state.copy()
    _ticks(plain, plain_context, S, 3.0)
    gentle = np.linalg.norm(plain.GetOutputPort("human_wrench").Eval(plain_context)[0:3])
    assert HumanIntent(plain.GetOutputPort("intent").Eval(plain_context)).effort_N == 0.0  # off by default
    human, context = _held_leader(scenario, yield_after_s=0.0, stiffness_N_per_m=20.0, max_push_N=40.0,
                                  effort_time_constant_s=0.5)
    intent = _ticks(human, context, S, 3.0)
    hard = np.linalg.norm(human.GetOutputPort("human_wrench").Eval(context)[0:3])
    assert 0.0 < intent.effort_N <= 40.0 + 1e-9 and hard > gentle + 10.0
    moving = S.copy()
    moving[7] = -0.6  # carried its way (toward its goal, -y) faster than its pace
    eased = _ticks(human, context, moving, 1.0)
    assert eased.effort_N < intent.effort_N


def test_it_resists_an_approach_to_what_it_sees_and_holds_before_steering_around(scenario):
    scenario.obstacles = [box("crate", [0.55, 0.0, 0.45], [0.3, 0.1, 0.3], known_by="human")]
    S = scenario.start_state.copy()
    S[1] = 0.05 + 0.15 + 0.15  # 15 cm from the crate's +y face: within its reaction distance
    S[7] = -0.2  # moving toward it
    pushes = {}
    for name, config in (("plain", {}), ("resisting", {"resist_approach_Ns_per_m": 200.0}),
                         ("holding", {"hold_s": 1.0})):
        for key, value in config.items():
            setattr(scenario.human.model, key, value)
        human = BlendedHuman(scenario.human.model, human_task(scenario))
        context = human.CreateDefaultContext()
        human.GetInputPort("noise").FixValue(context, np.zeros(6))
        _ticks(human, context, S, 0.5)
        pushes[name] = human.GetOutputPort("human_wrench").Eval(context)[0:3].copy()
        if name == "holding":  # after its hold it steers around (over or under) the crate
            _ticks(human, context, S, 1.0)
            pushes["after the hold"] = human.GetOutputPort("human_wrench").Eval(context)[0:3].copy()
        for key in config:
            setattr(scenario.human.model, key, getattr(type(scenario.human.model)(), key))
    assert pushes["resisting"][1] > pushes["plain"][1] + 10.0  # pushes back along +y, away from the crate
    assert abs(pushes["holding"][2]) < 0.5 * abs(pushes["plain"][2])  # no steering over or under yet
    assert abs(pushes["after the hold"][2]) > 2.0 * abs(pushes["holding"][2])
