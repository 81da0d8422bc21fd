"""The collaborative transport diagram: every piece, by name, wired.

::

    human ──u^h──┬─────────────────────────────► object ──S──┬──► sampler ──S_t──► arbiter, ur5e
      ▲          └─► sensor ──u^h_{t-Ts}──► arbiter ─u^r──►   │
      └──────────────────── S ─────────────────────────────────┤
                               mpc ◄──── S ───────────────────┘
                               mpc ──u*r, u_hat_h──► arbiter ──inferred points──► mpc

Systems (``diagram.GetSubsystemByName``): ``object`` (ObjectDynamics),
``object_sampler`` (SampleAndHold of S at every Ts), ``safety_sampler`` (of
S at the safety filter's own period, when it differs), ``human`` (the
scenario's human), ``sensor`` (ForceTorqueSensor), ``mpc`` (MpcPlanner),
``arbiter`` (TrustArbiter), ``ur5e`` (Ur5eArm, if ``robot.simulate_arm``),
the random sources ``human_noise``, ``sensor_noise``, ``sensor_dropout``,
``io_offsets``, and with Meshcat ``scene_graph``, ``ur5e_to_pose``,
``meshcat_visualizer`` and ``drawing``.

Exported output ports: ``object_state``, ``human_wrench``, ``robot_wrench`` (the
wrench on the object: the safety filter's output, or the arbiter's without
one), ``policy_robot_wrench`` (the arbiter's), ``safety_status`` (with the filter),
``measured_human_wrench``, ``u_star``, ``u_hat_h``, ``arbiter_status``,
``mpc_diagnostics``, ``inferred_obstacle_points``, ``planned_trajectory``,
``human_intent`` (zeros for humans without one), and with the arm
``joint_positions``, ``joint_torques``, ``arm_tracking``.

Timing: every controller runs at the ticks t = k Ts, but the safety filter,
which acts at its own period (a whole fraction of Ts: 12.5 ms by default) on
the state sampled at it, on the policy's wrench held since the last tick. The object is
continuous; the human, sensor, MPC and arm latch their outputs at each tick
(zero-order holds), the arbiter's policy output is computed from held values
and so is held too. The simulator integrates the object between ticks with
the held wrenches (fixed-step Runge-Kutta 3 in ``simulation.integration_substeps``
steps per tick).
"""

from __future__ import annotations

import math

import numpy as np
from pydrake.common import RandomDistribution
from pydrake.systems.framework import Diagram, DiagramBuilder
from pydrake.systems.primitives import ConstantVectorSource, RandomSource

from cotransport.diagrams.settings import (arbiter_settings, barrier_settings, human_task, make_planner,
                                           make_sensor, rigid_body_parameters, ur5e_mount)
from cotransport.systems.arbitration import TrustArbiter
from cotransport.systems.humans import INTENT_NAMES
from cotransport.systems.mpc import MpcPlanner, Planner
from cotransport.systems.object_dynamics import ObjectDynamics
from cotransport.systems.safety import SafetyFilter
from cotransport.systems.sampler import SampleAndHold
from cotransport.systems.ur5e_dynamic import DynamicArmConfig


def MakeCollaborativeTransportDiagram(scenario, meshcat=None, planner: Planner | None = None,
                                      realtime: bool = False) -> Diagram:
    """Build the diagram of a scenario (see module doc).

    Args:
        scenario: a validated :class:`cotransport.diagrams.scenario.Scenario`.
        meshcat: a ``pydrake.geometry.Meshcat`` to draw in, or None.
        planner: replace the scenario's planner by any
            :class:`~cotransport.systems.mpc.Planner`.
        realtime: apply ``controller.solve_time_budget_s``, a wall-clock
            budget on each MPC update, as a robot must. Off, the planner's
            budget is DAQP's iteration limit alone, so that a run's result
            does not depend on the machine's load.
    """
    c = scenario.controller
    Ts = c.time_step
    builder = DiagramBuilder()
    S0 = scenario.start_state

    dynamic = isinstance(scenario.robot.arm, DynamicArmConfig)
    obj = (builder.AddNamedSystem("object", MakeDynamicArmObject(scenario)) if dynamic
           else builder.AddNamedSystem("object", ObjectDynamics(rigid_body_parameters(scenario), S0)))
    sampler = builder.AddNamedSystem("object_sampler", SampleAndHold(Ts, S0))
    builder.Connect(obj.GetOutputPort("object_state"), sampler.get_input_port())

    mpc = builder.AddNamedSystem("mpc", MpcPlanner(planner or make_planner(scenario), c.p, Ts,
                                                   c.solve_time_budget_s if realtime else math.inf))
    builder.Connect(obj.GetOutputPort("object_state"), mpc.GetInputPort("object_state"))

    arbiter = builder.AddNamedSystem("arbiter", TrustArbiter(arbiter_settings(scenario)))
    builder.Connect(sampler.get_output_port(), arbiter.GetInputPort("object_state"))
    builder.Connect(mpc.GetOutputPort("u_star_r"), arbiter.GetInputPort("u_star_r"))
    builder.Connect(mpc.GetOutputPort("u_hat_h"), arbiter.GetInputPort("u_hat_h"))
    builder.Connect(arbiter.GetOutputPort("inferred_obstacle_points"),
                    mpc.GetInputPort("inferred_obstacle_points"))
    offsets = builder.AddNamedSystem("io_offsets", RandomSource(
        RandomDistribution.kUniform, arbiter.GetInputPort("random_offsets").size(), Ts))
    builder.Connect(offsets.get_output_port(), arbiter.GetInputPort("random_offsets"))

    human = _add_human(builder, scenario, obj, mpc, meshcat)
    sensor = builder.AddNamedSystem("sensor", make_sensor(scenario))
    # The sensor reads the true human wrench (kinematic arm) or the controller's
    # estimate from the plant's wrist reading (dynamic arm).
    builder.Connect(obj.GetOutputPort("human_wrench_estimate") if dynamic else human.GetOutputPort("human_wrench"),
                    sensor.GetInputPort("true_wrench"))
    noise = builder.AddNamedSystem("sensor_noise", RandomSource(RandomDistribution.kGaussian, 6, Ts))
    dropout = builder.AddNamedSystem("sensor_dropout", RandomSource(RandomDistribution.kUniform, 1, Ts))
    builder.Connect(noise.get_output_port(), sensor.GetInputPort("noise"))
    builder.Connect(dropout.get_output_port(), sensor.GetInputPort("dropout"))
    builder.Connect(sensor.GetOutputPort("measured_wrench"), arbiter.GetInputPort("measured_human_wrench"))

    if dynamic:
        # The dynamic arm's admittance decides the filter on its virtual object itself.
        robot_wrench = arbiter.GetOutputPort("robot_wrench")
        if obj.HasOutputPort("safety_status"):
            builder.ExportOutput(obj.GetOutputPort("safety_status"), "safety_status")
    else:
        robot_wrench = _add_safety_filter(builder, scenario, obj, sampler, arbiter, sensor)
    builder.Connect(human.GetOutputPort("human_wrench"), obj.GetInputPort("human_wrench"))
    builder.Connect(robot_wrench, obj.GetInputPort("robot_wrench"))

    builder.ExportOutput(obj.GetOutputPort("object_state"), "object_state")
    builder.ExportOutput(human.GetOutputPort("human_wrench"), "human_wrench")
    builder.ExportOutput(obj.GetOutputPort("robot_wrench_applied") if obj.HasOutputPort("robot_wrench_applied")
                         else robot_wrench, "robot_wrench")
    builder.ExportOutput(arbiter.GetOutputPort("robot_wrench"), "policy_robot_wrench")
    builder.ExportOutput(sensor.GetOutputPort("measured_wrench"), "measured_human_wrench")
    builder.ExportOutput(mpc.GetOutputPort("u_star"), "u_star")
    builder.ExportOutput(mpc.GetOutputPort("u_hat_h"), "u_hat_h")
    builder.ExportOutput(mpc.GetOutputPort("diagnostics"), "mpc_diagnostics")
    builder.ExportOutput(mpc.GetOutputPort("planned_trajectory"), "planned_trajectory")
    builder.ExportOutput(arbiter.GetOutputPort("status"), "arbiter_status")
    builder.ExportOutput(arbiter.GetOutputPort("inferred_obstacle_points"), "inferred_obstacle_points")
    if human.HasOutputPort("intent"):
        intent_port = human.GetOutputPort("intent")
    else:
        intent_port = builder.AddNamedSystem(
            "no_intent", ConstantVectorSource(np.zeros(len(INTENT_NAMES)))).get_output_port()
    builder.ExportOutput(intent_port, "human_intent")

    if dynamic:
        for name in ("joint_positions", "joint_torques", "arm_tracking", "human_wrench_estimate",
                     "reference_object_state", "arm_actuation"):
            builder.ExportOutput(obj.GetOutputPort(name), name)
        if meshcat is not None:
            _draw_arm(builder, scenario, obj.GetOutputPort("joint_positions"), meshcat)
    else:
        _add_arm(builder, scenario, sampler, robot_wrench, meshcat)
    if meshcat is not None:
        from cotransport.diagrams.drawing import CotransportDrawing
        live = getattr(scenario.human.model, "name", "") == "live"  # a person plays: gauges in the page
        drawing = builder.AddNamedSystem("drawing", CotransportDrawing(meshcat, scenario, Ts, gauges=live))
        builder.Connect(obj.GetOutputPort("object_state"), drawing.GetInputPort("object_state"))
        builder.Connect(human.GetOutputPort("human_wrench"), drawing.GetInputPort("human_wrench"))
        builder.Connect(robot_wrench, drawing.GetInputPort("robot_wrench"))
        builder.Connect(intent_port, drawing.GetInputPort("human_intent"))
        builder.Connect(arbiter.GetOutputPort("status"), drawing.GetInputPort("arbiter_status"))
        builder.Connect(arbiter.GetOutputPort("inferred_obstacle_points"),
                        drawing.GetInputPort("inferred_obstacle_points"))
        builder.Connect(mpc.GetOutputPort("planned_trajectory"), drawing.GetInputPort("planned_trajectory"))
    diagram = builder.Build()
    diagram.set_name("collaborative_transport")
    return diagram


def _add_human(builder, scenario, obj, mpc, meshcat):
    """The scenario's human model, its declared input ports connected."""
    human = builder.AddNamedSystem("human", scenario.human.model.make(human_task(scenario, meshcat)))
    if human.HasInputPort("object_state"):
        builder.Connect(obj.GetOutputPort("object_state"), human.GetInputPort("object_state"))
    if human.HasInputPort("noise"):
        noise = builder.AddNamedSystem("human_noise", RandomSource(
            RandomDistribution.kGaussian, human.GetInputPort("noise").size(), scenario.controller.time_step))
        builder.Connect(noise.get_output_port(), human.GetInputPort("noise"))
    if human.HasInputPort("u_star"):
        builder.Connect(mpc.GetOutputPort("u_star"), human.GetInputPort("u_star"))
    return human


def _add_safety_filter(builder, scenario, obj, sampler, arbiter, sensor):
    """The safety layer after the policy (``controller.safety_filter``);
    returns the port that carries the robot's wrench to the object."""
    settings = barrier_settings(scenario)
    if settings is None:
        return arbiter.GetOutputPort("robot_wrench")
    safety = builder.AddNamedSystem("safety_filter", SafetyFilter(settings))
    # The filter acts at its own, faster period, on the state sampled at it.
    fast = builder.AddNamedSystem("safety_sampler", SampleAndHold(settings.time_step, scenario.start_state))
    builder.Connect(obj.GetOutputPort("object_state"), fast.get_input_port())
    builder.Connect(fast.get_output_port(), safety.GetInputPort("object_state"))
    builder.Connect(arbiter.GetOutputPort("robot_wrench"), safety.GetInputPort("nominal_robot_wrench"))
    builder.ExportOutput(safety.GetOutputPort("status"), "safety_status")
    return safety.GetOutputPort("robot_wrench")


def _add_arm(builder, scenario, sampler, robot_wrench, meshcat):
    if not scenario.robot.simulate_arm:
        return None
    from pydrake.multibody.plant import MultibodyPlant
    from cotransport.systems.ur5e import Ur5eArm, add_ur5e, initial_joint_positions
    mount = ur5e_mount(scenario)
    plant = MultibodyPlant(time_step=0.0)
    add_ur5e(plant, mount.X_W_base)
    plant.Finalize()
    q0 = initial_joint_positions(mount, scenario.start_state)
    arm = builder.AddNamedSystem("ur5e", Ur5eArm(plant, mount, scenario.controller.time_step, q0))
    builder.Connect(sampler.get_output_port(), arm.GetInputPort("object_state"))
    builder.Connect(robot_wrench, arm.GetInputPort("robot_wrench"))
    builder.ExportOutput(arm.GetOutputPort("joint_positions"), "joint_positions")
    builder.ExportOutput(arm.GetOutputPort("joint_torques"), "joint_torques")
    builder.ExportOutput(arm.GetOutputPort("tracking"), "arm_tracking")
    if meshcat is not None:
        _draw_arm(builder, scenario, arm.GetOutputPort("joint_positions"), meshcat)
    return arm


def _draw_arm(builder, scenario, joint_positions, meshcat):
    """The UR5e's geometry in Meshcat at the given joint positions (a plant of
    its own for the geometry, registered with a SceneGraph)."""
    from pydrake.geometry import MeshcatVisualizer, MeshcatVisualizerParams, Role, SceneGraph
    from pydrake.multibody.plant import MultibodyPlant
    from pydrake.systems.rendering import MultibodyPositionToGeometryPose
    from cotransport.systems.ur5e import add_ur5e
    scene_graph = builder.AddNamedSystem("scene_graph", SceneGraph())
    plant = MultibodyPlant(time_step=0.0)
    plant.RegisterAsSourceForSceneGraph(scene_graph)
    add_ur5e(plant, ur5e_mount(scenario).X_W_base)
    plant.Finalize()
    to_pose = builder.AddNamedSystem("ur5e_to_pose", MultibodyPositionToGeometryPose(plant))
    builder.Connect(joint_positions, to_pose.get_input_port())
    builder.Connect(to_pose.get_output_port(), scene_graph.get_source_pose_port(plant.get_source_id()))
    params = MeshcatVisualizerParams()
    params.role = Role.kIllustration
    params.publish_period = scenario.controller.time_step
    params.prefix = "ur5e"
    viz = MeshcatVisualizer.AddToBuilder(builder, scene_graph, meshcat, params)
    viz.set_name("meshcat_visualizer")


def _dynamic_filter(scenario):
    """The dynamic arm's filter settings (None without a filter): the scene's
    problem with the arm's certified scale of U^r and U^h
    (diagrams/guarantee.py), at the admittance's period."""
    import dataclasses as dc
    from cotransport.diagrams.guarantee import dynamic_filter_scale, dynamic_wrench_limits
    from cotransport.systems.safety import filter_settings
    settings = barrier_settings(scenario)
    if settings is None:
        return None
    u_r, u_h = dynamic_wrench_limits(scenario, dynamic_filter_scale(scenario))
    return filter_settings(dc.replace(settings, u_r_max=u_r, u_h_max=u_h,
                                      time_step=scenario.robot.arm.admittance_period_s,
                                      max_angular_speed=scenario.robot.arm.filter_max_angular_speed_rad_per_s))


def MakeDynamicArmObject(scenario) -> Diagram:
    """``robot.arm: dynamic``: the UR5e and the object in a MultibodyPlant under
    the admittance controller (:mod:`cotransport.systems.ur5e_dynamic`), a
    diagram with ObjectDynamics' ports (``human_wrench``, ``robot_wrench``
    in; ``object_state`` out) and the arm's: ``joint_positions``,
    ``joint_torques`` (the plant's net actuation), ``arm_tracking``,
    ``human_wrench_estimate``, ``reference_object_state``, ``arm_actuation``
    and ``arm_state``. Its systems: ``plant``, ``admittance``,
    ``object_state``, ``wrist_sensor``, ``human_wrench_on_object``,
    ``actuation_monitor``, ``joint_positions``."""
    from cotransport.systems.ur5e import initial_joint_positions
    from cotransport.systems.ur5e_dynamic import (GRAVITY_W, ActuationMonitor, AdmittanceSettings,
                                                  HumanWrenchOnObject, ObjectStateFromPlant,
                                                  Ur5eAdmittanceController, WristForceTorque, make_arm_plant,
                                                  weight_shares)
    config = scenario.robot.arm
    mount = ur5e_mount(scenario)
    params = rigid_body_parameters(scenario)
    S0 = scenario.start_state
    sub = DiagramBuilder()
    plant, arm, body = make_arm_plant(mount, params, config)
    sub.AddNamedSystem("plant", plant)
    q0 = initial_joint_positions(mount, S0)
    plant.SetDefaultPositions(arm, q0)
    robot_share, human_share = weight_shares(scenario.robot.grasp_offset_O, scenario.human.grasp_offset_O)
    settings = AdmittanceSettings(mount=mount, params=params, object_mass=scenario.object.mass,
                                  object_inertia=np.asarray(scenario.object.inertia_diagonal(), float),
                                  robot_weight_share=robot_share,
                                  human_grasp_O=np.asarray(scenario.human.grasp_offset_O, float),
                                  period_s=config.admittance_period_s, safety=_dynamic_filter(scenario))
    controller = sub.AddNamedSystem("admittance", Ur5eAdmittanceController(settings, S0, q0))
    state = sub.AddNamedSystem("object_state", ObjectStateFromPlant(plant, scenario.controller.time_step, S0))
    wrist = sub.AddNamedSystem("wrist_sensor", WristForceTorque(plant))
    human = sub.AddNamedSystem("human_wrench_on_object", HumanWrenchOnObject(
        body.index(), scenario.human.grasp_offset_O, -human_share * scenario.object.mass * GRAVITY_W[2]))
    sub.Connect(plant.get_state_output_port(), state.GetInputPort("plant_state"))
    sub.Connect(plant.get_state_output_port(), wrist.GetInputPort("plant_state"))
    sub.Connect(plant.get_reaction_forces_output_port(), wrist.GetInputPort("reaction_forces"))
    sub.Connect(plant.get_state_output_port(arm), controller.GetInputPort("arm_state"))
    sub.Connect(plant.get_generalized_acceleration_output_port(arm), controller.GetInputPort("arm_acceleration"))
    sub.Connect(wrist.GetOutputPort("wrist_wrench"), controller.GetInputPort("wrist_wrench"))
    sub.Connect(controller.GetOutputPort("desired_state"), plant.get_desired_state_input_port(arm))
    sub.Connect(controller.GetOutputPort("feedforward_torque"), plant.get_actuation_input_port(arm))
    sub.Connect(plant.get_body_poses_output_port(), human.GetInputPort("body_poses"))
    sub.Connect(human.GetOutputPort("spatial_forces"), plant.get_applied_spatial_force_input_port())
    sub.ExportInput(human.GetInputPort("human_wrench"), "human_wrench")
    sub.ExportInput(controller.GetInputPort("robot_wrench"), "robot_wrench")
    sub.ExportOutput(state.GetOutputPort("object_state"), "object_state")
    sub.ExportOutput(plant.get_state_output_port(arm), "arm_state")
    sub.ExportOutput(plant.get_net_actuation_output_port(arm), "joint_torques")
    monitor = sub.AddNamedSystem("actuation_monitor", ActuationMonitor(config.servo_period_s))
    sub.Connect(plant.get_net_actuation_output_port(arm), monitor.get_input_port())
    sub.ExportOutput(monitor.get_output_port(), "arm_actuation")
    sub.ExportOutput(controller.GetOutputPort("tracking"), "arm_tracking")
    sub.ExportOutput(controller.GetOutputPort("human_wrench_estimate"), "human_wrench_estimate")
    sub.ExportOutput(controller.GetOutputPort("reference_object_state"), "reference_object_state")
    if settings.safety is not None:
        sub.ExportOutput(controller.GetOutputPort("safety_status"), "safety_status")
        sub.ExportOutput(controller.GetOutputPort("robot_wrench_applied"), "robot_wrench_applied")
    from pydrake.systems.primitives import MatrixGain
    positions = sub.AddNamedSystem("joint_positions", MatrixGain(np.hstack([np.eye(6), np.zeros((6, 6))])))
    sub.Connect(plant.get_state_output_port(arm), positions.get_input_port())
    sub.ExportOutput(positions.get_output_port(), "joint_positions")
    diagram = sub.Build()
    diagram.set_name("object")
    return diagram
