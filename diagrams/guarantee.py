"""Which U^h the robot can certify for a scenario, before a run and along it
(the summary's ``guarantee`` entry, ``cotransport check``).

The filter's guarantee (``docs/safety.md``) holds for a human within U^h when
the robot out-brakes it on every axis with the filter's rows feasible. For the
kinematic arm that is a property of the wrench boxes alone. The UR5e as a
plant delivers only what its rated joint torques allow at each posture
(:mod:`cotransport.systems.ur5e_capability`): along the postures the object
is taken through (the robot's and the human's routes between start and target,
sampled every 2 cm, each held by the grasp's inverse kinematics) the largest
scale ``lam`` with every command in ``lam U^r`` against every human in
``lam U^h`` within the torques. The certified U^h is ``lam U^h``; the scene is
*covered* when ``lam >= 1``.
"""

from __future__ import annotations

import dataclasses as dc
import functools

import numpy as np

from cotransport.diagrams.settings import (barrier_settings, half_size, human_wrench_limits, mpc_settings,
                                           obstacle_set, robot_wrench_limits, ur5e_mount)
from cotransport.systems.certificate import make_axes, speed_requirement
from cotransport.systems.obstacles import route_over_boxes
from cotransport.systems.safety import PHI_MAX_RAD
from cotransport.systems.ur5e import TORQUE_LIMITS_NM
from cotransport.systems.ur5e_capability import TORQUE_RESERVE

ROUTE_SPACING_M = 0.02
JOINT_NAMES = ("shoulder pan", "shoulder lift", "elbow", "wrist 1", "wrist 2", "wrist 3")


def dynamic_wrench_limits(scenario, scale: float) -> tuple:
    """(U^r, U^h) of the dynamic arm's filter at ``scale``: scale U^h, and the
    brake ``robot.arm.brake_ratio`` times that (at most U^r)."""
    u_h = scale * human_wrench_limits(scenario)
    return np.minimum(robot_wrench_limits(scenario), scenario.robot.arm.brake_ratio * u_h), u_h


def filter_scale_ok(scenario, scale: float, time_step: float) -> bool:
    """Whether the dynamic arm's filter's rows are feasible at ``scale`` at the given period."""
    s = barrier_settings(scenario)
    u_r, u_h = dynamic_wrench_limits(scenario, scale)
    axes = make_axes(s.mass, s.inertia_diagonal, s.gravity_W, u_r, u_h, time_step, s.max_speed,
                     scenario.robot.arm.filter_max_angular_speed_rad_per_s, PHI_MAX_RAD)
    return _axes_ok(axes)


def dynamic_filter_scale(scenario) -> float:
    """The scale the dynamic arm's filter runs with: the torque-certified one
    (at most 1), lowered by 5 % steps until the filter's rows are feasible."""
    lam = min(dynamic_scale(scenario)[0], 1.0)
    period = scenario.robot.arm.admittance_period_s
    while lam > 1e-3 and not filter_scale_ok(scenario, lam, period):
        lam *= 0.95
    return lam if lam > 1e-3 else 0.0


def _axes_ok(axes) -> bool:
    needed = speed_requirement(axes)
    return bool(np.all(axes.certified()) and np.all(needed <= axes.speed + 1e-12)
                and np.all(axes.min_width[3:6] * 1.05 / 2 <= PHI_MAX_RAD))


def kinematic_scale(scenario) -> float:
    """The largest lam such that U^r out-brakes lam U^h with the filter's rows
    feasible (bisection to 0.1 %)."""
    s = barrier_settings(scenario)

    def ok(lam):
        axes = make_axes(s.mass, s.inertia_diagonal, s.gravity_W, s.u_r_max, s.u_h_max * lam, s.time_step,
                         s.max_speed, s.max_angular_speed, PHI_MAX_RAD)
        return _axes_ok(axes)
    if not ok(1e-6):
        return 0.0
    low, high = 1e-6, 1.0
    while ok(high):
        low, high = high, 2 * high
        if high > 1e3:
            return high
    for _ in range(12):  # to 0.03 %
        middle = 0.5 * (low + high)
        low, high = (middle, high) if ok(middle) else (low, middle)
    return low


def route_states(scenario, spacing: float = ROUTE_SPACING_M) -> np.ndarray:
    """Object states (at rest) along the robot's route over the boxes it knows,
    the human's over the boxes it sees, and the straight way, start to
    target, every ``spacing`` m, the attitude interpolated."""
    start, target = scenario.start_state, scenario.target_state
    routes = [np.array([start[0:3], target[0:3]])]
    robot = mpc_settings(scenario).route
    if robot is not None:
        routes.append(np.vstack([start[0:3], robot]))
    seen = [o for o in obstacle_set(scenario).known_to("human").all if o.kind == "box"]
    if seen:
        lower, upper = np.asarray(scenario.workspace.lower), np.asarray(scenario.workspace.upper)
        half = half_size(scenario)
        routes.append(route_over_boxes(start[0:3], target[0:3], seen, half, margin=0.05,
                                       z_range=(lower[2] + half[2], upper[2] - half[2])))
    states = []
    for route in routes:
        lengths = np.linalg.norm(np.diff(route, axis=0), axis=1)
        total = max(float(np.sum(lengths)), 1e-9)
        along = 0.0
        for a, b, length in zip(route[:-1], route[1:], lengths):
            for t in np.linspace(0.0, 1.0, max(2, int(np.ceil(length / spacing)) + 1)):
                S = np.zeros(12)
                S[0:3] = a + t * (b - a)
                fraction = (along + t * length) / total
                S[3:6] = start[3:6] + fraction * (target[3:6] - start[3:6])
                states.append(S)
            along += length
    return np.array(states)


_CACHE: dict = {}


def dynamic_scale(scenario):
    """(lam, binding joint, state where it binds, poses checked) of the UR5e
    as a plant along :func:`route_states` (cached per scenario: the human's
    model does not enter)."""
    from pydrake.common.yaml import yaml_dump_typed
    from cotransport.systems.humans import BlendedHumanConfig
    key = yaml_dump_typed(dc.replace(scenario, human=dc.replace(scenario.human, model=BlendedHumanConfig())))
    if key not in _CACHE:
        _CACHE[key] = _dynamic_scale(scenario)
    return _CACHE[key]


def _dynamic_scale(scenario):
    from cotransport.diagrams.settings import rigid_body_parameters
    from cotransport.systems.ur5e import solve_grasp_ik, _plant_for, object_pose
    from cotransport.systems.ur5e_capability import binding_joint, certified_scale, torque_map
    from cotransport.systems.ur5e_dynamic import make_arm_plant, weight_shares
    mount = ur5e_mount(scenario)
    model, _, body = make_arm_plant(mount, rigid_body_parameters(scenario), scenario.robot.arm, time_step=0.0)
    context = model.CreateDefaultContext()
    ik_plant = _plant_for(mount)
    _, human_share = weight_shares(scenario.robot.grasp_offset_O, scenario.human.grasp_offset_O)
    u_r, u_h = robot_wrench_limits(scenario), human_wrench_limits(scenario)
    best = (np.inf, -1, None)
    q = None
    states = route_states(scenario)
    for S in states:
        q, _, _ = solve_grasp_ik(ik_plant, object_pose(S) @ mount.X_OG, q_seed=q)
        m = torque_map(model, context, body, q, S, scenario.object.mass, scenario.object.inertia_diagonal(),
                       scenario.human.grasp_offset_O, human_share)
        lam = certified_scale(m, u_r, u_h, scenario.robot.arm.brake_ratio)
        if lam < best[0]:
            best = (lam, binding_joint(m, u_r, u_h, scenario.robot.arm.brake_ratio, lam), S[0:3].copy())
    return best[0], best[1], best[2], len(states)


def guarantee(scenario) -> dict:
    """The summary's ``guarantee`` entry, before the run (see the module doc)."""
    safety = scenario.controller.safety_filter
    arm = scenario.robot.arm.name
    Fh, Th = scenario.human.force_limit_N, scenario.human.torque_limit_Nm
    entry = {"arm": arm, "filter": safety.name, "scenario_human_force_N": Fh, "scenario_human_torque_Nm": Th}
    if safety.name == "none":
        entry.update(covered=False, certified_human_force_N=0.0, certified_human_torque_Nm=0.0,
                     reason="no safety filter: the paper's literal controller guarantees nothing against U^h")
        return entry
    if arm == "dynamic":
        lam_torque, joint, where, poses = dynamic_scale(scenario)
        period = scenario.robot.arm.admittance_period_s
        lam_reported = lam_torque if lam_torque >= 1.0 and filter_scale_ok(scenario, 1.0, period) \
            else dynamic_filter_scale(scenario)
        entry.update(scale=round(float(lam_reported), 4), poses_checked=poses)
        if lam_reported >= 1.0:
            reason = (f"the UR5e holds U^r against U^h at every one of {poses} postures along the routes "
                      f"(the least margin at {np.round(where, 3).tolist()}, {JOINT_NAMES[joint]})")
        else:
            reason = (f"at {np.round(where, 3).tolist()} the {JOINT_NAMES[joint]} joint's rated "
                      f"{TORQUE_LIMITS_NM[joint]:.0f} N·m hold a brake of {scenario.robot.arm.brake_ratio:g} "
                      f"times the human against only {lam_torque:.2f} of U^h (the arm's and the object's "
                      f"weight, the arm accelerated by the human, the brake through the grasp; "
                      f"{100 * TORQUE_RESERVE:.0f} % kept in reserve)")
    else:
        lam_reported = kinematic_scale(scenario)
        entry.update(scale=round(float(lam_reported), 4))
        reason = ("U^r out-brakes U^h on every axis" if lam_reported >= 1.0 else
                  f"U^r out-brakes only {lam_reported:.2f} of U^h with the filter's rows feasible")
    # Rounded down, so that a scenario given the certified values is covered.
    entry.update(covered=bool(lam_reported >= 1.0), certified_human_force_N=np.floor(lam_reported * Fh * 100) / 100,
                 certified_human_torque_Nm=np.floor(lam_reported * Th * 1000) / 1000, reason=reason)
    return entry


def run_guarantee(scenario, log: dict) -> dict:
    """:func:`guarantee` with what the run showed: the share of its periods
    the filter held a certificate, and with the dynamic arm the certified
    scale along the postures the run took and the largest tracking error
    (the real object's distance from the admittance's certified one)."""
    entry = guarantee(scenario)
    if "safety_feasible" in log:
        feasible = np.nan_to_num(log["safety_feasible"], nan=0.0)
        entry["certified_fraction"] = round(float(np.mean(feasible > 0.5)), 4) if len(feasible) else None
    if entry["arm"] == "dynamic" and "q1" in log and entry["filter"] != "none":
        entry["run_scale"] = round(_run_scale(scenario, log), 4)
        entry["run_within_certified"] = bool(entry["run_scale"] >= min(entry["scale"], 1.0) - 1e-3)
    return entry


def _run_scale(scenario, log: dict) -> float:
    """The least certified scale over the postures the run logged."""
    from cotransport.diagrams.settings import rigid_body_parameters
    from cotransport.systems.object_dynamics import STATE_NAMES
    from cotransport.systems.ur5e_capability import certified_scale, torque_map
    from cotransport.systems.ur5e_dynamic import make_arm_plant, weight_shares
    model, _, body = make_arm_plant(ur5e_mount(scenario), rigid_body_parameters(scenario), scenario.robot.arm,
                                    time_step=0.0)
    context = model.CreateDefaultContext()
    _, human_share = weight_shares(scenario.robot.grasp_offset_O, scenario.human.grasp_offset_O)
    u_r, u_h = robot_wrench_limits(scenario), human_wrench_limits(scenario)
    q = np.column_stack([log[f"q{i}"] for i in range(1, 7)])
    S = np.column_stack([log[n] for n in STATE_NAMES])
    least = np.inf
    for qk, Sk in zip(q, S):
        if np.all(np.isfinite(qk)) and np.all(np.isfinite(Sk)):
            m = torque_map(model, context, body, qk, Sk, scenario.object.mass, scenario.object.inertia_diagonal(),
                           scenario.human.grasp_offset_O, human_share)
            least = min(least, certified_scale(m, u_r, u_h, scenario.robot.arm.brake_ratio))
    return float(least)
