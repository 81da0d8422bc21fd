"""The UR5e as a plant: the wrist reading, the torque limits, the admittance,
and the closed loop with the dynamic arm."""

import numpy as np
import pytest
from pydrake.systems.analysis import Simulator
from pydrake.systems.framework import DiagramBuilder
from pydrake.systems.primitives import ConstantVectorSource

from cotransport.diagrams.settings import transport_task
from cotransport.systems.arm.dynamic import MakeDynamicArmDiagram
from cotransport.diagrams.run import simulate
from cotransport.diagrams.scenario import ScenarioError, load_scenario, shipped_scenario
from cotransport.systems.arm.ur5e import TORQUE_LIMITS_NM
from cotransport.systems.arm.plant import GRAVITY_W, weight_shares


def _dynamic(name="default", **overrides):
    return load_scenario(shipped_scenario(name), **{"robot.arm": "dynamic", **overrides})


def _arm_alone(scenario, human_wrench, robot_wrench):
    """The dynamic arm's diagram driven by constant wrenches."""
    builder = DiagramBuilder()
    arm = builder.AddSystem(MakeDynamicArmDiagram(scenario.robot.arm, transport_task(scenario)))
    for port, value in (("human_wrench", human_wrench), ("robot_wrench", robot_wrench)):
        source = builder.AddSystem(ConstantVectorSource(np.asarray(value, float)))
        builder.Connect(source.get_output_port(), arm.GetInputPort(port))
    diagram = builder.Build()
    simulator = Simulator(diagram)
    return diagram, arm, simulator


def test_the_wrist_reads_the_robot_share_of_the_weight_in_a_static_hold():
    """No push, no u^r: the plant's reaction at the weld, as the wrist reads it
    (the object's wrench on the flange, at the flange, in W), against the
    statics of the object held by the human's weight share at its grasp and
    the flange."""
    scenario = _dynamic()
    diagram, arm, simulator = _arm_alone(scenario, np.zeros(6), np.zeros(6))
    simulator.AdvanceTo(0.5)
    context = arm.GetMyContextFromRoot(simulator.get_context())
    wrist = arm.GetSubsystemByName("wrist_sensor")
    reading = wrist.GetOutputPort("wrist_wrench").Eval(wrist.GetMyContextFromRoot(simulator.get_context()))
    plant = arm.GetSubsystemByName("plant")
    plant_context = plant.GetMyContextFromRoot(simulator.get_context())
    X_WO = plant.GetBodyByName("object").EvalPoseInWorld(plant_context)
    p_G = plant.GetFrameByName("tool0").CalcPoseInWorld(plant_context).translation()
    m = scenario.object.mass
    _, human_share = weight_shares(scenario.robot.grasp_offset_O, scenario.human.grasp_offset_O)
    support = -human_share * m * GRAVITY_W  # up, at the human's grasp
    p_h = X_WO.multiply(np.asarray(scenario.human.grasp_offset_O, float))
    # The object in equilibrium: flange + support + weight = 0, in force and in moment about G.
    flange_force = -(support + m * GRAVITY_W)
    flange_torque = -(np.cross(p_h - p_G, support) + np.cross(X_WO.translation() - p_G, m * GRAVITY_W))
    np.testing.assert_allclose(reading[3:6], -flange_force, atol=0.05)
    np.testing.assert_allclose(reading[0:3], -flange_torque, atol=0.05)
    assert np.linalg.norm(reading[3:6]) == pytest.approx((1 - human_share) * m * 9.81, abs=0.05)
    # And it held still: the object where it started.
    S = arm.GetOutputPort("object_state").Eval(context)
    np.testing.assert_allclose(S[0:3], scenario.start_state[0:3], atol=1e-3)


def test_a_constant_push_gives_the_virtual_model_s_acceleration():
    """Zero u^r, 10 N along y on the object: the admittance renders the
    project's ObjectDynamics (no gravity in it, mass m): a = F / m, on the
    reference and on the real object, and the estimate reads the push."""
    scenario = _dynamic()
    push = np.array([0.0, -10.0, 0.0, 0.0, 0.0, 0.0])
    diagram, arm, simulator = _arm_alone(scenario, push, np.zeros(6))
    context = arm.GetMyContextFromRoot(simulator.get_context())
    simulator.AdvanceTo(0.1)
    v0 = arm.GetOutputPort("object_state").Eval(context)[6:9].copy()
    simulator.AdvanceTo(0.4)
    S = arm.GetOutputPort("object_state").Eval(context)
    reference = arm.GetOutputPort("reference_object_state").Eval(context)
    expected = push[1] / scenario.object.mass * 0.3  # change of v_y over 0.3 s (the object stays level)
    assert S[7] - v0[1] == pytest.approx(expected, rel=0.05)
    assert reference[7] == pytest.approx(S[7], abs=0.01)
    np.testing.assert_allclose(arm.GetOutputPort("human_wrench_estimate").Eval(context)[0:3], push[0:3], atol=0.3)
    assert np.linalg.norm(S[0:3] - reference[0:3]) < 0.005


def test_the_torques_never_exceed_the_rated_limits_under_a_push_the_wrist_cannot_hold():
    """70 N sideways at the human's grasp, 0.6 m from the flange, against a
    robot that holds still (u^r cancelling the push): more torque than the
    UR5e's second wrist joint has (28 N·m). The plant's net actuation stays
    within the limits at every servo step (the monitor's peak), and it does
    saturate."""
    scenario = _dynamic()
    push = np.array([0.0, 70.0, 0.0, 0.0, 0.0, 0.0])
    diagram, arm, simulator = _arm_alone(scenario, push, -push)
    context = arm.GetMyContextFromRoot(simulator.get_context())
    torques = []
    for k in range(1, 151):
        simulator.AdvanceTo(0.002 * k)
        torques.append(arm.GetOutputPort("joint_torques").Eval(context).copy())
    peak = arm.GetOutputPort("arm_actuation").Eval(context)
    assert np.all(np.abs(np.array(torques)) <= TORQUE_LIMITS_NM * (1 + 1e-9))
    assert np.all(peak[0:6] <= 1 + 1e-9)
    assert peak[0:6].max() == pytest.approx(1.0, abs=1e-3) and peak[6] > 0


@pytest.mark.slow
def test_the_default_run_with_the_dynamic_arm_tracks_and_estimates_the_human():
    """The issue's targets on the default scenario (sensor noise off): the
    estimate's RMS error against the true human force <= 2 N, tracking <= 5
    mm (no saturation here), and the run's outcome that of the kinematic arm."""
    scenario = _dynamic(**{"sensor.force_noise_N": 0.0, "sensor.torque_noise_Nm": 0.0})
    summary = simulate(scenario).summary
    kinematic = simulate(load_scenario(shipped_scenario("default"), **{"sensor.force_noise_N": 0.0,
                                                                       "sensor.torque_noise_Nm": 0.0})).summary
    arm = summary["arm"]
    assert arm["model"] == "dynamic" and kinematic["arm"]["model"] == "kinematic"
    assert arm["human_wrench_estimate_rms_N"] <= 2.0
    assert arm["torque_saturated_s"] == 0.0 and arm["max_tracking_error_m"] <= 0.005
    assert max(arm["peak_torque_fraction"]) <= 1.0
    assert summary["end_reason"] == kinematic["end_reason"] == "at_target"
    assert summary["time_to_target_s"] == pytest.approx(kinematic["time_to_target_s"], abs=0.25)


_FIG4_PAPER = {"controller.policy": "trust_safe_stop", "controller.safety_filter": "none",
               "controller.arbiter": "paper", "human.model.change_intent": "false"}


@pytest.mark.slow
def test_fig4_safe_stop_with_the_dynamic_arm_saturates_the_wrist():
    """Fig. 4 with trust_safe_stop (the paper's controller) and an arm that
    yields at its limits (no protective stop): the safe stop fires and brakes
    as with the kinematic arm, but holding the object against the human's
    70 N push at 0.6 m takes more than the UR5e's 28 N·m wrist: the arm
    saturates (never beyond its limits) and, yielding, lets the object
    through the panel: 18 cm deep at the middle of the 2 cm panel, between two
    50 ms samples (the kinematic arm keeps 32 mm; the same dynamic arm with
    unlimited torques keeps 29 mm, README). The grid of surface points that
    measured clearance before read about a centimetre: the most a point inside
    a 2 cm panel is from its surface."""
    scenario = _dynamic("fig4_wall_unknown_to_human", **_FIG4_PAPER, **{"robot.arm.protective_stop": "false"})
    summary = simulate(scenario).summary
    arm = summary["arm"]
    assert summary["safe_stop_s"] >= 1.0
    assert max(arm["peak_torque_fraction"]) <= 1.0 + 1e-9
    assert arm["torque_saturated_s"] > 0.1
    (collision,) = summary["collisions"]
    assert collision["obstacle"] == "wall" and collision["max_penetration_m"] > 0.1
    assert summary["min_clearance_robot_known_m"] == -collision["max_penetration_m"]


@pytest.mark.slow
@pytest.mark.parametrize("configuration", ["paper", "default"])
def test_fig4_s_push_beyond_the_arm_ends_in_a_protective_stop_before_the_panel(configuration):
    """Fig. 4's 70 N leader is beyond what the UR5e holds (its certified U^h
    is about a third of it): with the protective stop (the default), under
    the paper's controller and under the default configuration, the arm
    stops and holds when the feed-forward needs more than a rated torque,
    the run ends there with the stop's time reported, and the object never
    reaches the panel; the torques never saturated."""
    overrides = _FIG4_PAPER if configuration == "paper" else {}
    summary = simulate(_dynamic("fig4_wall_unknown_to_human", **overrides)).summary
    assert summary["end_reason"] == "protective_stop"
    assert summary["arm"]["protective_stop_s"] is not None and 1.0 < summary["arm"]["protective_stop_s"] < 6.0
    assert summary["collision_free"] and summary["min_clearance_robot_known_m"] > 0.01
    assert summary["arm"]["torque_saturated_s"] == 0.0 and max(summary["arm"]["peak_torque_fraction"]) <= 1.0


def test_a_bad_dynamic_arm_setting_is_refused_with_its_field():
    with pytest.raises(ScenarioError, match="robot.arm.admittance_period_s"):
        load_scenario(shipped_scenario("default"), **{"robot.arm": "!DynamicArmConfig {admittance_period_s: 0.001}"})
    with pytest.raises(ScenarioError, match="robot.arm"):
        load_scenario(shipped_scenario("default"), **{"robot.arm": "floppy"})


@pytest.mark.slow
def test_run_with_the_dynamic_arm_writes_its_summary_and_torque_plots(tmp_path):
    """The command line a user types: the summary's arm entries and the
    torques figure (against the rated limits) are written; a bad arm name is
    one line and exit code 2."""
    import json
    from cotransport.cli import main as cli_main
    assert cli_main(["run", "--duration", "1.5", "--plots", "--set", "robot.arm=dynamic", "--out", str(tmp_path)]) == 0
    summary = json.loads((tmp_path / "summary.json").read_text())
    assert summary["arm"]["model"] == "dynamic"
    assert {"torque_saturated_s", "max_tracking_error_m", "human_wrench_estimate_rms_N"} <= set(summary["arm"])
    assert (tmp_path / "torques.png").stat().st_size > 10_000
    assert "uh_est_Fx" in (tmp_path / "log.csv").read_text().splitlines()[0]
    assert cli_main(["run", "--set", "robot.arm=floppy", "--out", str(tmp_path / "bad")]) == 2


@pytest.mark.parametrize("port", ["arm_acceleration", "arm_state"])
def test_a_nan_on_the_driver_s_ports_never_reaches_the_actuators(port):
    """The admittance alone, on the ports a hardware driver serves (the
    arm's state, its acceleration): a NaN there stops and holds the arm, its
    feed-forward finite and within the ratings, the stop reported."""
    from cotransport.systems.arm import PROTECTIVE_STOP, ArmTracking
    from cotransport.systems.arm.ur5e import initial_joint_positions
    scenario = _dynamic()
    task = transport_task(scenario)
    arm = MakeDynamicArmDiagram(scenario.robot.arm, task)
    controller = arm.GetSubsystemByName("admittance")
    context = controller.CreateDefaultContext()
    q0 = initial_joint_positions(task.mount, task.start)
    values = {"arm_state": np.concatenate([q0, np.zeros(6)]), "arm_acceleration": np.zeros(6),
              "wrist_wrench": np.zeros(6), "robot_wrench": np.zeros(6)}
    values[port] = np.full(len(values[port]), np.nan)
    for name, value in values.items():
        controller.GetInputPort(name).FixValue(context, value)
    simulator = Simulator(controller, context)
    simulator.AdvanceTo(3 * scenario.robot.arm.admittance_period_s)
    feedforward = controller.GetOutputPort("feedforward_torque").Eval(context)
    desired = controller.GetOutputPort("desired_state").Eval(context)
    assert np.all(np.isfinite(feedforward)) and np.all(np.abs(feedforward) <= TORQUE_LIMITS_NM)
    assert np.all(np.isfinite(desired))
    assert ArmTracking(controller.GetOutputPort("tracking").Eval(context)).status == PROTECTIVE_STOP
