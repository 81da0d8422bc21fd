"""The collaborative transport diagram: every piece, by name, wired.

::

    human ──u^h──┬─────────────────────────────► object ──S──┬──► sampler ──S_t──► arbiter, ur5e
      ▲          └─► sensor ──u^h_{t-Ts}──► arbiter ─u^r──►   │
      └──────────────────── S ─────────────────────────────────┤
                               mpc ◄──── S ───────────────────┘
                               mpc ──u*r, u_hat_h──► arbiter ──inferred points──► mpc
               arbiter ──u^r (policy)──► safety_filter ──u^r──► object, ur5e

The builder decides once (:mod:`cotransport.systems.interfaces`): the arm
(``robot.arm``) says what it can deliver, the safety filter
(``controller.safety_filter``) is made for the task and those limits, and
the arm adds the object and itself with that filter (in its own loop, or its
system between the arbiter and the arm); the planner plans within the
filter's workspace. The rest is wired here. Systems (``diagram.GetSubsystemByName``): the arm's (``object``,
and ``ur5e`` for the kinematic arm), ``object_sampler`` (SampleAndHold of S
at every Ts), ``human``, ``sensor`` (ForceTorqueSensor), ``mpc``
(MpcPlanner), ``arbiter`` (TrustArbiter), the filter's (``safety_filter``
when it runs after the policy), the random sources ``io_offsets``, ``human_noise``,
``sensor_noise``, ``sensor_dropout``, and with Meshcat ``scene_graph``,
``ur5e_to_pose``, ``meshcat_visualizer`` and ``drawing``.

Exported output ports: ``object_state``, ``human_wrench``, ``robot_wrench`` (the
wrench on the object: the safety filter's output), ``policy_robot_wrench``
(the arbiter's), ``measured_human_wrench``, ``u_star``, ``u_hat_h``,
``arbiter_status``, ``mpc_diagnostics``, ``inferred_obstacle_points``,
``planned_trajectory``, ``human_intent`` (zeros for humans without one),
``safety_status`` (a filter with a status), and the arm's outputs
(``joint_positions``, ``joint_torques``, ``arm_tracking``, ...).

Timing: every controller runs at the ticks t = k Ts but the safety filter,
which acts at its own period (a whole fraction of Ts) on the state there.
The human, sensor, MPC and arm latch their outputs at each tick (zero-order
holds), the arbiter's policy output is computed from held values and so is
held too. The object is stepped with its wrenches held at the fastest
period (the kinematic arm's DiscreteObjectDynamics) or is a body of a
discrete plant (the dynamic arm); docs/architecture.md, *Timing*.
"""

from __future__ import annotations

import math

import numpy as np
from pydrake.common import RandomDistribution
from pydrake.systems.framework import Diagram, DiagramBuilder
from pydrake.systems.primitives import ConstantVectorSource, RandomSource

from cotransport.diagrams.settings import arm_limits, human_task, transport_task
from cotransport.diagrams.variants import require_registered
from cotransport.systems.arbiter import TrustArbiter
from cotransport.systems.humans import INTENT_NAMES
from cotransport.systems.interfaces import ArmPorts
from cotransport.systems.model import SampleAndHold
from cotransport.systems.mpc import MpcPlanner

# The diagram's own exported outputs: (exported name, system, its port).
_EXPORTED = (("object_state", "object", "object_state"), ("human_wrench", "human", "human_wrench"),
             ("policy_robot_wrench", "arbiter", "robot_wrench"), ("measured_human_wrench", "sensor", "measured_wrench"),
             ("u_star", "mpc", "u_star"), ("u_hat_h", "mpc", "u_hat_h"), ("mpc_diagnostics", "mpc", "diagnostics"),
             ("planned_trajectory", "mpc", "planned_trajectory"), ("arbiter_status", "arbiter", "status"),
             ("inferred_obstacle_points", "arbiter", "inferred_obstacle_points"))


def MakeCollaborativeTransportDiagram(scenario, meshcat=None, realtime: bool = False) -> Diagram:
    """Build the diagram of a scenario (see module doc).

    Args:
        scenario: a validated :class:`cotransport.diagrams.scenario.Scenario`.
        meshcat: a ``pydrake.geometry.Meshcat`` to draw in, or None.
        realtime: apply ``controller.mpc.solve_time_budget_s``, a wall-clock
            budget on each MPC update, as a robot must. Off, the planner's
            budget is DAQP's iteration limit alone, so that a run's result
            does not depend on the machine's load.

    Raises:
        VariantError: a variant of the scenario is not of a registered class.
    """
    require_registered(scenario)
    task = transport_task(scenario)
    safety = scenario.controller.safety_filter.make(task, arm_limits(scenario, task))
    builder = DiagramBuilder()
    arm = scenario.robot.arm.add_to(builder, task, safety)
    sampler = builder.AddNamedSystem("object_sampler", SampleAndHold(task.time_step_s, task.start))
    builder.Connect(arm.object_state, sampler.get_input_port())
    for port in arm.held_object_state:
        builder.Connect(sampler.get_output_port(), port)
    mpc = _add_mpc(builder, scenario, task.within(safety.workspace), arm.object_state, realtime)
    arbiter = _add_arbiter(builder, scenario, task, sampler, mpc)
    human = _add_human(builder, scenario, arm.object_state, mpc, meshcat)
    sensed = arm.sensed_human_wrench or human.GetOutputPort("human_wrench")
    sensor = _add_sensor(builder, scenario, sensed, arbiter)
    policy = arbiter.GetOutputPort("robot_wrench")
    builder.Connect(human.GetOutputPort("human_wrench"), arm.human_wrench)
    for port in arm.robot_wrench:
        builder.Connect(policy, port)
    applied = arm.applied_robot_wrench or policy  # no filter: the policy's wrench acts
    systems = {"human": human, "mpc": mpc, "arbiter": arbiter, "sensor": sensor}
    intent = _intent_port(builder, human)
    _export(builder, systems, arm, applied, intent)
    if meshcat is not None:
        _draw(builder, scenario, meshcat, systems, arm, applied, intent)
    diagram = builder.Build()
    diagram.set_name("collaborative_transport")
    return diagram


def _add_mpc(builder, scenario, task, object_state, realtime: bool) -> MpcPlanner:
    """The planner of problem (2), on S at the ticks."""
    c = scenario.controller
    planner = c.planner.make(c.mpc.settings(task))
    mpc = builder.AddNamedSystem("mpc", MpcPlanner(planner, c.p, task.time_step_s,
                                                   c.mpc.solve_time_budget_s if realtime else math.inf))
    builder.Connect(object_state, mpc.GetInputPort("object_state"))
    return mpc


def _add_arbiter(builder, scenario, task, sampler, mpc) -> TrustArbiter:
    """The arbiter on the held S and the planner's outputs, with the random
    offsets of its inferred points (``io_offsets``)."""
    c = scenario.controller
    arbiter = builder.AddNamedSystem("arbiter", TrustArbiter(c.arbiter.settings(c.policy, task)))
    builder.Connect(sampler.get_output_port(), arbiter.GetInputPort("object_state"))
    builder.Connect(mpc.GetOutputPort("u_star_r"), arbiter.GetInputPort("u_star_r"))
    builder.Connect(mpc.GetOutputPort("u_hat_h"), arbiter.GetInputPort("u_hat_h"))
    builder.Connect(arbiter.GetOutputPort("inferred_obstacle_points"), mpc.GetInputPort("inferred_obstacle_points"))
    offsets = builder.AddNamedSystem("io_offsets", RandomSource(
        RandomDistribution.kUniform, arbiter.GetInputPort("random_offsets").size(), task.time_step_s))
    builder.Connect(offsets.get_output_port(), arbiter.GetInputPort("random_offsets"))
    return arbiter


def _add_human(builder, scenario, object_state, mpc, meshcat):
    """The scenario's human model, its declared input ports connected."""
    human = builder.AddNamedSystem("human", scenario.human.model.make(human_task(scenario, meshcat)))
    if human.HasInputPort("object_state"):
        builder.Connect(object_state, human.GetInputPort("object_state"))
    if human.HasInputPort("noise"):
        noise = builder.AddNamedSystem("human_noise", RandomSource(
            RandomDistribution.kGaussian, human.GetInputPort("noise").size(), scenario.controller.time_step))
        builder.Connect(noise.get_output_port(), human.GetInputPort("noise"))
    if human.HasInputPort("u_star"):
        builder.Connect(mpc.GetOutputPort("u_star"), human.GetInputPort("u_star"))
    return human


def _add_sensor(builder, scenario, sensed_wrench, arbiter):
    """The wrist sensor model on ``sensed_wrench`` (the true u^h, or the arm's
    own estimate from its wrist reading), read by the arbiter."""
    Ts = scenario.controller.time_step
    sensor = builder.AddNamedSystem("sensor", scenario.sensor.make(Ts))
    builder.Connect(sensed_wrench, sensor.GetInputPort("true_wrench"))
    noise = builder.AddNamedSystem("sensor_noise", RandomSource(RandomDistribution.kGaussian, 6, Ts))
    dropout = builder.AddNamedSystem("sensor_dropout", RandomSource(RandomDistribution.kUniform, 1, Ts))
    builder.Connect(noise.get_output_port(), sensor.GetInputPort("noise"))
    builder.Connect(dropout.get_output_port(), sensor.GetInputPort("dropout"))
    builder.Connect(sensor.GetOutputPort("measured_wrench"), arbiter.GetInputPort("measured_human_wrench"))
    return sensor


def _intent_port(builder, human):
    """The human's intent output, or zeros for a human without one."""
    if human.HasOutputPort("intent"):
        return human.GetOutputPort("intent")
    return builder.AddNamedSystem("no_intent", ConstantVectorSource(np.zeros(len(INTENT_NAMES)))).get_output_port()


def _export(builder, systems: dict, arm: ArmPorts, applied, intent) -> None:
    for name, system, port in _EXPORTED:
        builder.ExportOutput(arm.object_state if system == "object" else systems[system].GetOutputPort(port), name)
    builder.ExportOutput(applied, "robot_wrench")
    builder.ExportOutput(intent, "human_intent")
    if arm.safety_status is not None:
        builder.ExportOutput(arm.safety_status, "safety_status")
    for name, port in arm.outputs.items():
        builder.ExportOutput(port, name)


def _draw(builder, scenario, meshcat, systems: dict, arm: ArmPorts, applied, intent) -> None:
    """The Meshcat drawing: the scene and its signals, and the arm's geometry."""
    from cotransport.diagrams.drawing import CotransportDrawing
    played = getattr(scenario.human.model, "played_in_page", False)  # a person plays: gauges in the page
    drawing = builder.AddNamedSystem("drawing", CotransportDrawing(meshcat, scenario, scenario.controller.time_step,
                                                                   gauges=played))
    arbiter, mpc = systems["arbiter"], systems["mpc"]
    builder.Connect(arm.object_state, drawing.GetInputPort("object_state"))
    builder.Connect(systems["human"].GetOutputPort("human_wrench"), drawing.GetInputPort("human_wrench"))
    builder.Connect(applied, drawing.GetInputPort("robot_wrench"))
    builder.Connect(intent, drawing.GetInputPort("human_intent"))
    builder.Connect(arbiter.GetOutputPort("status"), drawing.GetInputPort("arbiter_status"))
    builder.Connect(arbiter.GetOutputPort("inferred_obstacle_points"), drawing.GetInputPort("inferred_obstacle_points"))
    builder.Connect(mpc.GetOutputPort("planned_trajectory"), drawing.GetInputPort("planned_trajectory"))
    if arm.joint_positions is not None:
        _draw_arm(builder, scenario, arm.joint_positions, meshcat)


def _draw_arm(builder, scenario, joint_positions, meshcat) -> None:
    """The UR5e's geometry in Meshcat at the given joint positions (a plant of
    its own for the geometry, registered with a SceneGraph)."""
    from pydrake.geometry import MeshcatVisualizer, MeshcatVisualizerParams, Role, SceneGraph
    from pydrake.multibody.plant import MultibodyPlant
    from pydrake.systems.rendering import MultibodyPositionToGeometryPose
    from cotransport.diagrams.settings import ur5e_mount
    from cotransport.systems.arm import add_ur5e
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
