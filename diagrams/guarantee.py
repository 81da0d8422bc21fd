"""Which U^h the robot can certify for a scenario, before a run and along it
(the summary's ``guarantee`` entry, ``cotransport check``).

The filter's guarantee (``docs/safety.md``) holds for a human within U^h when
the robot out-brakes it on every axis with the filter's rows feasible: the
filter's ``certified_scale(task, limits)``, the largest ``lam`` with
``lam U^h`` certified for what the arm delivers (``arm.limits``). For the
idealised arm that is a property of the wrench boxes alone (U^r against
``lam U^h``). An arm whose joints certify less (the UR5e as a plant)
delivers only what its rated joint torques allow at each posture
(:mod:`cotransport.systems.arm.capability`): the largest ``lam`` at which it
holds its brake against ``lam U^h`` at every posture checked along the way
and in the region its filter keeps the object in. The certified U^h is
``lam U^h`` (rounded down); the scene is *covered* when ``lam >= 1``.

The entry before the run is kept on disk (``cotransport/cache.py``), by a
digest of the task, the filter's and the arm's configs and U^h.
"""

from __future__ import annotations

import dataclasses as dc

import numpy as np

from cotransport.cache import DiskStore, content_digest, outside_source
from cotransport.diagrams.settings import arm_limits, transport_task
from cotransport.systems.arm import JOINT_NAMES, TORQUE_LIMITS_NM, TORQUE_RESERVE
from cotransport.systems.interfaces import ArmLimits
from cotransport.systems.model import STATE_NAMES


# The entries of guarantee(), by the content that decides them.
GUARANTEES = DiskStore("guarantee")


def guarantee(scenario) -> dict:
    """The summary's ``guarantee`` entry, before the run (see the module doc):
    a new dict at each call."""
    safety, arm = scenario.controller.safety_filter, scenario.robot.arm
    task = transport_task(scenario)
    outside = outside_source(safety, arm)
    if outside is None:  # a variant whose code cannot be read: not kept
        return _guarantee(scenario, task)
    o = task.obstacles
    key = content_digest(dc.replace(task, obstacles=None), o.all, o.workspace_lower, o.workspace_upper, safety, arm,
                         safety.name, arm.name, scenario.human.force_limit_N, scenario.human.torque_limit_Nm, outside)
    return GUARANTEES.fetch(key, lambda: _guarantee(scenario, task))


def _guarantee(scenario, task) -> dict:
    safety, arm = scenario.controller.safety_filter, scenario.robot.arm
    Fh, Th = scenario.human.force_limit_N, scenario.human.torque_limit_Nm
    entry = {"arm": arm.name, "filter": safety.name, "scenario_human_force_N": Fh, "scenario_human_torque_Nm": Th}
    if safety.certified_scale(task, ArmLimits()) <= 0.0:
        entry.update(covered=False, certified_human_force_N=0.0, certified_human_torque_Nm=0.0, scale=0.0,
                     reason=f"the safety filter '{safety.name}' with these settings certifies no human force "
                            f"(the paper's literal controller: none; the barrier: not with guard_workspace false)")
        return entry
    limits = arm_limits(scenario, task)
    if limits.unmodelled is not None:
        entry.update(covered=False, certified_human_force_N=0.0, certified_human_torque_Nm=0.0, scale=0.0,
                     reason=limits.unmodelled)
        return entry
    scale = safety.certified_scale(task, limits)
    if limits.joints is None:
        entry.update(scale=round(float(scale), 4))
        reason = ("U^r out-brakes U^h on every axis" if scale >= 1.0 else
                  f"U^r out-brakes only {scale:.2f} of U^h with the filter's rows feasible")
    else:
        scale, reason = _joints_reason(entry, limits, scale)
    # Rounded down, so that a scenario given the certified values is covered.
    entry.update(covered=bool(scale >= 1.0), certified_human_force_N=float(np.floor(scale * Fh * 100) / 100),
                 certified_human_torque_Nm=float(np.floor(scale * Th * 1000) / 1000), reason=reason)
    return entry


def _joints_reason(entry: dict, limits: ArmLimits, scale: float) -> tuple:
    """(scale, reason) for an arm whose joints certify: the postures checked,
    the region and the scale at the start posture in ``entry``, and what sets
    the scale."""
    capability = limits.joints.along_the_way()
    entry.update(scale=round(float(scale), 4), poses_checked=capability.poses,
                 region_m=[np.round(b, 3).tolist() for b in capability.region],
                 binding_joint=JOINT_NAMES[capability.joint] if capability.joint >= 0 else None)
    if capability.at_start is not None:
        entry["start_scale"] = round(float(capability.at_start), 4)
    where, joint = np.round(capability.where, 3).tolist(), capability.joint
    if capability.reason:
        return min(scale, 0.0), capability.reason
    if scale >= 1.0:
        return scale, (f"the UR5e holds U^h at every one of {capability.poses} postures along the routes and in "
                       f"the region (the least margin at {where}, {JOINT_NAMES[joint]})")
    return scale, (f"at {where} the {JOINT_NAMES[joint]} joint's rated {TORQUE_LIMITS_NM[joint]:.0f} N·m hold only "
                   f"{capability.scale:.2f} of U^h with the filter's net wrench at {limits.joints.brake_ratio - 1:.2g} "
                   f"times that (the arm's and the object's weight, the human's push through the grasp, the net "
                   f"wrench accelerating arm and object, the velocity terms over the filter's speed box; "
                   f"{100 * TORQUE_RESERVE:.0f} % kept for the servo)")


def run_guarantee(scenario, log: dict) -> dict:
    """:func:`guarantee` with what the run showed: the share of its periods
    the filter held a certificate, and with an arm whose joints certify the
    least certified scale over the postures the run took."""
    entry = guarantee(scenario)
    if "safety_feasible" in log:
        feasible = np.nan_to_num(log["safety_feasible"], nan=0.0)
        entry["certified_fraction"] = round(float(np.mean(feasible > 0.5)), 4) if len(feasible) else None
    joints = arm_limits(scenario).joints
    if joints is not None and "q1" in log and entry["scale"] > 0:
        q = np.column_stack([log[f"q{i}"] for i in range(1, 7)])
        S = np.column_stack([log[n] for n in STATE_NAMES])
        entry["run_scale"] = round(joints.at_postures(q, S), 4)
        entry["run_within_certified"] = bool(entry["run_scale"] >= min(entry["scale"], 1.0) - 1e-3)
    return entry
