"""The kinematic arm (``robot.arm: !KinematicArmConfig {}``, the default):
the object as a free rigid body on which the robot's wrench acts directly
(the paper's idealisation), and the UR5e following it by inverse kinematics
(:class:`~cotransport.systems.arm.ur5e.Ur5eArm`), reporting the joint torques the
wrench would need. Systems: ``object`` (DiscreteObjectDynamics, stepped at
the fastest controller's period) and, unless ``robot.simulate_arm`` is
false, ``ur5e`` (Ur5eArm, on S held at the ticks). The safety filter it is
given decides in the object's step (its ``FilterStep``, on the state at
each tick), or, a filter without a step at the object's period, as its own
system after the policy, before both.
"""


import dataclasses as dc
import typing

from cotransport.systems.arm.ur5e import Ur5eArm, initial_joint_positions, make_standalone_plant
from cotransport.systems.interfaces import ArmLimits, ArmPorts, FilterPorts, TransportTask
from cotransport.systems.model import DiscreteObjectDynamics, object_model


@dc.dataclass
class KinematicArmConfig:
    """``robot.arm: !KinematicArmConfig {}`` (the default; shorthand
    ``kinematic``): the paper's idealised arm. The robot's wrench acts on the
    object (:class:`~cotransport.systems.model.object_dynamics.ObjectDynamics`,
    named ``object``) directly, and :class:`Ur5eArm` (``ur5e``, unless
    ``robot.simulate_arm`` is false) follows it by inverse kinematics and
    reports the torques it would need. The object is
    :class:`~cotransport.systems.model.DiscreteObjectDynamics`, equation (1)
    stepped with the wrenches held. For the arm as a plant see
    :class:`cotransport.systems.arm.dynamic.DynamicArmConfig`."""

    name: typing.ClassVar[str] = "kinematic"

    def problems(self):
        return iter(())

    def limits(self, task: TransportTask, capabilities) -> ArmLimits:
        """U^r wherever the object goes, and no loop of its own."""
        return ArmLimits()

    def add_to(self, builder, task: TransportTask, safety) -> ArmPorts:
        """The object and the arm, the filter ``safety`` between the policy
        and both: its step in the object's where it decides at the object's
        period, else its system."""
        step = safety.step
        inside = step is not None and abs(step.period_s - task.step_period_s) <= 1e-12 * task.step_period_s
        obj = builder.AddNamedSystem("object", DiscreteObjectDynamics(
            object_model(task.params), task.step_period_s, task.start, decision=step if inside else None,
            max_step_s=task.max_step_s))
        arm, outputs = None, {}
        if task.simulate_arm:
            q0 = initial_joint_positions(task.mount, task.start)
            arm = builder.AddNamedSystem("ur5e", Ur5eArm(make_standalone_plant(task.mount), task.mount,
                                                         task.time_step_s, q0))
            outputs = {"joint_positions": arm.GetOutputPort("joint_positions"),
                       "joint_torques": arm.GetOutputPort("joint_torques"),
                       "arm_tracking": arm.GetOutputPort("tracking")}
        if inside:
            placed = FilterPorts(nominal_robot_wrench=(obj.GetInputPort("robot_wrench"),),
                                 robot_wrench=obj.GetOutputPort("applied_robot_wrench"),
                                 status=obj.GetOutputPort("status"))
            if arm is not None:
                builder.Connect(placed.robot_wrench, arm.GetInputPort("robot_wrench"))
        else:
            acted_on = (obj.GetInputPort("robot_wrench"),) + (() if arm is None else (arm.GetInputPort("robot_wrench"),))
            placed = safety.add_to(builder, obj.GetOutputPort("object_state"), acted_on)
        return ArmPorts(object_state=obj.GetOutputPort("object_state"), human_wrench=obj.GetInputPort("human_wrench"),
                        robot_wrench=placed.nominal_robot_wrench, applied_robot_wrench=placed.robot_wrench,
                        safety_status=placed.status,
                        held_object_state=(arm.GetInputPort("object_state"),) if arm is not None else (),
                        joint_positions=outputs.get("joint_positions"), outputs=outputs)
