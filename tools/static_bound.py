"""The UR5e's static bound at a scene's start posture, computed independently
of systems/arm/capability.py, beside what the capability certifies there.

The bound: the object at rest at the start, the arm in the start posture
(the grasp's inverse kinematics, refined on its branch as the capability's), the human
holding its lever-rule share of the weight at its grasp; the joints hold the
arm's and the object's weight and the human's wrench statically,
tau = -tau_g(q) - J_c' [R tau_h; F_h] - J_h' f_share, on a plant built here
from the airo-models URDF (Drake's gravity forces and Jacobians). No
velocity terms, no acceleration, no reserve: the rated torques alone. The
largest lam with every joint within its rating at every corner of lam U^h
(the scenario's box, force W at the centre, torque O) is the bound in U^h's
terms; also the largest pure force at the human's grasp along each world
axis, and as a box (all three axes at once).

    python tools/static_bound.py [SCENE ...]   (shipped names; default: all three)
"""

from __future__ import annotations

import json
import sys

import numpy as np
from pydrake.multibody.parsing import Parser
from pydrake.multibody.plant import MultibodyPlant
from pydrake.multibody.tree import JacobianWrtVariable, SpatialInertia, UnitInertia

from cotransport.diagrams.scenario import load_scenario, shipped_scenario
from cotransport.diagrams.settings import arm_limits, transport_task
from cotransport.systems.arm.capability import BranchIK
from cotransport.systems.arm.ur5e import initial_joint_positions, object_pose, ur5e_urdf

RATED_NM = np.array([150.0, 150.0, 150.0, 28.0, 28.0, 28.0])  # the UR5e's data sheet


def static_bound(name: str) -> dict:
    scenario = load_scenario(shipped_scenario(name), **{"robot.arm": "dynamic"})
    task = transport_task(scenario)
    mount, params = task.mount, task.params
    plant = MultibodyPlant(0.0)
    plant.mutable_gravity_field().set_gravity_vector([0.0, 0.0, -9.81])
    arm = Parser(plant).AddModels(ur5e_urdf())[0]
    plant.WeldFrames(plant.world_frame(), plant.GetFrameByName("base_link", arm), mount.X_W_base)
    J = np.asarray(params.inertia_diagonal, float)
    body = plant.AddRigidBody("carried", plant.AddModelInstance("carried"),
                              SpatialInertia(params.mass, np.zeros(3), UnitInertia(*(J / params.mass))))
    plant.WeldFrames(plant.GetFrameByName("tool0", arm), body.body_frame(), mount.X_OG.inverse())
    plant.Finalize()
    context = plant.CreateDefaultContext()
    # The start posture the capability certifies: the grasp's IK, refined by Newton on its branch.
    q, ok = BranchIK(mount).solve(initial_joint_positions(mount, task.start), task.start)
    assert ok
    plant.SetPositions(context, q)
    world, frame = plant.world_frame(), body.body_frame()
    assert np.allclose(frame.CalcPoseInWorld(context).translation(), object_pose(task.start).translation(), atol=1e-6)
    R = object_pose(task.start).rotation().matrix()
    r_h = np.asarray(task.human_grasp_O, float)
    r_r = np.asarray(mount.grasp_offset_O, float)
    share_h = np.linalg.norm(r_r) / (np.linalg.norm(r_r) + np.linalg.norm(r_h))
    J_c = plant.CalcJacobianSpatialVelocity(context, JacobianWrtVariable.kV, frame, np.zeros(3), world, world)
    J_h = plant.CalcJacobianSpatialVelocity(context, JacobianWrtVariable.kV, frame, r_h, world, world)
    tau0 = -plant.CalcGravityGeneralizedForces(context) - J_h[3:6].T @ (share_h * params.mass * np.array([0, 0, 9.81]))
    room = RATED_NM - np.abs(tau0)
    # U^h's terms: u^h = (force W, torque O) about the centre.
    K = -J_c.T @ np.block([[np.zeros((3, 3)), R], [np.eye(3), np.zeros((3, 3))]])
    u_h = np.asarray(task.u_h_max, float)
    per_joint = room / (np.abs(K) @ u_h)
    lam = float(np.min(per_joint))
    # A pure force at the human's grasp.
    K_f = -J_h[3:6].T
    per_axis = [float(np.min(room / np.maximum(np.abs(K_f[:, i]), 1e-12))) for i in range(3)]
    as_box = float(np.min(room / np.abs(K_f).sum(axis=1)))
    capability = arm_limits(scenario, task).joints.along_the_way()
    certified_start = float(capability.at_start) * float(u_h[0])
    bound_force = lam * float(u_h[0])
    return {"scene": name, "static_scale": round(lam, 4), "static_force_N": round(bound_force, 2),
            "static_torque_Nm": round(lam * float(u_h[3]), 3),
            "static_binding_joint": int(np.argmin(per_joint)) + 1,
            "grasp_force_per_axis_N": [round(f, 1) for f in per_axis], "grasp_force_box_N": round(as_box, 1),
            "certified_start_scale": round(float(capability.at_start), 4),
            "certified_start_force_N": round(certified_start, 2),
            "ratio_to_static": round(certified_start / bound_force, 3),
            "certified_along_the_way_N": round(float(capability.scale) * float(u_h[0]), 2)}


if __name__ == "__main__":
    for scene in sys.argv[1:] or ["default", "fig3_box_known_to_human", "fig4_wall_unknown_to_human"]:
        print(json.dumps(static_bound(scene)))
