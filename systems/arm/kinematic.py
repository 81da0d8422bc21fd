"""The kinematic arm (``robot.arm: !KinematicArmConfig {}``, the default):
the object as a free rigid body on which the robot's wrench acts directly
(the paper's idealisation), and the UR5e following it by inverse kinematics
(:class:`~cotransport.systems.arm.ur5e.Ur5eArm`), reporting the joint torques the
wrench would need. Systems: ``object`` (ObjectDynamics) and, unless
``robot.simulate_arm`` is false, ``ur5e`` (Ur5eArm, on S held at the ticks).
"""


import dataclasses as dc
import typing

import numpy as np

from cotransport.systems.arm.ur5e import (SPEED_LIMIT_RAD_PER_S, STATUS_NAMES, TORQUE_LIMITS_NM, Ur5eArm,
                                          initial_joint_positions, make_standalone_plant)
from cotransport.systems.interfaces import ArmPorts, LoggedOutput, TransportTask, finite_or_none, intervals
from cotransport.systems.model import ObjectDynamics


TRACKING_COLUMNS = ("position_error_m", "angle_error_rad", "min_singular_value", "status")
JOINT_COLUMNS = (LoggedOutput("joint_positions", "q", tuple(str(i) for i in range(1, 7))),
                 LoggedOutput("joint_torques", "tau", tuple(str(i) for i in range(1, 7))),
                 LoggedOutput("arm_tracking", "arm_", TRACKING_COLUMNS))


@dc.dataclass
class KinematicArmConfig:
    """``robot.arm: !KinematicArmConfig {}`` (the default; shorthand
    ``kinematic``): the paper's idealised arm. The robot's wrench acts on the
    object (:class:`~cotransport.systems.model.object_dynamics.ObjectDynamics`,
    named ``object``) directly, and :class:`Ur5eArm` (``ur5e``, unless
    ``robot.simulate_arm`` is false) follows it by inverse kinematics and
    reports the torques it would need. For the arm as a plant see
    :class:`cotransport.systems.arm.dynamic.DynamicArmConfig`."""

    name: typing.ClassVar[str] = "kinematic"

    def problems(self):
        return iter(())

    def add_to(self, builder, task: TransportTask, safety_filter=None) -> ArmPorts:
        obj = builder.AddNamedSystem("object", ObjectDynamics(task.params, task.start))
        ports = ArmPorts(object_state=obj.GetOutputPort("object_state"), human_wrench=obj.GetInputPort("human_wrench"),
                         robot_wrench=(obj.GetInputPort("robot_wrench"),))
        if not task.simulate_arm:
            return ports
        q0 = initial_joint_positions(task.mount, task.start)
        arm = builder.AddNamedSystem("ur5e", Ur5eArm(make_standalone_plant(task.mount), task.mount, task.time_step, q0))
        return dc.replace(ports, robot_wrench=ports.robot_wrench + (arm.GetInputPort("robot_wrench"),),
                          held_object_state=(arm.GetInputPort("object_state"),),
                          joint_positions=arm.GetOutputPort("joint_positions"),
                          outputs={"joint_positions": arm.GetOutputPort("joint_positions"),
                                   "joint_torques": arm.GetOutputPort("joint_torques"),
                                   "arm_tracking": arm.GetOutputPort("tracking")})

    def logged_outputs(self, task: TransportTask) -> tuple:
        return JOINT_COLUMNS if task.simulate_arm else ()

    def summary(self, log: dict, task: TransportTask) -> dict | None:
        if not task.simulate_arm:
            return None
        tau = np.column_stack([log[f"tau{i}"] for i in range(1, 7)])
        # The torques it would need, at the ticks.
        return arm_summary(log, task.time_step, "kinematic", np.nanmax(np.abs(tau), axis=0) / TORQUE_LIMITS_NM)


def arm_summary(log: dict, time_step: float, model: str, peak_torque_fraction) -> dict:
    """The summary's ``arm`` entry from the JOINT_COLUMNS: the peak torque and
    joint speed per joint as fractions of the rated limits, the largest
    tracking error, and every interval in which the arm could not follow."""
    q = np.column_stack([log[f"q{i}"] for i in range(1, 7)])
    speed = np.abs(np.diff(q, axis=0)) / time_step if len(q) > 1 else np.zeros((1, 6))
    status = np.nan_to_num(log["arm_status"]).astype(int)
    cannot = []
    for code in (1, 2, 3, 4):
        for interval in intervals(log["time"], status == code, time_step):
            cannot.append({"start_s": interval[0], "end_s": interval[1], "reason": STATUS_NAMES[code]})
    return {
        "model": model,
        "peak_torque_fraction": [finite_or_none(v) for v in peak_torque_fraction],
        "peak_speed_fraction": [finite_or_none(v) for v in np.nanmax(speed, axis=0) / SPEED_LIMIT_RAD_PER_S],
        "max_position_error_m": finite_or_none(np.nanmax(log["arm_position_error_m"])),
        "cannot_follow": sorted(cannot, key=lambda c: c["start_s"]),
    }
