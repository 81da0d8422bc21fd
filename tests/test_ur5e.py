"""The UR5e: following the grasp pose, joint torques against Drake's inverse dynamics."""

import numpy as np
import pytest
from pydrake.multibody.tree import MultibodyForces

from cotransport.diagrams.settings import ur5e_mount
from cotransport.systems.arm.ur5e import (GRASP_FRAME, TORQUE_LIMITS_NM, Ur5eArm, initial_joint_positions,
                                      make_standalone_plant, object_pose)


@pytest.fixture
def arm(scenario):
    mount = ur5e_mount(scenario)
    plant = make_standalone_plant(mount)
    q0 = initial_joint_positions(mount, scenario.start_state)
    return Ur5eArm(plant, mount, scenario.controller.time_step, q0), plant


def _step(arm, context, times=1):
    for _ in range(times):
        update = arm.EvalUniquePeriodicDiscreteUpdate(context)
        context.SetDiscreteState(update)


def test_the_arm_holds_and_follows_the_grasp_pose(scenario, arm):
    system, plant = arm
    context = system.CreateDefaultContext()
    S = scenario.start_state.copy()
    system.GetInputPort("object_state").FixValue(context, S)
    system.GetInputPort("robot_wrench").FixValue(context, np.zeros(6))
    _step(system, context)
    position_error, angle_error, _, status = system.GetOutputPort("tracking").Eval(context)
    assert position_error < 1e-3 and angle_error < 1e-3 and status == 0
    # Move the object 2 cm and turn it 3 degrees; the arm catches up within a few ticks.
    S[1] -= 0.02
    S[5] += np.radians(3)
    system.GetInputPort("object_state").FixValue(context, S)
    _step(system, context, 4)
    position_error, angle_error, _, status = system.GetOutputPort("tracking").Eval(context)
    assert position_error < 1e-3 and angle_error < np.radians(0.2) and status == 0
    q = system.GetOutputPort("joint_positions").Eval(context)
    plant_context = plant.CreateDefaultContext()
    plant.SetPositions(plant_context, q)
    X = plant.GetFrameByName(GRASP_FRAME).CalcPoseInWorld(plant_context)
    X_desired = object_pose(S) @ ur5e_mount(scenario).X_OG
    np.testing.assert_allclose(X.translation(), X_desired.translation(), atol=1e-3)


def test_an_unreachable_object_is_reported(scenario, arm):
    system, _ = arm
    context = system.CreateDefaultContext()
    S = scenario.start_state.copy()
    S[0] -= 1.0  # a metre farther from the base than its reach allows
    system.GetInputPort("object_state").FixValue(context, S)
    system.GetInputPort("robot_wrench").FixValue(context, np.zeros(6))
    _step(system, context, 3)
    assert system.GetOutputPort("tracking").Eval(context)[3] == 1  # out of reach


def test_torques_match_inverse_dynamics(scenario, arm):
    system, plant = arm
    context = system.CreateDefaultContext()
    S = scenario.start_state
    wrench = np.array([5.0, -12.0, 20.0, 0.7, -0.4, 1.1])  # force W at the CoM, torque in O
    system.GetInputPort("object_state").FixValue(context, S)
    system.GetInputPort("robot_wrench").FixValue(context, wrench)
    tau = system.GetOutputPort("joint_torques").Eval(context)

    # Oracle: static inverse dynamics with the reaction of the object on the flange as an
    # external force: tau = ID(q, v=0, vdot=0, f_ext = -w at the grasp).
    q = system.GetOutputPort("joint_positions").Eval(context)
    pc = plant.CreateDefaultContext()
    plant.SetPositions(pc, q)
    X_WO = object_pose(S)
    frame = plant.GetFrameByName(GRASP_FRAME)
    X_WG = frame.CalcPoseInWorld(pc)
    F_W = wrench[0:3]
    tau_W = X_WO.rotation() @ wrench[3:6] - np.cross(X_WG.translation() - X_WO.translation(), F_W)
    forces = MultibodyForces(plant)
    plant.CalcForceElementsContribution(pc, forces)  # gravity
    body = frame.body()
    p_BoG_W = X_WG.translation() - body.EvalPoseInWorld(pc).translation()
    from pydrake.multibody.math import SpatialForce
    F_Bo_W = SpatialForce(-tau_W, -F_W).Shift(-p_BoG_W)
    body.AddInForce(pc, np.zeros(3), F_Bo_W, plant.world_frame(), forces)
    expected = plant.CalcInverseDynamics(pc, np.zeros(6), forces)
    np.testing.assert_allclose(tau, expected, atol=1e-8)
    assert np.all(np.abs(tau) < TORQUE_LIMITS_NM)


def test_poses_the_arm_reaches_are_reached_exactly_as_constraints():
    """Of sixty random object poses, fifteen inside the reach were refused by
    the pose-as-cost IK (1.0 to 6.8 mm off beside its posture regulariser);
    as constraints all but one (6.8 mm, a grasp beside the base) are met to
    0.1 mm per axis and 0.06 deg. A pose beyond the reach is still refused."""
    from cotransport.diagrams.scenario import load_scenario, shipped_scenario
    from cotransport.diagrams.settings import ur5e_mount
    from cotransport.systems.arm.ur5e import check_reachable, object_pose, solve_grasp_ik, plant_for
    scenario = load_scenario(shipped_scenario("default"), check_reach=False)
    mount = ur5e_mount(scenario)
    for xyz, yaw_deg in (([0.586, 0.443, 0.59], 25.0), ([0.819, -0.349, 0.272], 8.4),
                         ([0.884, -0.124, 0.572], -28.5), ([0.626, -0.407, 0.715], -17.3)):
        S = scenario.start_state.copy()
        S[0:3], S[5] = xyz, np.radians(yaw_deg)
        _, position_error, angle_error = solve_grasp_ik(plant_for(mount), object_pose(S) @ mount.X_OG)
        assert position_error <= np.sqrt(3) * 1.01e-4 and angle_error <= 1.01e-3
        assert check_reachable(mount, S) is None
    S = scenario.start_state.copy()
    S[0:3] = [-0.6, 0.0, 0.5]
    assert "reach" in check_reachable(mount, S)
