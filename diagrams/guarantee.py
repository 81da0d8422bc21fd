"""Which U^h the robot can certify for a scenario, before a run and along it
(the summary's ``guarantee`` entry, ``cotransport check``).

The filter's guarantee (``docs/safety.md``) holds for a human within U^h when
the robot out-brakes it on every axis with the filter's rows feasible. For the
kinematic arm that is a property of the wrench boxes alone: the filter's
``certified_scale(task)``, the largest ``lam`` with ``lam U^h`` certified
against U^r. The UR5e as a plant delivers
only what its rated joint torques allow at each posture
(:mod:`cotransport.systems.arm.capability`): the largest ``lam`` at which it
holds its brake against ``lam U^h`` at every posture checked along the way
and in the region its filter keeps the object in. The certified U^h is
``lam U^h`` (rounded down); the scene is *covered* when ``lam >= 1``.
"""

from __future__ import annotations

import numpy as np

from cotransport.diagrams.settings import transport_task
from cotransport.systems.arm import JOINT_NAMES, TORQUE_LIMITS_NM, TORQUE_RESERVE, certify


def guarantee(scenario) -> dict:
    """The summary's ``guarantee`` entry, before the run (see the module doc)."""
    safety, arm = scenario.controller.safety_filter, scenario.robot.arm
    Fh, Th = scenario.human.force_limit_N, scenario.human.torque_limit_Nm
    entry = {"arm": arm.name, "filter": safety.name, "scenario_human_force_N": Fh, "scenario_human_torque_Nm": Th}
    task = transport_task(scenario)
    if safety.certified_scale(task) <= 0.0:
        entry.update(covered=False, certified_human_force_N=0.0, certified_human_torque_Nm=0.0, scale=0.0,
                     reason=f"the safety filter '{safety.name}' with these settings certifies no human force "
                            f"(the paper's literal controller: none; the barrier: not with guard_workspace false)")
        return entry
    if arm.name == "dynamic":
        capability = certify(task, arm.brake_ratio, arm.filter_max_tilt_rad)
        scale = arm.filter_scale(task, safety)
        if capability.scale >= 1.0 and scale >= 1.0:
            scale = capability.scale
        entry.update(scale=round(float(scale), 4), poses_checked=capability.poses,
                     region_m=[np.round(b, 3).tolist() for b in capability.region])
        where, joint = np.round(capability.where, 3).tolist(), capability.joint
        if capability.reason:
            reason, scale = capability.reason, min(scale, 0.0)
        elif scale >= 1.0:
            reason = (f"the UR5e holds its brake against U^h at every one of {capability.poses} postures along "
                      f"the routes and in the region (the least margin at {where}, {JOINT_NAMES[joint]})")
        else:
            reason = (f"at {where} the {JOINT_NAMES[joint]} joint's rated {TORQUE_LIMITS_NM[joint]:.0f} N·m hold "
                      f"a brake of {arm.brake_ratio:g} times the human against only {capability.scale:.2f} of "
                      f"U^h (the arm's and the object's weight, the arm accelerated by the human, the brake "
                      f"through the grasp; {100 * TORQUE_RESERVE:.0f} % kept in reserve)")
    else:
        scale = safety.certified_scale(task)
        entry.update(scale=round(float(scale), 4))
        reason = ("U^r out-brakes U^h on every axis" if scale >= 1.0 else
                  f"U^r out-brakes only {scale:.2f} of U^h with the filter's rows feasible")

    # Rounded down, so that a scenario given the certified values is covered.
    entry.update(covered=bool(scale >= 1.0), certified_human_force_N=float(np.floor(scale * Fh * 100) / 100),
                 certified_human_torque_Nm=float(np.floor(scale * Th * 1000) / 1000), reason=reason)
    return entry


def run_guarantee(scenario, log: dict) -> dict:
    """:func:`guarantee` with what the run showed: the share of its periods
    the filter held a certificate, and with the dynamic arm the least
    certified scale over the postures the run took."""
    entry = guarantee(scenario)
    if "safety_feasible" in log:
        feasible = np.nan_to_num(log["safety_feasible"], nan=0.0)
        entry["certified_fraction"] = round(float(np.mean(feasible > 0.5)), 4) if len(feasible) else None
    if entry["arm"] == "dynamic" and "q1" in log and entry["scale"] > 0:
        entry["run_scale"] = round(_run_scale(scenario, log), 4)
        entry["run_within_certified"] = bool(entry["run_scale"] >= min(entry["scale"], 1.0) - 1e-3)
    return entry


def _run_scale(scenario, log: dict) -> float:
    """The least certified scale over the postures the run logged."""
    from cotransport.systems.model import STATE_NAMES
    from cotransport.systems.arm import certified_scale, torque_map
    from cotransport.systems.arm import make_arm_plant, weight_shares
    task = transport_task(scenario)
    model, _, body = make_arm_plant(task.mount, task.params, 0.0)
    context = model.CreateDefaultContext()
    _, human_share = weight_shares(task.mount.grasp_offset_O, task.human_grasp_O)
    q = np.column_stack([log[f"q{i}"] for i in range(1, 7)])
    S = np.column_stack([log[n] for n in STATE_NAMES])
    least = np.inf
    for qk, Sk in zip(q, S):
        if np.all(np.isfinite(qk)) and np.all(np.isfinite(Sk)):
            m = torque_map(model, context, body, qk, Sk, task.params.mass, task.params.inertia_diagonal,
                           task.human_grasp_O, human_share)
            least = min(least, certified_scale(m, task.u_r_max, task.u_h_max, scenario.robot.arm.brake_ratio))
    return float(least)
