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
the human's wrench cancel in the computed-torque feed-forward). For every
wrench command in ``lam U^r`` and every human wrench in ``lam U^h`` the
torques stay within ``(1 - reserve)`` of the rated limits when
``|b0| + lam (|A| U^r + |B| U^h) <= (1 - reserve) tau_max`` on every joint:
:func:`certified_scale` is the largest such ``lam``. The reserve covers the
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


def certified_scale(m: TorqueMap, u_r_max, u_h_max, reserve: float = TORQUE_RESERVE) -> float:
    """The largest lam with every command in lam U^r against every human in
    lam U^h within (1 - reserve) of the rated torques (0 if gravity alone
    exceeds them)."""
    room = (1.0 - reserve) * TORQUE_LIMITS_NM - np.abs(m.b0)
    load = np.abs(m.A) @ np.asarray(u_r_max, float) + np.abs(m.B) @ np.asarray(u_h_max, float)
    return float(max(0.0, np.min(room / np.maximum(load, 1e-12))))


def binding_joint(m: TorqueMap, u_r_max, u_h_max, reserve: float = TORQUE_RESERVE) -> int:
    """The joint (0-5) that sets :func:`certified_scale`."""
    room = (1.0 - reserve) * TORQUE_LIMITS_NM - np.abs(m.b0)
    load = np.abs(m.A) @ np.asarray(u_r_max, float) + np.abs(m.B) @ np.asarray(u_h_max, float)
    return int(np.argmin(room / np.maximum(load, 1e-12)))
