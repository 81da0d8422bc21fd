"""The dynamic arm (``robot.arm: !DynamicArmConfig {}``, shorthand
``dynamic``): the UR5e and the object in a MultibodyPlant under the
admittance controller (:mod:`cotransport.systems.arm.admittance`), one diagram
named ``object`` in the place of the kinematic arm's ObjectDynamics.

Its ports: ``human_wrench`` and ``robot_wrench`` in (u^r, now a command to
the admittance, not a force); ``object_state`` (measured from the plant),
``arm_state`` (q, v), ``joint_positions``, ``joint_torques`` (the plant's
net actuation), ``arm_tracking``, ``human_wrench_estimate`` (from the wrist
reading, what the wrist sensor model reads), ``reference_object_state``,
``arm_actuation`` out. Its systems: ``plant``, ``admittance``,
``object_state``, ``wrist_sensor``, ``human_wrench_on_object``,
``actuation_monitor``, ``joint_positions``.

What it delivers (``limits``): what its joints certify along the way
(:class:`~cotransport.systems.arm.capability.Ur5eCapability`) and its
admittance's loop, which runs the safety filter it is given on its virtual
object (``robot_wrench_applied`` and ``safety_status`` out).
"""


import dataclasses as dc
import typing

import numpy as np
from pydrake.systems.framework import Diagram, DiagramBuilder
from pydrake.systems.primitives import MatrixGain

from cotransport.systems.arm.admittance import ActuationMonitor, AdmittanceSettings, Ur5eAdmittanceController
from cotransport.systems.arm.capability import CertificationSettings, Ur5eCapability, speed_box
from cotransport.systems.arm.plant import (GRAVITY_W, HumanWrenchOnObject, ObjectStateFromPlant, WristForceTorque,
                                           make_arm_plant, weight_shares)
from cotransport.systems.arm.ur5e import initial_joint_positions
from cotransport.systems.interfaces import ArmLimits, ArmPorts, TransportTask

# The diagram's outputs the transport diagram exports.
EXPORTED = ("joint_positions", "joint_torques", "arm_tracking", "human_wrench_estimate", "reference_object_state",
            "arm_actuation")


@dc.dataclass
class DynamicArmConfig:
    """``robot.arm: !DynamicArmConfig {}`` (shorthand ``dynamic``): the UR5e as
    a plant under admittance control (:mod:`cotransport.systems.arm.admittance`),
    the diagram :func:`MakeDynamicArmDiagram` builds."""

    # The joint servo's period, s: 2 ms, a UR e-Series controller's 500 Hz.
    servo_period_s: float = 0.002
    # Joint PD gains of the plant's actuators, N·m/rad and N·m·s/rad: about
    # 4 Hz on the shoulder joints with the 10 kg object at arm's length.
    position_gains: typing.List[float] = dc.field(default_factory=lambda: [4000.0, 4000.0, 4000.0,
                                                                           400.0, 400.0, 400.0])
    damping_gains: typing.List[float] = dc.field(default_factory=lambda: [300.0, 300.0, 300.0, 20.0, 20.0, 20.0])
    # The admittance's period (the estimate, the virtual model, the inverse
    # kinematics and the feed-forward), s: 4 ms, half the servo rate, for the
    # simulation's speed (the joint servo in the plant stays at 2 ms); between
    # its updates the desired joints move on at their desired speed. 0.002
    # runs it at the servo rate, as URScript does (measured: 1.2-1.5x the wall
    # time). At 10 ms the loop was unstable with an estimate a period old; with
    # this one it holds on the nominal runs but not under every safe stop.
    admittance_period_s: float = 0.004
    # With a safety filter, it runs inside the admittance, at its period, on
    # its virtual object, deciding the net wrench on it (the human's clipped
    # estimate plus u^r; docs/safety.md, *The UR5e as it is*). Its net box is
    # (brake_ratio - 1) times the human it certifies, so the robot's command
    # stays within brake_ratio times that human; any ratio above 1 keeps the
    # guarantee, and the lower it is the nearer the certified human comes to
    # the static bound of the joints (at 1.2, 0.79 of it along the shipped
    # routes), the smaller the net acceleration the filter always leaves.
    brake_ratio: float = 1.2
    # The filter's bound on the attitude's rate with this arm, rad/s (for
    # controller.safety_filter.max_angular_speed_rad_per_s): the gyroscopic and
    # kinematic terms of its disturbance bound grow with the square of the
    # rate, and the joints' velocity terms are bounded at it.
    filter_max_angular_speed_rad_per_s: float = 0.3
    # The filter's tilt bound with this arm, rad (for
    # controller.safety_filter.max_tilt_rad): the arm's capability is checked
    # at the routes' attitudes tilted by up to this. A carried box stays
    # level; at 0.2 rad the shipped scenes' pitched corners near the arm's
    # reach leave it no capability.
    filter_max_tilt_rad: float = 0.05
    # The yaw the filter lets the object take with this arm: the start's and
    # the target's yaws and this much beyond them, rad (the arm's capability
    # is checked at both ends of that band).
    filter_yaw_allowance_rad: float = 0.05
    # The filter's speed bound with this arm, m/s (the lower of this and
    # controller.safety_filter.max_speed_m_per_s; each world axis within this
    # over sqrt 3, 0.29 m/s, above the planner's 0.25): the joints' velocity
    # terms are bounded over the speed box it gives (they grow with its square).
    filter_max_speed_m_per_s: float = 0.5
    # A protective stop, as a UR's: when the feed-forward needs more than a
    # joint's rated torque (a push beyond what the arm holds) the arm stops
    # and holds, and the run ends there (end_reason protective_stop). False:
    # the torques are clipped at the ratings and the arm yields.
    protective_stop: bool = True

    name: typing.ClassVar[str] = "dynamic"

    def problems(self):
        if not self.servo_period_s > 0:
            yield "servo_period_s", f"must be > 0, got {self.servo_period_s}"
        for field in ("position_gains", "damping_gains"):
            values = getattr(self, field)
            if len(values) != 6 or any(not v >= 0 for v in values):
                yield field, f"must be 6 values >= 0, got {values}"
        if not self.brake_ratio > 1.0:
            yield "brake_ratio", f"must be > 1 (the robot must out-brake the human), got {self.brake_ratio}"
        for field in ("filter_max_angular_speed_rad_per_s", "filter_max_tilt_rad", "filter_yaw_allowance_rad",
                      "filter_max_speed_m_per_s"):
            if not getattr(self, field) > 0:
                yield field, f"must be > 0, got {getattr(self, field)}"
        if not self.admittance_period_s >= self.servo_period_s:
            yield "admittance_period_s", f"must be >= servo_period_s ({self.servo_period_s}), got {self.admittance_period_s}"

    def driven(self, params):
        """What the robot's wrench moves: the object (its admittance's virtual model is the object's own)."""
        return params

    def limits(self, task: TransportTask, capabilities) -> ArmLimits:
        """What its joints certify (through ``capabilities``, a
        ``CapabilityCache``), and its admittance's loop with its rate and tilt
        bounds for the filter there."""
        speeds = speed_box(self.filter_max_speed_m_per_s, self.filter_max_angular_speed_rad_per_s)
        joints = Ur5eCapability(task, CertificationSettings(self.brake_ratio, self.filter_max_tilt_rad,
                                                            self.filter_yaw_allowance_rad, tuple(speeds)), capabilities)
        return ArmLimits(joints=joints, loop_period_s=self.admittance_period_s,
                         max_angular_speed_rad_per_s=self.filter_max_angular_speed_rad_per_s,
                         max_tilt_rad=self.filter_max_tilt_rad, max_speed_m_per_s=self.filter_max_speed_m_per_s,
                         net_wrench=True)

    def add_to(self, builder, task: TransportTask, safety) -> ArmPorts:
        """The arm with the filter ``safety``: its step in the admittance's
        loop, or (a filter that runs only as a system) its system before the
        admittance's ``robot_wrench`` input."""
        arm = builder.AddNamedSystem("object", MakeDynamicArmDiagram(self, task, safety.step))
        ports = ArmPorts(object_state=arm.GetOutputPort("object_state"), human_wrench=arm.GetInputPort("human_wrench"),
                         robot_wrench=(arm.GetInputPort("robot_wrench"),),
                         sensed_human_wrench=arm.GetOutputPort("human_wrench_estimate"),
                         joint_state=arm.GetOutputPort("arm_state"),
                         joint_positions=arm.GetOutputPort("joint_positions"),
                         outputs={name: arm.GetOutputPort(name) for name in EXPORTED})
        if safety.step is not None:
            return dc.replace(ports, applied_robot_wrench=arm.GetOutputPort("robot_wrench_applied"),
                              safety_status=arm.GetOutputPort("safety_status"))
        placed = safety.add_to(builder, ports.object_state, ports.robot_wrench)
        return dc.replace(ports, robot_wrench=placed.nominal_robot_wrench, applied_robot_wrench=placed.robot_wrench,
                          safety_status=placed.status)


def MakeDynamicArmDiagram(config: DynamicArmConfig, task: TransportTask, safety=None) -> Diagram:
    """The plant, its admittance controller and sensors, wired (see module
    doc); ``safety``, the filter's step (``FilterStep``) the admittance runs
    on its virtual object, or None."""
    builder = DiagramBuilder()
    plant, arm, body = make_arm_plant(task.mount, task.params, config.servo_period_s,
                                      (config.position_gains, config.damping_gains))
    builder.AddNamedSystem("plant", plant)
    q0 = initial_joint_positions(task.mount, task.start)
    plant.SetDefaultPositions(arm, q0)
    robot_share, human_share = weight_shares(task.mount.grasp_offset_O, task.human_grasp_O)
    settings = AdmittanceSettings(mount=task.mount, params=task.params, object_mass=task.params.mass,
                                  object_inertia=np.asarray(task.params.inertia_diagonal, float),
                                  robot_weight_share=robot_share, human_grasp_O=np.asarray(task.human_grasp_O, float),
                                  period_s=config.admittance_period_s, safety=safety,
                                  protective_stop=config.protective_stop)
    controller = builder.AddNamedSystem("admittance", Ur5eAdmittanceController(settings, task.start, q0))
    state = builder.AddNamedSystem("object_state", ObjectStateFromPlant(plant, task.time_step_s, task.start))
    wrist = builder.AddNamedSystem("wrist_sensor", WristForceTorque(plant))
    human = builder.AddNamedSystem("human_wrench_on_object", HumanWrenchOnObject(
        body.index(), task.human_grasp_O, -human_share * task.params.mass * GRAVITY_W[2]))
    builder.Connect(plant.get_state_output_port(), state.GetInputPort("plant_state"))
    builder.Connect(plant.get_state_output_port(), wrist.GetInputPort("plant_state"))
    builder.Connect(plant.get_reaction_forces_output_port(), wrist.GetInputPort("reaction_forces"))
    builder.Connect(plant.get_state_output_port(arm), controller.GetInputPort("arm_state"))
    builder.Connect(plant.get_generalized_acceleration_output_port(arm), controller.GetInputPort("arm_acceleration"))
    builder.Connect(wrist.GetOutputPort("wrist_wrench"), controller.GetInputPort("wrist_wrench"))
    builder.Connect(controller.GetOutputPort("desired_state"), plant.get_desired_state_input_port(arm))
    builder.Connect(controller.GetOutputPort("feedforward_torque"), plant.get_actuation_input_port(arm))
    builder.Connect(plant.get_body_poses_output_port(), human.GetInputPort("body_poses"))
    builder.Connect(human.GetOutputPort("spatial_forces"), plant.get_applied_spatial_force_input_port())
    builder.ExportInput(human.GetInputPort("human_wrench"), "human_wrench")
    builder.ExportInput(controller.GetInputPort("robot_wrench"), "robot_wrench")
    builder.ExportOutput(state.GetOutputPort("object_state"), "object_state")
    _export_arm_outputs(builder, config, plant, arm, controller)
    if safety is not None:
        builder.ExportOutput(controller.GetOutputPort("safety_status"), "safety_status")
        builder.ExportOutput(controller.GetOutputPort("robot_wrench_applied"), "robot_wrench_applied")
    diagram = builder.Build()
    diagram.set_name("object")
    return diagram


def _export_arm_outputs(builder, config: DynamicArmConfig, plant, arm, controller) -> None:
    """The arm's state, torques, actuation peaks, tracking and estimates, exported."""
    builder.ExportOutput(plant.get_state_output_port(arm), "arm_state")
    builder.ExportOutput(plant.get_net_actuation_output_port(arm), "joint_torques")
    monitor = builder.AddNamedSystem("actuation_monitor", ActuationMonitor(config.servo_period_s))
    builder.Connect(plant.get_net_actuation_output_port(arm), monitor.get_input_port())
    builder.ExportOutput(monitor.get_output_port(), "arm_actuation")
    builder.ExportOutput(controller.GetOutputPort("tracking"), "arm_tracking")
    builder.ExportOutput(controller.GetOutputPort("human_wrench_estimate"), "human_wrench_estimate")
    builder.ExportOutput(controller.GetOutputPort("reference_object_state"), "reference_object_state")
    positions = builder.AddNamedSystem("joint_positions", MatrixGain(np.hstack([np.eye(6), np.zeros((6, 6))])))
    builder.Connect(plant.get_state_output_port(arm), positions.get_input_port())
    builder.ExportOutput(positions.get_output_port(), "joint_positions")
