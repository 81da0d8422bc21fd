"""The robot's arm: the UR5e holding the object (``robot.arm``), and the
wrist force/torque sensor the robot reads the human through.

Two variants: :class:`KinematicArmConfig` (``kinematic``, the default: the
robot's wrench acts on the object directly, the paper's idealisation, and
:class:`~cotransport.systems.arm.ur5e.Ur5eArm` follows it by inverse
kinematics, ``kinematic.py``) and :class:`DynamicArmConfig` (``dynamic``:
the UR5e and the object in a MultibodyPlant under the admittance controller,
``dynamic.py`` wiring ``plant.py`` and ``admittance.py``). What the UR5e's
joints can brake at a posture: ``capability.py``. The sensor model
(:class:`SensorConfig`, :class:`ForceTorqueSensor`, ``force_sensor.py``)
lives here because it is the arm's wrist sensor: the dynamic arm's plant
computes the reading from its reaction forces, and the model adds the
sensor's delay, bias, noise and faults to whichever wrench the arm senses.
"""

from cotransport.systems.arm.admittance import ArmActuation
from cotransport.systems.arm.capability import JOINT_NAMES, TORQUE_RESERVE, CapabilityCache
from cotransport.systems.arm.dynamic import DynamicArmConfig
from cotransport.systems.arm.force_sensor import ForceTorqueSensor, SensorConfig, SensorFaultConfig
from cotransport.systems.arm.kinematic import KinematicArmConfig
from cotransport.systems.arm.ur5e import (PROTECTIVE_STOP, SPEED_LIMIT_RAD_PER_S, TORQUE_LIMITS_NM, TRACKING_STATUS,
                                          ArmTracking,
                                          JointPositions, JointTorques, Ur5eMount, add_ur5e, check_reachable,
                                          object_pose)

__all__ = ["JOINT_NAMES", "PROTECTIVE_STOP", "SPEED_LIMIT_RAD_PER_S", "TORQUE_LIMITS_NM", "TORQUE_RESERVE", "TRACKING_STATUS",
           "ArmActuation", "ArmTracking", "CapabilityCache", "DynamicArmConfig", "ForceTorqueSensor", "JointPositions",
           "JointTorques", "KinematicArmConfig", "SensorConfig", "SensorFaultConfig", "Ur5eMount", "add_ur5e",
           "check_reachable", "object_pose"]
