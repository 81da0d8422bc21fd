"""What the UR5e can deliver at a posture: the joint torques of the admittance
controller as an affine map of the robot's wrench command and the human's
wrench, and the largest fraction of (U^r, U^h) it holds within its rated
torques.

Under :class:`~cotransport.systems.ur5e_dynamic.Ur5eAdmittanceController` the
arm moves with the virtual object, whose acceleration is the free body's under
``u^h + u^r``; the joints then carry, at a posture q at rest,

    tau = b0 + A u^r + B u^h,

b0 the arm's and the robot's share of the object's weight, A the wrench
command through the grasp (and the arm's inertia accelerated with it), B the
arm's inertia accelerated by the human's push (the object's own inertia and
the human's wrench cancel in the computed-torque feed-forward). The filter
asks the arm for a brake of ``ratio`` times the human's wrench on every axis
(``robot.arm.brake_ratio``, at most U^r); for every such command and every
human wrench in ``lam U^h`` the torques stay within ``(1 - reserve)`` of the
rated limits when ``|b0| + |A| u_r + |B| lam U^h <= (1 - reserve) tau_max``
on every joint: :func:`certified_scale` is the largest such ``lam``. The reserve covers the
velocity-dependent terms (Coriolis, centrifugal) of a moving arm, which the
map at rest leaves out. ``docs/safety.md`` (*The UR5e as it is*).
"""

from __future__ import annotations

import dataclasses as dc

import numpy as np
from pydrake.multibody.tree import JacobianWrtVariable, MultibodyForces

from cotransport.systems.rotations import rotation_matrix_WB
from cotransport.systems.ur5e import TORQUE_LIMITS_NM
from cotransport.systems.ur5e_dynamic import GRAVITY_W

# The share of the rated joint torques left for the terms the map at rest
# leaves out (velocity products at the speeds the filter allows).
TORQUE_RESERVE = 0.10


@dc.dataclass(frozen=True)
class TorqueMap:
    """tau = b0 + A u^r + B u^h at one posture (u: force W N, torque O N·m)."""

    b0: np.ndarray  # (6,) N·m
    A: np.ndarray  # (6, 6)
    B: np.ndarray  # (6, 6)


def torque_map(model, context, body, q, S, mass: float, inertia, human_grasp_O, human_share: float) -> TorqueMap:
    """The map at joints q holding the object at S (at rest), on the continuous
    arm-and-object model of :func:`~cotransport.systems.ur5e_dynamic.make_arm_plant`."""
    model.SetPositions(context, q)
    model.SetVelocities(context, np.zeros(6))
    R = rotation_matrix_WB(np.asarray(S[3:6], float))
    inertia = np.asarray(inertia, float)
    J = model.CalcJacobianSpatialVelocity(context, JacobianWrtVariable.kV, body.body_frame(), np.zeros(3),
                                          model.world_frame(), model.world_frame())
    J_h = model.CalcJacobianTranslationalVelocity(context, JacobianWrtVariable.kV, body.body_frame(),
                                                  np.asarray(human_grasp_O, float), model.world_frame(),
                                                  model.world_frame())
    forces = MultibodyForces(model)
    model.CalcForceElementsContribution(context, forces)
    support = J_h.T @ (-human_share * mass * GRAVITY_W)

    def tau(u, w):
        total = u + w
        acceleration = np.concatenate([R @ (total[3:6] / inertia), total[0:3] / mass])
        qdd = np.linalg.solve(J, acceleration)
        return (model.CalcInverseDynamics(context, qdd, forces) - support
                - J.T @ np.concatenate([R @ w[3:6], w[0:3]]))

    b0 = tau(np.zeros(6), np.zeros(6))
    eye = np.eye(6)
    A = np.column_stack([tau(eye[i], np.zeros(6)) - b0 for i in range(6)])
    B = np.column_stack([tau(np.zeros(6), eye[i]) - b0 for i in range(6)])
    return TorqueMap(b0, A, B)


def _load(m: TorqueMap, u_r_max, u_h_max, ratio: float, scale: float) -> np.ndarray:
    """The worst |tau| per joint against ``scale`` U^h with the brake
    min(U^r, ratio scale U^h)."""
    u_h = scale * np.asarray(u_h_max, float)
    u_r = np.minimum(np.asarray(u_r_max, float), ratio * u_h)
    return np.abs(m.b0) + np.abs(m.A) @ u_r + np.abs(m.B) @ u_h


def certified_scale(m: TorqueMap, u_r_max, u_h_max, ratio: float, reserve: float = TORQUE_RESERVE) -> float:
    """The largest lam such that the arm, asked for a brake of ``ratio`` times
    lam U^h on every axis (at most U^r), holds every such command against
    every human in lam U^h within (1 - reserve) of its rated torques (0 if
    its weight alone exceeds them). Bisection to 1e-6."""
    limit = (1.0 - reserve) * TORQUE_LIMITS_NM
    if np.any(_load(m, u_r_max, u_h_max, ratio, 0.0) > limit):
        return 0.0
    low, high = 0.0, 1.0
    while np.all(_load(m, u_r_max, u_h_max, ratio, high) <= limit) and high < 1e3:
        low, high = high, 2.0 * high
    while high - low > 1e-6:
        middle = 0.5 * (low + high)
        low, high = (middle, high) if np.all(_load(m, u_r_max, u_h_max, ratio, middle) <= limit) else (low, middle)
    return low


def binding_joint(m: TorqueMap, u_r_max, u_h_max, ratio: float, scale: float) -> int:
    """The joint (0-5) nearest its limit at ``scale``."""
    return int(np.argmax(_load(m, u_r_max, u_h_max, ratio, scale) / TORQUE_LIMITS_NM))
