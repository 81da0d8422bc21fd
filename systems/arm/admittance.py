"""The UR5e as a plant: the systems of ``robot.arm: !DynamicArmConfig {}``
(:mod:`cotransport.systems.arm.dynamic` wires them).

Where the kinematic arm (:mod:`cotransport.systems.arm.ur5e`) lets the robot's
wrench act on the object directly, here the object is a rigid body welded to
the UR5e's flange in a discrete ``MultibodyPlant`` (SAP, Earth's gravity on
the arm and the object), and the robot acts only through its joints, as a
real UR5e under an admittance controller does. The plant, the human's wrench
on it (and its share of the weight), the measured state and the wrist reading
are in :mod:`cotransport.systems.arm.plant`; this module holds the
controller:

* :class:`Ur5eAdmittanceController`, every admittance period (4 ms; the
  joint servo in the plant runs at 2 ms): the human wrench estimated from the
  wrist reading with payload compensation (the object's known mass and
  inertia, its acceleration from the joints' at the reading's step, the
  robot's share of its weight); an admittance whose virtual model is the
  project's ``ObjectDynamics`` (the model the MPC plans with) driven by that
  estimate plus u^r, kept within 2 cm / 3 deg of the real object
  (anti-windup); dead-beat damped least-squares inverse kinematics of the
  virtual grasp to the joints' desired state (joint speeds clipped to 180
  deg/s, positions to the URDF's limits), which moves on linearly between
  updates; and the feed-forward torque: the inverse dynamics of arm and
  object at the desired acceleration with gravity, less the torques of the
  human's weight share and of the estimated human wrench (computed torque:
  the servo need not deflect to resist the human).
* :class:`ActuationMonitor`: the peak |torque| per joint over every servo
  step, as a fraction of the rated limit, and the time at a limit.

The seam to hardware is the controller's ports: it reads ``arm_state``
(q, v), ``arm_acceleration`` and ``wrist_wrench`` and writes
``desired_state`` and ``feedforward_torque``, which a ur_rtde driver at 500 Hz
serves as ``getActualQ``/``getActualQd`` (the acceleration by differencing
them, or an IMU), ``getActualTCPForce`` and ``servoJ`` (or ``directTorque``
with the servo's PD in the driver); see ``docs/architecture.md``.
"""

import dataclasses as dc

import numpy as np
from pydrake.common.containers import namedview
from pydrake.math import RigidTransform, RollPitchYaw
from pydrake.multibody.math import SpatialForce
from pydrake.multibody.tree import JacobianWrtVariable, MultibodyForces
from pydrake.systems.framework import LeafSystem

from cotransport.systems.arm.plant import GRAVITY_W, make_arm_plant, state_from_pose_and_velocity
from cotransport.systems.arm.ur5e import (GRASP_FRAME, PROTECTIVE_STOP, SPEED_LIMIT_RAD_PER_S, TORQUE_LIMITS_NM,
                                          TRACKING_NAMES, Ur5eMount)
from cotransport.systems.model import RigidBodyParameters, cross3, discrete_step, rk4_with_jacobians


# tracking (4, ``ArmTracking``): what the controller reports each admittance period.
STATUS_FOLLOWING, STATUS_SATURATED = 0, 4
# actuation (7): ActuationMonitor's output.
ArmActuation = namedview("ArmActuation", tuple(f"peak_torque_fraction{i}" for i in range(1, 7))
                         + ("torque_saturated_s",))

# The admittance's reference is kept within this of the real object (its
# anti-windup): beyond the 5 mm tracking the servo keeps when not saturated.
REFERENCE_REACH_M = 0.02
REFERENCE_REACH_RAD = np.radians(3.0)

# Below this smallest singular value of the flange Jacobian the inverse
# kinematics' damping rises to _SINGULAR_DAMPING² at the singularity.
_SINGULAR_BAND = 0.05
_SINGULAR_DAMPING = 0.05


@dc.dataclass
class AdmittanceSettings:
    """What :class:`Ur5eAdmittanceController` needs (see module doc)."""

    mount: Ur5eMount
    params: RigidBodyParameters  # the virtual model: the project's ObjectDynamics (the MPC's model)
    object_mass: float  # the real object, kg (the payload setting)
    object_inertia: np.ndarray  # (3,) its principal moments in O, kg·m²
    robot_weight_share: float  # of the object's weight, carried by the robot
    human_grasp_O: np.ndarray  # (3,) where the human holds the object (its share of the weight acts there), m
    period_s: float  # the admittance's
    # The safety filter's step (``FilterStep``, made for the admittance's
    # period), decided on the virtual object at every update, or None. Its
    # U^h also bounds the estimate the virtual object is driven by: beyond the
    # human the arm can certify, the admittance does not yield.
    safety: object = None
    # Stop and hold (a UR's protective stop) when the feed-forward needs more
    # than a joint's rated torque; False: clip it and go on.
    protective_stop: bool = True


class Ur5eAdmittanceController(LeafSystem):
    """The robot's controller as on a real UR5e (see module doc), every servo period.

    Input ports:
        arm_state (12): the UR5e's q (rad) and v (rad/s).
        arm_acceleration (6): its joint accelerations, rad/s² (from the
            encoders; here the plant's, at the wrist reading's step).
        wrist_wrench (6): the wrist reading, [torque, force] at the flange, W.
        robot_wrench (6): u^r, force in W (N), torque in O about the CoM (N·m).
    Output ports:
        desired_state (12): the joints' q, v the plant's PD servo tracks.
        feedforward_torque (6): N·m, the inverse dynamics of arm and object at
            the desired acceleration (gravity, payload), less the torques of
            the human's weight share and of its estimated wrench, clipped to
            the rated limits (the plant clips the total again).
        human_wrench_estimate (6): u^h estimated from the wrist reading:
            force W, torque O about the CoM (what the F/T sensor model reads).
        robot_wrench_applied (6): u^r after the safety filter (with ``safety``).
        safety_status (8): the filter's ``SafetyStatus`` (with ``safety``).
        reference_object_state (12): the admittance's virtual object S.
        tracking (4): [position error m, angle error rad between the object
            and its reference, min singular value of J, status (0 following,
            4 the feed-forward torque saturated)].
    State (discrete): the virtual object's S, the desired joints (q, v) and
    when they were set, the feed-forward torque, the estimate, the tracking.
    """

    def __init__(self, settings: AdmittanceSettings, S0, q0):
        super().__init__()
        self._settings = s = settings
        self._model, self._arm, self._body = make_arm_plant(s.mount, s.params, time_step=0.0)
        # Two workspaces (no state between calls): the measured joints, the desired ones.
        self._measured = self._model.CreateDefaultContext()
        self._desired = self._model.CreateDefaultContext()
        self._gravity_forces = MultibodyForces(self._model)
        self._flange = self._model.GetFrameByName(GRASP_FRAME)
        self._X_OG = s.mount.X_OG
        self._q_lower = self._model.GetPositionLowerLimits()
        self._q_upper = self._model.GetPositionUpperLimits()
        self._inertia = np.asarray(s.params.inertia_diagonal, float)
        self._gravity = np.asarray(s.params.gravity_W, float)
        self._damping = np.array([s.params.damping_N_s_per_m, s.params.rotational_damping_N_m_s_per_rad])
        self._arm_port = self.DeclareVectorInputPort("arm_state", 12)
        self._wrist_port = self.DeclareVectorInputPort("wrist_wrench", 6)
        self._robot_port = self.DeclareVectorInputPort("robot_wrench", 6)
        self._acceleration_port = self.DeclareVectorInputPort("arm_acceleration", 6)
        # The virtual object starts where the arm holds the real one (the grasp
        # inverse kinematics leaves up to 0.1 mm and 0.06 deg to S0).
        self._model.SetPositions(self._measured, q0)
        X_WO0 = self._body.EvalPoseInWorld(self._measured)
        start = np.asarray(S0, float).copy()
        start[0:6] = state_from_pose_and_velocity(X_WO0, np.zeros(3), np.zeros(3), yaw_near=start[5])[0:6]
        self._reference_index = self.DeclareDiscreteState(start)
        self._desired_index = self.DeclareDiscreteState(np.concatenate([q0, np.zeros(6)]))
        self._feedforward_index = self.DeclareDiscreteState(self._gravity_torque(q0))
        self._estimate_index = self.DeclareDiscreteState(6)
        self._tracking_index = self.DeclareDiscreteState(len(TRACKING_NAMES))
        self._update_time_index = self.DeclareDiscreteState(1)
        self._stop_index = self.DeclareDiscreteState([-1.0])  # when the protective stop came (-1: none)
        if s.safety is not None:
            self._safety_memory_index = self.DeclareDiscreteState(s.safety.initial_memory())
            self._safety_status_index = self.DeclareDiscreteState(s.safety.status_size)
            self._applied_index = self.DeclareDiscreteState(6)
            self.DeclareStateOutputPort("safety_status", self._safety_status_index)
            self.DeclareStateOutputPort("robot_wrench_applied", self._applied_index)
        self.DeclarePeriodicDiscreteUpdateEvent(s.period_s, 0.0, self._update)
        self.DeclareVectorOutputPort("desired_state", 12, self._calc_desired,
                                     prerequisites_of_calc={self.time_ticket(),
                                                            self.discrete_state_ticket(self._desired_index),
                                                            self.discrete_state_ticket(self._update_time_index)})
        self.DeclareStateOutputPort("feedforward_torque", self._feedforward_index)
        self.DeclareStateOutputPort("human_wrench_estimate", self._estimate_index)
        self.DeclareStateOutputPort("reference_object_state", self._reference_index)
        self.DeclareStateOutputPort("tracking", self._tracking_index)

    def _virtual_step(self, S, wrench) -> np.ndarray:
        """The virtual model over one period: the project's RK4 step of
        ObjectDynamics (the compiled kernel, as the MPC's; the numpy
        reference near the Euler singularity, where it raises)."""
        p, S = self._settings.params, np.asarray(S, float)
        if not np.all(np.isfinite(S)) or abs(np.cos(S[4])) < 0.05:
            return discrete_step(S, wrench, self._settings.period_s, p)
        return rk4_with_jacobians(S[None], np.asarray(wrench, float)[None], self._settings.period_s, p.mass,
                                  self._inertia, self._gravity, self._damping)[0][0]

    def _measured_state(self, yaw_near) -> np.ndarray:
        """S of the real object at the measured joints (after _set_measured).
        Not state_from_pose_and_velocity: its w_O = R^-1 w_W rounds in the last
        bit differently from R' w_W, and in a saturated run (the anti-windup
        acting) that bit changes the trajectory the measured runs give."""
        X_WO = self._body.EvalPoseInWorld(self._measured)
        V = self._body.EvalSpatialVelocityInWorld(self._measured)
        R_T = X_WO.rotation().inverse().matrix()
        rpy = RollPitchYaw(X_WO.rotation()).vector()
        rpy[2] += 2 * np.pi * np.round((yaw_near - rpy[2]) / (2 * np.pi))
        return np.concatenate([X_WO.translation(), rpy, R_T @ V.translational(),
                               X_WO.rotation().matrix().T @ V.rotational()])

    @staticmethod
    def _within_reach(S_ref, S) -> np.ndarray:
        """The reference, moved back to within REFERENCE_REACH_M and
        REFERENCE_REACH_RAD of the real object (its velocities then the real
        object's): the admittance's anti-windup."""
        offset = S_ref[0:3] - S[0:3]
        distance = float(np.linalg.norm(offset))
        angle = float(np.max(np.abs(S_ref[3:6] - S[3:6])))
        if distance <= REFERENCE_REACH_M and angle <= REFERENCE_REACH_RAD:
            return S_ref
        held = S.copy()
        if distance > 0:
            held[0:3] = S[0:3] + offset * min(1.0, REFERENCE_REACH_M / distance)
        held[3:6] = S[3:6] + np.clip(S_ref[3:6] - S[3:6], -REFERENCE_REACH_RAD, REFERENCE_REACH_RAD)
        return held

    def _desired_now(self, context):
        """(q_d, v_d): the desired joints moved on at their desired speed since
        the last update."""
        desired = context.get_discrete_state(self._desired_index).CopyToVector()
        elapsed = context.get_time() - context.get_discrete_state(self._update_time_index).GetAtIndex(0)
        return np.clip(desired[0:6] + max(0.0, elapsed) * desired[6:12], self._q_lower, self._q_upper), desired[6:12]

    def _calc_desired(self, context, output):
        output.SetFromVector(np.concatenate(self._desired_now(context)))

    def _set_measured(self, q, v):
        self._model.SetPositions(self._measured, q)
        self._model.SetVelocities(self._measured, v)

    def _gravity_torque(self, q) -> np.ndarray:
        """The torque that holds arm and object still at q, less the human's weight share."""
        self._set_measured(q, np.zeros(6))
        return -self._model.CalcGravityGeneralizedForces(self._measured) - self._human_share_torque()

    def _human_share_torque(self) -> np.ndarray:
        """The joint torques that the human's support (its share of m g, up, at
        its grasp on the object) produces through the rigid grasp, at the
        measured configuration."""
        s = self._settings
        J = self._model.CalcJacobianTranslationalVelocity(
            self._measured, JacobianWrtVariable.kV, self._body.body_frame(), s.human_grasp_O,
            self._model.world_frame(), self._model.world_frame())
        return J.T @ (-(1.0 - s.robot_weight_share) * s.object_mass * GRAVITY_W)

    def _wrench_torque(self, wrench) -> np.ndarray:
        """The joint torques a wrench on the object (force W, torque O, about the
        CoM: the human's estimate) produces through the grasp, at the measured
        joints: the feed-forward cancels it, so the servo need not deflect to
        resist the human (computed torque with the wrist reading)."""
        J = self._model.CalcJacobianSpatialVelocity(self._measured, JacobianWrtVariable.kV, self._body.body_frame(),
                                                    np.zeros(3), self._model.world_frame(),
                                                    self._model.world_frame())
        R_WO = self._body.EvalPoseInWorld(self._measured).rotation().matrix()
        return J.T @ np.concatenate([R_WO @ wrench[3:6], wrench[0:3]])

    def _object_acceleration(self, vdot) -> np.ndarray:
        """(a_W, alpha_O) of the object's CoM at the measured joints moving with
        joint accelerations vdot (after _set_measured)."""
        A = self._model.CalcSpatialAccelerationsFromVdot(self._measured, vdot)[int(self._body.index())]
        R_WO = self._body.EvalPoseInWorld(self._measured).rotation().matrix()
        return np.concatenate([A.translational(), R_WO.T @ A.rotational()])

    def _human_wrench_estimate(self, wrist_wrench, acceleration) -> np.ndarray:
        """u^h from the wrist reading (see module doc): the object's Newton-Euler
        equations at its CoM with the flange's wrench, the weight shares and
        the object's acceleration (a_W, alpha_O) from the joints' at the same
        step as the reading. (An acceleration a period old, or the
        admittance's own, feeds the tracking lag back into the estimate in the
        direction of the motion: with a 100 N step of u^r, unstable.) At the
        measured joints (after _set_measured)."""
        s = self._settings
        X_WO = self._body.EvalPoseInWorld(self._measured)
        V = self._body.EvalSpatialVelocityInWorld(self._measured)
        R_WO = X_WO.rotation().matrix()
        p_G = self._flange.CalcPoseInWorld(self._measured).translation()
        on_flange_at_G = SpatialForce(wrist_wrench[0:3], wrist_wrench[3:6])
        on_object_at_com = on_flange_at_G.Shift(X_WO.translation() - p_G)  # still the object's on the flange
        F_flange_on_object = -on_object_at_com.translational()
        tau_flange_on_object_O = R_WO.T @ -on_object_at_com.rotational()
        weight = s.object_mass * GRAVITY_W
        # m a = u^h_F + F_flange + m g + (the human's share of -m g).
        share_h = 1.0 - s.robot_weight_share
        force = s.object_mass * acceleration[0:3] - F_flange_on_object - weight * (1.0 - share_h)
        # I alpha + w x I w = u^h_tau + tau_flange + r_h x (the human's share), about the CoM, in O.
        J = s.object_inertia
        w_O = R_WO.T @ V.rotational()
        support_moment_O = cross3(s.human_grasp_O, R_WO.T @ (-share_h * weight))
        torque = J * acceleration[3:6] + cross3(w_O, J * w_O) - tau_flange_on_object_O - support_moment_O
        return np.concatenate([force, torque])

    def _hold(self, context, state, q, S_ref) -> None:
        """After a protective stop: the desired joints where they were, at
        rest, the feed-forward the weight's, the reference at rest."""
        q_d, _ = self._desired_now(context)
        S_ref = S_ref.copy()
        S_ref[6:12] = 0.0
        state.set_value(self._reference_index, S_ref)
        state.set_value(self._desired_index, np.concatenate([q_d, np.zeros(6)]))
        state.set_value(self._update_time_index, [context.get_time()])
        held = (self._gravity_torque(q) if np.all(np.isfinite(q))
                else context.get_discrete_state(self._feedforward_index).CopyToVector())  # the last, finite
        state.set_value(self._feedforward_index, np.clip(held, -TORQUE_LIMITS_NM, TORQUE_LIMITS_NM))
        tracking = context.get_discrete_state(self._tracking_index).CopyToVector()
        tracking[3] = PROTECTIVE_STOP
        state.set_value(self._tracking_index, tracking)
        if self._settings.safety is not None:
            state.set_value(self._applied_index, np.zeros(6))

    def _update(self, context, state):
        s = self._settings
        x = self._arm_port.Eval(context)
        q, v = x[0:6], x[6:12]
        S_ref = context.get_discrete_state(self._reference_index).CopyToVector()
        if context.get_discrete_state(self._stop_index).GetAtIndex(0) >= 0:
            return self._hold(context, state, q, S_ref)
        if not np.all(np.isfinite(x)):  # the arm's state lost: stop and hold, never a NaN to the actuators
            state.set_value(self._stop_index, [context.get_time()])
            return self._hold(context, state, q, S_ref)
        self._set_measured(q, v)
        acceleration = self._object_acceleration(self._acceleration_port.Eval(context))
        wrist = self._wrist_port.Eval(context)
        u_r = self._robot_port.Eval(context)
        u_r = np.where(np.isfinite(u_r), u_r, 0.0)
        estimate = self._human_wrench_estimate(np.where(np.isfinite(wrist), wrist, 0.0), acceleration)
        # The admittance: the virtual object driven by the estimate and u^r, held
        # within reach of the real one (when the arm saturates it cannot follow,
        # and a reference running on would wind up).
        S_ref = self._within_reach(S_ref, self._measured_state(yaw_near=S_ref[5]))
        driving = estimate
        if s.safety is not None:
            bound = s.safety.u_h_max
            driving = np.clip(estimate, -bound, bound)
            u_r, status, memory = s.safety.decide(S_ref, u_r, context.get_discrete_state(
                self._safety_memory_index).get_value(), driving)
            state.set_value(self._safety_memory_index, memory)
            state.set_value(self._safety_status_index, status)
            state.set_value(self._applied_index, u_r)
        total = driving + u_r
        S_next = self._virtual_step(S_ref, total)
        # Inverse kinematics of the virtual grasp (pose and twist) to the desired joints, from
        # where they have moved to since the last update.
        q_d, v_d = self._desired_now(context)
        self._model.SetPositions(self._desired, q_d)
        X_WG = self._flange.CalcPoseInWorld(self._desired)
        J = self._model.CalcJacobianSpatialVelocity(self._desired, JacobianWrtVariable.kV, self._flange,
                                                    np.zeros(3), self._model.world_frame(),
                                                    self._model.world_frame())
        R_WO_next = RollPitchYaw(S_next[3:6]).ToRotationMatrix()
        X_WO_next = RigidTransform(R_WO_next, S_next[0:3])
        X_WG_ref = X_WO_next @ self._X_OG
        # Dead-beat: the desired joints reach the virtual grasp at the end of the period.
        error = (X_WG_ref.rotation() @ X_WG.rotation().inverse()).ToAngleAxis()
        twist = np.concatenate([error.axis() * error.angle(), X_WG_ref.translation() - X_WG.translation()]) / s.period_s
        JJt = J @ J.T
        sigma = float(np.sqrt(max(0.0, np.linalg.eigvalsh(JJt)[0])))
        # Damped least squares, the damping raised near a singularity
        # (Chiaverini's rule): joint speeds stay bounded through it.
        damping = 1e-4 + (_SINGULAR_DAMPING ** 2 * (1 - (sigma / _SINGULAR_BAND) ** 2) if sigma < _SINGULAR_BAND else 0.0)
        qdot = J.T @ np.linalg.solve(JJt + damping * np.eye(6), twist)
        qdot = np.clip(qdot, -SPEED_LIMIT_RAD_PER_S, SPEED_LIMIT_RAD_PER_S)
        # A joint at a limit is not asked to move on past it.
        qdot[((q_d <= self._q_lower) & (qdot < 0)) | ((q_d >= self._q_upper) & (qdot > 0))] = 0.0
        qddot = (qdot - v_d) / s.period_s
        # Feed-forward: inverse dynamics of arm and object at the measured state and desired
        # acceleration, less the human's weight share (payload compensation).
        self._model.CalcForceElementsContribution(self._measured, self._gravity_forces)
        tau = self._model.CalcInverseDynamics(self._measured, qddot, self._gravity_forces)
        tau = tau - self._human_share_torque() - self._wrench_torque(estimate)
        saturated = int(np.count_nonzero(np.abs(tau) > TORQUE_LIMITS_NM))
        # A torque that is not a number (a NaN reading on the driver's ports, a
        # lost virtual object) never reaches the actuators: the arm stops and holds.
        if (saturated and s.protective_stop) or not np.all(np.isfinite(tau)):
            state.set_value(self._stop_index, [context.get_time()])
            return self._hold(context, state, q, S_ref)
        tau = np.clip(tau, -TORQUE_LIMITS_NM, TORQUE_LIMITS_NM)
        # Tracking: the real object against the reference.
        X_WO = self._body.EvalPoseInWorld(self._measured)
        R_err = (RollPitchYaw(S_ref[3:6]).ToRotationMatrix().inverse() @ X_WO.rotation()).ToAngleAxis()
        state.set_value(self._reference_index, S_next)
        state.set_value(self._desired_index, np.concatenate([q_d, qdot]))
        state.set_value(self._update_time_index, [context.get_time()])
        state.set_value(self._feedforward_index, tau)
        state.set_value(self._estimate_index, estimate)
        state.set_value(self._tracking_index, [float(np.linalg.norm(X_WO.translation() - S_ref[0:3])),
                                               float(abs(R_err.angle())), float(sigma),
                                               STATUS_SATURATED if saturated else STATUS_FOLLOWING])


class ActuationMonitor(LeafSystem):
    """Every servo period: the largest |torque| per joint as a fraction of its
    rated limit, and the time any joint spent at its limit (within 0.1 %).

    Input ports:
        joint_torques (6): the plant's net actuation, N·m.
    Output ports:
        actuation (7): ``ArmActuation``: [peak fraction per joint (6), time saturated s].
    """

    def __init__(self, period_s: float):
        super().__init__()
        self._period = period_s
        self._torque_port = self.DeclareVectorInputPort("joint_torques", 6)
        self._index = self.DeclareDiscreteState(len(ArmActuation.get_fields()))
        self.DeclarePeriodicDiscreteUpdateEvent(period_s, 0.0, self._update)
        self.DeclareStateOutputPort("actuation", self._index)

    def _update(self, context, state):
        fraction = np.abs(self._torque_port.Eval(context)) / TORQUE_LIMITS_NM
        value = context.get_discrete_state(self._index).CopyToVector()
        value[0:6] = np.maximum(value[0:6], np.where(np.isfinite(fraction), fraction, 0.0))
        value[6] += self._period if np.any(fraction >= 0.999) else 0.0
        state.set_value(self._index, value)
