"""What the UR5e can deliver at a posture: the joint torques of the admittance
controller as an affine map of the robot's wrench command and the human's
wrench, and the largest fraction of (U^r, U^h) it holds within its rated
torques.

Under :class:`~cotransport.systems.arm.admittance.Ur5eAdmittanceController` the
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

from cotransport.cache import content_digest
from cotransport.systems.arm.plant import GRAVITY_W, make_arm_plant, weight_shares
from cotransport.systems.arm.ur5e import TORQUE_LIMITS_NM, check_reachable, object_pose, plant_for, solve_grasp_ik
from cotransport.systems.interfaces import Capability
from cotransport.systems.model import rotation_matrix_WB, route_over_boxes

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
    arm-and-object model of :func:`~cotransport.systems.arm.admittance.make_arm_plant`."""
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


# ----------------------------------------------------------------------------
# Along the way: where the object is taken, and the region the filter keeps it in
# ----------------------------------------------------------------------------

ROUTE_SPACING_M = 0.02  # the routes are sampled this finely
ROUTE_MARGIN_M = 0.05  # the routes' clearance from the boxes (the planner's 20 mm + 30 mm)
REGION_MARGINS_M = (0.05, 0.02, 0.0)  # the certified region: the routes' box grown by the first that the arm reaches
JOINT_NAMES = ("shoulder pan", "shoulder lift", "elbow", "wrist 1", "wrist 2", "wrist 3")


def route_states(task, spacing: float = ROUTE_SPACING_M) -> np.ndarray:
    """Object states (at rest) along the straight way, the route over the
    boxes the robot knows and the route over those the human knows, start to
    target, every ``spacing`` m, the attitude interpolated."""
    start, target = task.start, task.target
    half = task.half_size
    lower, upper = task.obstacles.workspace_lower, task.obstacles.workspace_upper
    z_range = (lower[2] + half[2], upper[2] - half[2]) if lower is not None else (-np.inf, np.inf)
    routes = [np.array([start[0:3], target[0:3]])]
    for who in ("robot", "human"):
        boxes = [o for o in task.obstacles.known_to(who).all if o.kind == "box"]
        if boxes:
            routes.append(route_over_boxes(start[0:3], target[0:3], boxes, half, margin=ROUTE_MARGIN_M,
                                           z_range=z_range))
    states = []
    for route in routes:
        lengths = np.linalg.norm(np.diff(route, axis=0), axis=1)
        total, along = max(float(np.sum(lengths)), 1e-9), 0.0
        for a, b, length in zip(route[:-1], route[1:], lengths):
            for t in np.linspace(0.0, 1.0, max(2, int(np.ceil(length / spacing)) + 1)):
                S = np.zeros(12)
                S[0:3] = a + t * (b - a)
                S[3:6] = start[3:6] + (along + t * length) / total * (target[3:6] - start[3:6])
                states.append(S)
            along += length
    return np.array(states)


def _corners(lower, upper) -> np.ndarray:
    return np.array([[x, y, z] for x in (lower[0], upper[0]) for y in (lower[1], upper[1])
                     for z in (lower[2], upper[2])])


def certification_states(task, max_tilt: float) -> tuple:
    """(states, region, reason): the route states, and the region the filter
    will keep the object's centre in (the routes' box grown by the largest of
    REGION_MARGINS_M whose corners the UR5e reaches, within the workspace),
    with its corners and centre at the start's and target's attitudes, each
    also tilted by ``max_tilt`` about the world x and y axes."""
    route = route_states(task)
    reason = ""
    for margin in REGION_MARGINS_M:
        lower, upper = route[:, 0:3].min(axis=0) - margin, route[:, 0:3].max(axis=0) + margin
        if task.obstacles.workspace_lower is not None:
            lower = np.maximum(lower, task.obstacles.workspace_lower + task.half_size)
            upper = np.minimum(upper, task.obstacles.workspace_upper - task.half_size)
        extra = []
        for attitude in (task.start[3:6], task.target[3:6]):
            for p in np.vstack([_corners(lower, upper), 0.5 * (lower + upper)]):
                for tilt in (np.zeros(3), [max_tilt, 0, 0], [-max_tilt, 0, 0], [0, max_tilt, 0], [0, -max_tilt, 0]):
                    S = np.zeros(12)
                    S[0:3], S[3:6] = p, np.asarray(attitude) + np.asarray(tilt, float)
                    extra.append(S)
        unreachable = [S for S in extra if check_reachable(task.mount, S) is not None]
        if not unreachable:
            return np.vstack([route, np.array(extra)]), (lower, upper), ""
        reason = (f"{len(unreachable)} of the postures at the corners of the routes' own box (tilted by up to "
                  f"{max_tilt} rad) are out of the UR5e's reach: no region around the routes is certified")
    return route, (route[:, 0:3].min(axis=0), route[:, 0:3].max(axis=0)), reason


def certify(task, brake_ratio: float, max_tilt: float) -> Capability:
    """The UR5e's least certified scale over :func:`certification_states`
    (a few hundred inverse kinematics: :class:`CapabilityCache` keeps it)."""
    states, region, reason = certification_states(task, max_tilt)
    model, _, body = make_arm_plant(task.mount, task.params, 0.0)
    context = model.CreateDefaultContext()
    ik_plant = plant_for(task.mount)
    _, human_share = weight_shares(task.mount.grasp_offset_O, task.human_grasp_O)
    best = (np.inf, -1, np.zeros(3))
    q = None
    for S in states:
        q, position_error, _ = solve_grasp_ik(ik_plant, object_pose(S) @ task.mount.X_OG, q_seed=q)
        m = torque_map(model, context, body, q, S, task.params.mass, task.params.inertia_diagonal,
                       task.human_grasp_O, human_share)
        lam = certified_scale(m, task.u_r_max, task.u_h_max, brake_ratio)
        if lam < best[0]:
            best = (lam, binding_joint(m, task.u_r_max, task.u_h_max, brake_ratio, lam), S[0:3].copy())
    return Capability(scale=float(best[0]), joint=best[1], where=best[2], poses=len(states), region=region,
                      reason=reason)


def _encoded(c: Capability) -> dict:
    """A capability as JSON (floats exactly: JSON keeps their repr)."""
    return {"scale": float(c.scale), "joint": int(c.joint), "where": [float(v) for v in c.where], "poses": int(c.poses),
            "region": [[float(v) for v in bound] for bound in c.region], "reason": str(c.reason)}


def _decoded(d: dict) -> Capability:
    lower, upper = (np.array(bound, float) for bound in d["region"])
    if np.shape(d["where"]) != (3,) or lower.shape != (3,) or upper.shape != (3,):
        raise ValueError("not a capability")
    return Capability(scale=float(d["scale"]), joint=int(d["joint"]), where=np.array(d["where"], float),
                      poses=int(d["poses"]), region=(lower, upper), reason=str(d["reason"]))


class CapabilityCache:
    """What the UR5e certified (:func:`certify`), kept by the content that
    decides it (:meth:`key`): one per process (the builder's and the
    guarantee's, ``diagrams/settings.py``), in memory and, given a ``store``
    (a ``cotransport.cache.DiskStore``), on disk for other processes."""

    def __init__(self, store=None):
        self.store = store
        self._found: dict[str, Capability] = {}

    @staticmethod
    def key(task, brake_ratio: float, max_tilt: float) -> str:
        """A digest of what decides the capability: the start, the target,
        the object, the wrench boxes, the mount and the grasps, every
        obstacle, the workspace, the brake ratio and the tilt."""
        o = task.obstacles
        return content_digest(task.start, task.target, task.half_size, task.u_r_max, task.u_h_max, task.params,
                              task.mount, task.human_grasp_O,
                              [(b.name, b.kind, b.known_by, b.center, b.half_size, b.point, b.normal) for b in o.all],
                              o.workspace_lower, o.workspace_upper, brake_ratio, max_tilt)

    def certified(self, task, brake_ratio: float, max_tilt: float) -> Capability:
        key = self.key(task, brake_ratio, max_tilt)
        if key not in self._found:
            if self.store is None:
                self._found[key] = certify(task, brake_ratio, max_tilt)
            else:
                self._found[key] = self.store.fetch(key, lambda: _encoded(certify(task, brake_ratio, max_tilt)),
                                                    _decoded)
        return self._found[key]

    def forget(self) -> None:
        """Drop what this process holds in memory (a store keeps its files)."""
        self._found.clear()
        if self.store is not None:
            self.store.forget()

    def __len__(self) -> int:
        return len(self._found)


class Ur5eCapability:
    """What the UR5e's joints can brake in a task (a ``JointCapability``):
    along the way (:func:`certify`, through ``cache``) and at given postures."""

    def __init__(self, task, brake_ratio: float, max_tilt: float, cache: CapabilityCache):
        self.task, self.brake_ratio, self.max_tilt, self._cache = task, brake_ratio, max_tilt, cache

    def along_the_way(self) -> Capability:
        return self._cache.certified(self.task, self.brake_ratio, self.max_tilt)

    def at_postures(self, q: np.ndarray, S: np.ndarray) -> float:
        """The least certified scale over the postures (q (n, 6), S (n, 12);
        rows with a NaN are skipped); inf for none."""
        task = self.task
        model, _, body = make_arm_plant(task.mount, task.params, 0.0)
        context = model.CreateDefaultContext()
        _, human_share = weight_shares(task.mount.grasp_offset_O, task.human_grasp_O)
        least = np.inf
        for qk, Sk in zip(q, S):
            if np.all(np.isfinite(qk)) and np.all(np.isfinite(Sk)):
                m = torque_map(model, context, body, qk, Sk, task.params.mass, task.params.inertia_diagonal,
                               task.human_grasp_O, human_share)
                least = min(least, certified_scale(m, task.u_r_max, task.u_h_max, self.brake_ratio))
        return float(least)
