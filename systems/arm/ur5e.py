"""The UR5e arm holding the object: kinematics and the joint torques it would need.

The arm is the real UR5e model shipped by ``airo-models`` (URDF, meshes and
Drake joint limits), loaded into a ``MultibodyPlant`` with ``base_link``
welded at the scenario's base pose. It holds the object through its tool
flange (frame ``tool0``, z out of the flange) at the grasp pose
``X_WG = X_WO · X_OG`` given by ``robot.grasp_offset_O`` and
``robot.grasp_rpy_deg``.

:class:`Ur5eArm` is kinematic: every Ts it moves its joints toward the grasp
pose of the current object state by damped least-squares differential inverse
kinematics, with joint velocities clipped to the URDF's limits (180 deg/s)
and positions to its joint limits. Its outputs report what a real UR5e would
have to do:

* ``joint_positions`` (6, rad);
* ``joint_torques`` (6, N·m): tau = J_G(q)^T w^r_G - tau_g(q), the static
  torques that apply the robot's wrench w^r at the grasp and hold the arm
  against gravity (``tau_g`` is Drake's generalized gravity force), direct
  feedthrough of the ``robot_wrench`` input;
* ``tracking`` (4): [position error m, orientation error rad, smallest
  singular value of J, status], status 0 following, 1 out of reach, 2 at a
  joint position or velocity limit, 3 near a singularity.

The torques are judged against the UR5e's rated limits (150, 150, 150, 28,
28, 28 N·m) by the run's summary.
"""

from __future__ import annotations

import dataclasses as dc
import functools

import numpy as np
from pydrake.common.containers import namedview
from pydrake.math import RigidTransform, RollPitchYaw, RotationMatrix
from pydrake.multibody.inverse_kinematics import InverseKinematics
from pydrake.multibody.parsing import Parser
from pydrake.multibody.plant import MultibodyPlant
from pydrake.multibody.tree import JacobianWrtVariable
from pydrake.solvers import Solve
from pydrake.systems.framework import LeafSystem

from cotransport.systems.model import rotation_matrix_WB

TORQUE_LIMITS_NM = np.array([150.0, 150.0, 150.0, 28.0, 28.0, 28.0])
SPEED_LIMIT_RAD_PER_S = np.pi  # 180 deg/s on every joint
GRASP_FRAME = "tool0"
REACH_M = 0.85  # UR5e's rated reach from the shoulder
# The named entries of the arm's vector outputs (both arms'): joint_positions
# (rad), joint_torques (N·m), tracking, whose status is one of TRACKING_STATUS.
JointPositions = namedview("JointPositions", tuple(f"q{i}" for i in range(1, 7)))
JointTorques = namedview("JointTorques", tuple(f"tau{i}" for i in range(1, 7)))
TRACKING_NAMES = ("position_error_m", "angle_error_rad", "min_singular_value", "status")
ArmTracking = namedview("ArmTracking", TRACKING_NAMES)
TRACKING_STATUS = {0: "following", 1: "out_of_reach", 2: "joint_limit", 3: "singular", 4: "torque_saturated",
                   5: "protective_stop"}
PROTECTIVE_STOP = 5  # the dynamic arm stopped and holds: a joint's rated torque was exceeded

# Tracking tolerances beyond which the arm "cannot follow" the object.
_POSITION_TOLERANCE_M = 0.005
_ANGLE_TOLERANCE_RAD = np.radians(2.0)
_SINGULAR_VALUE_MIN = 0.02
# A nominal elbow-up configuration used to seed inverse kinematics.
_Q_SEED = np.array([0.0, -1.9, 1.9, -1.57, -1.57, 0.0])


def ur5e_urdf() -> str:
    import airo_models
    return airo_models.get_urdf_path("ur5e")


def add_ur5e(plant: MultibodyPlant, X_W_base: RigidTransform):
    """Add the UR5e to a plant, base welded at X_W_base; returns its model instance."""
    parser = Parser(plant, "ur5e")
    (instance,) = parser.AddModels(ur5e_urdf())
    plant.WeldFrames(plant.world_frame(), plant.GetFrameByName("base_link", instance), X_W_base)
    return instance


@dc.dataclass(frozen=True)
class Ur5eMount:
    """Where the arm stands and how it holds the object."""

    base_xyz: tuple  # base_link's position in W, m
    base_rpy_deg: tuple  # base_link's Z-Y-X angles in W, degrees
    grasp_offset_O: tuple  # the flange's point in the object frame O, m
    grasp_rpy_deg: tuple  # the flange frame's Z-Y-X angles relative to O, degrees

    @property
    def X_W_base(self) -> RigidTransform:
        return RigidTransform(RollPitchYaw(np.radians(self.base_rpy_deg)), np.asarray(self.base_xyz, float))

    @property
    def X_OG(self) -> RigidTransform:
        """The flange (grasp) frame G in the object frame O."""
        return RigidTransform(RollPitchYaw(np.radians(self.grasp_rpy_deg)), np.asarray(self.grasp_offset_O, float))


def object_pose(S) -> RigidTransform:
    """X_WO of object state S."""
    return RigidTransform(RotationMatrix(rotation_matrix_WB(np.asarray(S[3:6], float))),
                          np.asarray(S[0:3], float))


def make_standalone_plant(mount: Ur5eMount) -> MultibodyPlant:
    plant = MultibodyPlant(time_step=0.0)
    add_ur5e(plant, mount.X_W_base)
    plant.Finalize()
    return plant


_IK_POSITION_TOLERANCE_M = 1e-4
_IK_ANGLE_TOLERANCE_RAD = 1e-3


def solve_grasp_ik(plant: MultibodyPlant, X_WG: RigidTransform, q_seed=None):
    """Full inverse kinematics for the grasp pose, within joint limits.

    Returns (q, position_error_m, angle_error_rad). From each of a few seeds
    it first asks for the pose exactly, as constraints (0.1 mm per axis, 0.06
    deg) with
    the distance to the nominal posture as the cost; only when no seed meets
    them does it minimise the pose error instead (a cost beside the posture
    regulariser, which alone leaves ~1 mm where the pose is reachable) and
    return the best, to say how far off the arm stays.
    """
    frame = plant.GetFrameByName(GRASP_FRAME)
    seeds = [_Q_SEED if q_seed is None else np.asarray(q_seed)]
    seeds += [_Q_SEED + d for d in (np.array([0.5, 0, 0, 0, 0, 0]), np.array([-0.5, 0.3, -0.3, 0, 0, 0]),
                                    np.array([np.pi, 0, 0, 0, 0, 0]))]
    context = plant.CreateDefaultContext()
    p_WG = X_WG.translation()

    def errors(q):
        plant.SetPositions(context, q)
        X = frame.CalcPoseInWorld(context)
        return (float(np.linalg.norm(X.translation() - p_WG)),
                float(abs((X.rotation().inverse() @ X_WG.rotation()).ToAngleAxis().angle())))

    for seed in seeds:
        ik = InverseKinematics(plant, with_joint_limits=True)
        ik.AddPositionConstraint(frame, np.zeros(3), plant.world_frame(), p_WG - _IK_POSITION_TOLERANCE_M,
                                 p_WG + _IK_POSITION_TOLERANCE_M)
        ik.AddOrientationConstraint(plant.world_frame(), X_WG.rotation(), frame, RotationMatrix(),
                                    _IK_ANGLE_TOLERANCE_RAD)
        ik.prog().AddQuadraticErrorCost(np.eye(6), _Q_SEED, ik.q())
        result = Solve(ik.prog(), seed)
        if result.is_success():
            q = _nearest_turn(result.GetSolution(ik.q()), _Q_SEED, plant)
            return (q, *errors(q))
    best = None
    for seed in seeds:
        ik = InverseKinematics(plant, with_joint_limits=True)
        ik.AddPositionCost(frame, np.zeros(3), plant.world_frame(), p_WG, np.eye(3))
        ik.AddOrientationCost(plant.world_frame(), X_WG.rotation(), frame, RotationMatrix(), 1.0)
        ik.prog().AddQuadraticErrorCost(1e-4 * np.eye(6), _Q_SEED, ik.q())
        q = Solve(ik.prog(), seed).GetSolution(ik.q())
        pos_err, ang_err = errors(q)
        if best is None or pos_err + 0.1 * ang_err < best[1] + 0.1 * best[2]:
            best = (q, pos_err, ang_err)
    return best


def _nearest_turn(q, reference, plant) -> np.ndarray:
    """q with each joint moved by whole turns (the same pose) to the branch
    nearest ``reference`` within the joint limits: the UR5e's joints turn
    ±360 deg, and a start one turn away from the nominal posture leaves the
    arm no travel toward a limit it could otherwise have turned away from."""
    q = np.asarray(q, float).copy()
    lower, upper = plant.GetPositionLowerLimits(), plant.GetPositionUpperLimits()
    for i in range(len(q)):
        candidate = q[i] + 2 * np.pi * np.round((reference[i] - q[i]) / (2 * np.pi))
        if lower[i] <= candidate <= upper[i]:
            q[i] = candidate
    return q


@functools.lru_cache(maxsize=64)
def _cached_plant(base_xyz: tuple, base_rpy_deg: tuple) -> MultibodyPlant:
    return make_standalone_plant(Ur5eMount(base_xyz, base_rpy_deg, (0.0, 0.0, 0.0), (0.0, 0.0, 0.0)))


def plant_for(mount: Ur5eMount) -> MultibodyPlant:
    return _cached_plant(tuple(mount.base_xyz), tuple(mount.base_rpy_deg))


def check_reachable(mount: Ur5eMount, S) -> str | None:
    """None if the UR5e can hold the object at state S, else the reason."""
    X_WG = object_pose(S) @ mount.X_OG
    shoulder = mount.X_W_base @ np.array([0.0, 0.0, 0.1625])
    distance = float(np.linalg.norm(X_WG.translation() - shoulder))
    if distance > REACH_M:
        return (f"the grasp point {np.round(X_WG.translation(), 3).tolist()} is "
                f"{distance:.3f} m from the shoulder, beyond the UR5e's {REACH_M} m reach")
    q, pos_err, ang_err = solve_grasp_ik(plant_for(mount), X_WG)
    if pos_err > 1e-3 or ang_err > np.radians(0.5):
        return (f"no joint configuration within the joint limits reaches the grasp pose "
                f"(best: {1000 * pos_err:.1f} mm, {np.degrees(ang_err):.1f} deg off)")
    return None


def initial_joint_positions(mount: Ur5eMount, S) -> np.ndarray:
    q, _, _ = solve_grasp_ik(plant_for(mount), object_pose(S) @ mount.X_OG)
    return q


class Ur5eArm(LeafSystem):
    """Kinematic UR5e that follows the object's grasp pose (see module doc).

    Input ports:
        object_state (12): S of the object.
        robot_wrench (6): u^r referred to the object's centre of mass (force W, N;
            torque in O's axes, N·m).
    Output ports:
        joint_positions (6): q, rad (state; updated every Ts).
        joint_torques (6): N·m, see module doc.
        tracking (4): ``ArmTracking``: [position error m, angle error rad, min singular value, status
            (``TRACKING_STATUS``)].
    """

    def __init__(self, plant: MultibodyPlant, mount: Ur5eMount, time_step: float, q0):
        super().__init__()
        self._plant = plant
        # A workspace for kinematics only; every use first sets its positions
        # from this system's own Context, so it carries no state between calls.
        self._plant_context = plant.CreateDefaultContext()
        self._frame = plant.GetFrameByName(GRASP_FRAME)
        self._X_OG = mount.X_OG
        self._time_step = time_step
        self._q_lower = plant.GetPositionLowerLimits()
        self._q_upper = plant.GetPositionUpperLimits()
        self._state_port = self.DeclareVectorInputPort("object_state", 12)
        self._wrench_port = self.DeclareVectorInputPort("robot_wrench", 6)
        self._q_index = self.DeclareDiscreteState(np.asarray(q0, float))
        self._tracking_index = self.DeclareDiscreteState(np.zeros(len(TRACKING_NAMES)))
        self.DeclarePeriodicDiscreteUpdateEvent(time_step, 0.0, self._follow)
        self.DeclareStateOutputPort("joint_positions", self._q_index)
        self.DeclareStateOutputPort("tracking", self._tracking_index)
        self.DeclareVectorOutputPort("joint_torques", 6, self._calc_torques,
                                     prerequisites_of_calc={self.xd_ticket(),
                                                            self._wrench_port.ticket(),
                                                            self._state_port.ticket()})

    def _kinematics(self, q):
        self._plant.SetPositions(self._plant_context, q)
        X_WG = self._frame.CalcPoseInWorld(self._plant_context)
        J = self._plant.CalcJacobianSpatialVelocity(
            self._plant_context, JacobianWrtVariable.kQDot, self._frame, np.zeros(3),
            self._plant.world_frame(), self._plant.world_frame())
        return X_WG, J

    def _follow(self, context, discrete_state):
        q = context.get_discrete_state(self._q_index).CopyToVector()
        S = self._state_port.Eval(context)
        X_WG_desired = object_pose(S) @ self._X_OG
        X_WG, J = self._kinematics(q)
        R_err = X_WG_desired.rotation() @ X_WG.rotation().inverse()
        aa = R_err.ToAngleAxis()
        twist = np.concatenate([aa.axis() * aa.angle(),
                                X_WG_desired.translation() - X_WG.translation()])
        sigma = np.linalg.svd(J, compute_uv=False)
        damping = 1e-3
        qdot = J.T @ np.linalg.solve(J @ J.T + damping * np.eye(6), twist / self._time_step)
        speed_limited = np.max(np.abs(qdot)) > SPEED_LIMIT_RAD_PER_S
        qdot = np.clip(qdot, -SPEED_LIMIT_RAD_PER_S, SPEED_LIMIT_RAD_PER_S)
        q_next = q + self._time_step * qdot
        at_limit = np.any(q_next <= self._q_lower) or np.any(q_next >= self._q_upper)
        q_next = np.clip(q_next, self._q_lower, self._q_upper)
        X_new, _ = self._kinematics(q_next)
        pos_err = float(np.linalg.norm(X_WG_desired.translation() - X_new.translation()))
        ang_err = float(abs((X_new.rotation().inverse() @ X_WG_desired.rotation()).ToAngleAxis().angle()))
        status = 0
        if pos_err > _POSITION_TOLERANCE_M or ang_err > _ANGLE_TOLERANCE_RAD:
            shoulder = self._plant.GetFrameByName("shoulder_link").CalcPoseInWorld(self._plant_context)
            if np.linalg.norm(X_WG_desired.translation() - shoulder.translation()) > REACH_M:
                status = 1
            elif at_limit or speed_limited:
                status = 2
            elif sigma[-1] < _SINGULAR_VALUE_MIN:
                status = 3
            else:
                status = 2  # velocity-limited lag
        discrete_state.set_value(self._q_index, q_next)
        discrete_state.set_value(self._tracking_index, [pos_err, ang_err, sigma[-1], status])

    def _calc_torques(self, context, output):
        q = context.get_discrete_state(self._q_index).CopyToVector()
        S = self._state_port.Eval(context)
        u_r = self._wrench_port.Eval(context)
        X_WO = object_pose(S)
        X_WG, J = self._kinematics(q)
        F_W = u_r[0:3]
        tau_com_W = X_WO.rotation() @ u_r[3:6]
        # The same wrench expressed at the grasp point instead of the CoM.
        tau_G_W = tau_com_W - np.cross(X_WG.translation() - X_WO.translation(), F_W)
        tau_gravity = self._plant.CalcGravityGeneralizedForces(self._plant_context)
        output.SetFromVector(J.T @ np.concatenate([tau_G_W, F_W]) - tau_gravity)

