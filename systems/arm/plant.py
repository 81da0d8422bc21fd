"""The UR5e and the object in a discrete ``MultibodyPlant``, and what the
plant measures: the plant side of ``robot.arm: !DynamicArmConfig {}``
(:mod:`cotransport.systems.arm.admittance` holds the controller and re-exports
these names).

* :func:`make_arm_plant`: the UR5e of ``airo-models`` with the object (its
  mass and box inertia) welded at the grasp ``X_OG``. Its six joint
  actuators are PD-controlled by the plant (SAP's implicit PD at the servo
  period, as a UR's joint servo at 500 Hz), with the rated effort limits
  150/150/150/28/28/28 N·m (``JointActuator.effort_limit``), which the plant
  enforces on the total actuation (PD plus feed-forward).
* :class:`HumanWrenchOnObject`: the human's wrench u^h (force in W, torque in
  O, about the centre of mass) as an ``ExternallyAppliedSpatialForce`` at the
  human's grasp point (the torque moved there), plus the human's share of the
  object's weight (see *Weight*).
* :class:`ObjectStateFromPlant`: S (12) of the object body, measured from the
  plant, for every controller and the human (yaw kept continuous).
* :class:`WristForceTorque`: the wrist sensor's reading, the wrench the
  object exerts on the flange, from the plant's reaction forces at the weld:
  (torque, force) at the flange origin, in W.

*Weight.* The paper's model carries no weight (both partners hold it:
``simulation.gravity`` [0, 0, 0]). Here the weight is physical; the human
holds the share the lever rule gives its grasp (|r_r| / (|r_r| + |r_h|) of
m g, applied at r_h: with the default grasps at ±0.3 m, half), which leaves
the robot a pure force at its grasp in a static hold. The controller knows
that split as a real robot's payload setting would after a tare with both
holding the object (``zero_ftsensor``), and subtracts it.
"""

import numpy as np
from pydrake.common.value import Value
from pydrake.math import RigidTransform, RollPitchYaw
from pydrake.multibody.math import SpatialForce
from pydrake.multibody.plant import (DiscreteContactApproximation, ExternallyAppliedSpatialForce,
                                     MultibodyPlant)
from pydrake.multibody.tree import PdControllerGains, SpatialInertia, UnitInertia
from pydrake.systems.framework import LeafSystem

from cotransport.systems.arm.ur5e import GRASP_FRAME, Ur5eMount, add_ur5e
from cotransport.systems.model import RigidBodyParameters, cross3


GRAVITY_W = np.array([0.0, 0.0, -9.81])
OBJECT_BODY = "object"


def weight_shares(grasp_robot_O, grasp_human_O) -> tuple[float, float]:
    """(robot's, human's) fraction of the object's weight by the lever rule
    along the line between the two grasps (see module doc)."""
    r_r, r_h = np.linalg.norm(grasp_robot_O), np.linalg.norm(grasp_human_O)
    human = r_r / (r_r + r_h) if r_r + r_h > 0 else 0.5
    return 1.0 - human, human


def object_spatial_inertia(params: RigidBodyParameters) -> SpatialInertia:
    J = np.asarray(params.inertia_diagonal, float)
    return SpatialInertia(params.mass, np.zeros(3), UnitInertia(*(J / params.mass)))


def make_arm_plant(mount: Ur5eMount, params: RigidBodyParameters, time_step: float, gains: tuple | None = None):
    """The plant (see module doc) at ``time_step``, the servo period (0: a
    continuous model for the controller's computations, its actuators without
    gains); ``gains`` (6 position gains N·m/rad, 6 damping gains N·m·s/rad)
    for the joint actuators' PD. Returns (plant, UR5e instance, object body)."""
    discrete = time_step > 0
    plant = MultibodyPlant(time_step)
    if discrete:
        plant.set_discrete_contact_approximation(DiscreteContactApproximation.kSap)
    plant.mutable_gravity_field().set_gravity_vector(GRAVITY_W)
    arm = add_ur5e(plant, mount.X_W_base)
    instance = plant.AddModelInstance("carried_object")
    body = plant.AddRigidBody(OBJECT_BODY, instance, object_spatial_inertia(params))
    plant.WeldFrames(plant.GetFrameByName(GRASP_FRAME, arm), body.body_frame(), mount.X_OG.inverse())
    if discrete:
        actuators = [plant.get_mutable_joint_actuator(i) for i in plant.GetJointActuatorIndices()]
        actuators = [a for a in actuators if a.model_instance() == arm]
        assert len(actuators) == 6, "the UR5e has six actuated joints"
        for actuator, kp, kd in zip(actuators, *gains):
            actuator.set_controller_gains(PdControllerGains(p=kp, d=kd))
    plant.Finalize()
    return plant, arm, body


def state_from_pose_and_velocity(X_WO: RigidTransform, w_W, v_W, yaw_near: float | None = None) -> np.ndarray:
    """S (12) of a body: position, Z-Y-X angles (yaw the branch nearest
    ``yaw_near``), velocity and angular velocity in the body frame."""
    R = X_WO.rotation()
    rpy = RollPitchYaw(R).vector()
    if yaw_near is not None:
        rpy[2] += 2 * np.pi * np.round((yaw_near - rpy[2]) / (2 * np.pi))
    R_T = R.inverse().matrix()
    return np.concatenate([X_WO.translation(), rpy, R_T @ np.asarray(v_W), R_T @ np.asarray(w_W)])


class ObjectStateFromPlant(LeafSystem):
    """The object's S measured from the plant.

    Input ports:
        plant_state: the plant's full state (q, v).
    Output ports:
        object_state (12): as ObjectDynamics' (position W m, Z-Y-X rad,
            v and w in O). Yaw continuous: the branch nearest the yaw at
            the last update (every ``period_s``, discrete state), so a turn
            past ±180 deg does not jump by 2 pi.
    """

    def __init__(self, plant: MultibodyPlant, period_s: float, S0):
        super().__init__()
        self._plant = plant
        self._plant_context = plant.CreateDefaultContext()
        self._body = plant.GetBodyByName(OBJECT_BODY)
        self._state_port = self.DeclareVectorInputPort("plant_state", plant.num_multibody_states())
        self._yaw_index = self.DeclareDiscreteState([float(S0[5])])
        self.DeclarePeriodicDiscreteUpdateEvent(period_s, 0.0, self._track_yaw)
        self.DeclareVectorOutputPort("object_state", 12, self._calc_state,
                                     prerequisites_of_calc={self._state_port.ticket(),
                                                            self.discrete_state_ticket(self._yaw_index)})

    def _measure(self, context) -> np.ndarray:
        self._plant.SetPositionsAndVelocities(self._plant_context, self._state_port.Eval(context))
        X = self._body.EvalPoseInWorld(self._plant_context)
        V = self._body.EvalSpatialVelocityInWorld(self._plant_context)
        return state_from_pose_and_velocity(X, V.rotational(), V.translational(),
                                            context.get_discrete_state(self._yaw_index).GetAtIndex(0))

    def _calc_state(self, context, output):
        output.SetFromVector(self._measure(context))

    def _track_yaw(self, context, discrete_state):
        discrete_state.set_value(self._yaw_index, [self._measure(context)[5]])


class HumanWrenchOnObject(LeafSystem):
    """The human's wrench and weight share on the object, for the plant.

    Input ports:
        human_wrench (6): u^h, force in W (N), torque in O about the CoM (N·m).
        body_poses: the plant's body poses (for O's orientation).
    Output ports:
        spatial_forces: a list of one ExternallyAppliedSpatialForce on the
            object body at the human's grasp point: u^h's force plus the
            human's share of the weight, and u^h's torque in W moved there.
    """

    def __init__(self, body_index, human_grasp_O, weight_N: float):
        super().__init__()
        self._body_index = body_index
        self._grasp_O = np.asarray(human_grasp_O, float)
        self._support_W = np.array([0.0, 0.0, weight_N])
        self._wrench_port = self.DeclareVectorInputPort("human_wrench", 6)
        self._poses_port = self.DeclareAbstractInputPort("body_poses", Value([RigidTransform()]))
        self.DeclareAbstractOutputPort("spatial_forces", lambda: Value([ExternallyAppliedSpatialForce()]),
                                       self._calc, prerequisites_of_calc={self.all_input_ports_ticket()})

    def _calc(self, context, output):
        u = np.where(np.isfinite(self._wrench_port.Eval(context)), self._wrench_port.Eval(context), 0.0)
        R_WO = self._poses_port.Eval(context)[int(self._body_index)].rotation().matrix()
        force_W = u[0:3] + self._support_W
        r_W = R_WO @ self._grasp_O
        # The same wrench at the grasp point: tau_grasp = tau_com - r x F (for u^h's force only;
        # the support force is applied at the grasp by definition).
        torque_W = R_WO @ u[3:6] - cross3(r_W, u[0:3])
        applied = ExternallyAppliedSpatialForce()
        applied.body_index = self._body_index
        applied.p_BoBq_B = self._grasp_O
        applied.F_Bq_W = SpatialForce(torque_W, force_W)
        output.set_value([applied])


class WristForceTorque(LeafSystem):
    """The UR5e's wrist reading from the plant: the wrench the object exerts on
    the flange, (torque, force) about the flange origin, in W (as ur_rtde's
    ``getActualTCPForce`` gives the TCP wrench in the base frame).

    Input ports:
        reaction_forces: the plant's reaction forces (one SpatialForce per
            joint: on the child body at the joint's child frame, in that frame).
        plant_state: the plant's state (for the frames' poses).
    Output ports:
        wrist_wrench (6): [torque N·m, force N] at the flange, W.
    """

    def __init__(self, plant: MultibodyPlant):
        super().__init__()
        self._plant = plant
        self._plant_context = plant.CreateDefaultContext()
        body = plant.GetBodyByName(OBJECT_BODY)
        (self._weld,) = [plant.get_joint(j) for j in plant.GetJointIndices() if plant.get_joint(j).child_body()
                         is body]
        self._flange = plant.GetFrameByName(GRASP_FRAME)
        self._reaction_port = self.DeclareAbstractInputPort("reaction_forces", Value([SpatialForce()]))
        self._state_port = self.DeclareVectorInputPort("plant_state", plant.num_multibody_states())
        self.DeclareVectorOutputPort("wrist_wrench", 6, self._calc,
                                     prerequisites_of_calc={self.all_input_ports_ticket()})

    def _calc(self, context, output):
        self._plant.SetPositionsAndVelocities(self._plant_context, self._state_port.Eval(context))
        F_C_Jc = self._reaction_port.Eval(context)[int(self._weld.index())]  # on the object, at Jc, in Jc
        X_WJc = self._weld.frame_on_child().CalcPoseInWorld(self._plant_context)
        F_W = F_C_Jc.Rotate(X_WJc.rotation())
        p_JcG_W = self._flange.CalcPoseInWorld(self._plant_context).translation() - X_WJc.translation()
        on_object_at_flange = F_W.Shift(p_JcG_W)
        output.SetFromVector(-on_object_at_flange.get_coeffs())
