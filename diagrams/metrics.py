"""What a run measured: the summary of its log (``summary.json``), every
entry of it made here from the log's columns (``diagrams/run.py``).

Every key is listed in the README. Collisions, clearances, the workspace
and the speed come from one measure, the exact signed distance at the fine
state log's rate and between its samples where a contact could hide
(:mod:`cotransport.diagrams.clearance`); ``safety_property`` is the
falsifier's property on the run (``docs/falsification.md``).
"""

from __future__ import annotations

import math

import numpy as np

from cotransport.diagrams.clearance import (COLLISION_M, RunGeometry, measure_run, property_signals, robustness,
                                            violated_terms)
from cotransport.diagrams.settings import half_size, obstacle_set
from cotransport.systems.arbiter import MODE_RELEASED, MODE_SAFE_STOP
from cotransport.systems.arm import PROTECTIVE_STOP, SPEED_LIMIT_RAD_PER_S, TORQUE_LIMITS_NM, TRACKING_STATUS
from cotransport.systems.model import STATE_NAMES, route_over_boxes

INTERVENING_FORCE_N = 30.0  # Table II's "intervening force" threshold
CANNOT_FOLLOW = (1, 2, 3, 4)  # the arm's tracking status codes that count as not following (TRACKING_STATUS)
STALL_CAUSES = ("mutual hold before a robot-known obstacle", "bracing against a human-known obstacle",
                "route waypoint", "other")
_STALL_WINDOW_S = 1.0  # a stall is judged from the run's last second


def finite_or_none(x):
    """A float, or None for None, NaN and infinities (JSON has neither)."""
    if x is None:
        return None
    x = float(x)
    return x if math.isfinite(x) else None


def intervals(times, mask, step) -> list:
    """The [start, end] times (s, 3 decimals) of the runs of true ``mask``
    rows, a row standing for the period ``step`` after its time."""
    out, start = [], None
    for t, m in zip(times, mask):
        if m and start is None:
            start = t
        if not m and start is not None:
            out.append([round(float(start), 3), round(float(t), 3)])
            start = None
    if start is not None:
        out.append([round(float(start), 3), round(float(times[-1] + step), 3)])
    return out


def filter_active(log: dict) -> np.ndarray:
    """Per log row, whether the safety filter changed the policy's wrench
    (``safety_active``; never without the filter's status)."""
    if "safety_active" not in log:
        return np.zeros(len(log["time"]), bool)
    return np.nan_to_num(log["safety_active"]) > 0.5


def stall_cause(scenario, log: dict) -> str:
    """Why a stalled run stood still, from its last second (the first that applies):

    * the robot held the object near an obstacle it knows (within d_thr, with
      the safe stop or the safety layer acting) while the pair pushed on;
    * the human braced against an obstacle it sees (within its bracing
      distance plus 3 cm);
    * the plan was still tracking a route waypoint, not the target;
    * other.
    """
    times = log["time"]
    last = times >= times[-1] - _STALL_WINDOW_S - 1e-9
    holding = (np.nan_to_num(log.get("mode", np.zeros(len(times)))[last]) == MODE_SAFE_STOP) | \
        filter_active(log)[last]
    near_known = np.nan_to_num(log.get("clearance_robot_m", np.full(len(times), np.inf))[last],
                               nan=np.inf, posinf=np.inf) <= scenario.controller.arbiter.d_thr
    if np.mean(holding & near_known) > 0.5:
        return STALL_CAUSES[0]
    seen = np.nan_to_num(log.get("human_nearest_seen_obstacle_m", np.full(len(times), np.inf))[last],
                         nan=np.inf, posinf=np.inf)
    bracing = scenario.human.model.bracing_distance_m
    if bracing > 0 and np.mean(seen <= bracing + 0.03) > 0.5:
        return STALL_CAUSES[1]
    if np.mean(np.nan_to_num(log.get("mpc_waypoints_ahead", np.zeros(len(times)))[last]) > 0) > 0.5:
        return STALL_CAUSES[2]
    return STALL_CAUSES[3]


def way_is_free(scenario, position) -> bool:
    """Whether the object, moved straight from ``position`` (its centre, m, W)
    to the target, would sweep its axis-aligned bounding box through no box
    that either side knows (walls and the workspace are convex: never in the
    way of a target inside them)."""
    boxes = [o for o in obstacle_set(scenario).all if o.kind == "box"]
    route = route_over_boxes(np.asarray(position, float), np.asarray(scenario.target.xyz, float), boxes,
                             half_size(scenario), margin=0.0, z_range=(-np.inf, np.inf))
    return len(route) == 2


def at_target(scenario, S) -> bool:
    """Whether S (12) is at the target and at rest (``simulation.target_*``)."""
    x, y, z, _, _, _, vx, vy, vz = np.asarray(S, float).tolist()[0:9]
    return arrived(scenario.simulation, target_distance(scenario.target.xyz, x, y, z), vx, vy, vz)


def target_distance(target, x, y, z) -> float:
    """How far the centre (x, y, z) is from the target's, m (floats: the run's judge calls it every tick)."""
    gx, gy, gz = target
    return math.sqrt((x - gx) ** 2 + (y - gy) ** 2 + (z - gz) ** 2)


def arrived(simulation, distance: float, vx: float, vy: float, vz: float) -> bool:
    """At the target (within ``target_tolerance_m``) and at rest (the centre's
    speed within ``target_speed_tolerance_m_per_s``)."""
    return distance <= simulation.target_tolerance_m and \
        math.sqrt(vx * vx + vy * vy + vz * vz) <= simulation.target_speed_tolerance_m_per_s


def run_geometry(scenario, log: dict, fine_log: dict | None = None) -> RunGeometry:
    """The run's one measure of clearance (:mod:`~cotransport.diagrams.clearance`),
    on the fine state log if there is one, else on the log's rows."""
    source = fine_log if fine_log is not None and len(fine_log.get("time", ())) else log
    obstacles = obstacle_set(scenario)
    return measure_run(obstacles.all, half_size(scenario), obstacles.workspace_lower, obstacles.workspace_upper,
                       source["time"], np.column_stack([source[n] for n in STATE_NAMES]))


def collisions(geometry: RunGeometry) -> list:
    """Every obstacle the object overlapped (deeper than COLLISION_M): when first, how deep."""
    out = []
    for j, o in enumerate(geometry.obstacles):
        inside = geometry.distances[:, j] < -COLLISION_M
        if np.any(inside):
            out.append({"obstacle": o.name, "known_by": o.known_by,
                        "first_time_s": float(geometry.times[np.argmax(inside)]),
                        "max_penetration_m": float(-geometry.distances[:, j].min())})
    return out


def safety_property(geometry: RunGeometry, time_step: float) -> dict:
    """The falsifier's property on this run (docs/falsification.md): its
    robustness (m, < 0 violated) and the terms it violates."""
    signals = property_signals(geometry, time_step)
    return {"robustness_m": finite_or_none(robustness(signals)), "violated": violated_terms(signals)}


def geometry_summary(scenario, geometry: RunGeometry) -> dict:
    """Collisions, clearances, the workspace and the speed: all from the one measure."""
    found = collisions(geometry)
    speed = geometry.speed[geometry.sampled]
    return {
        "collision_free": not found,
        "collisions": found,
        "min_clearance_robot_known_m": geometry.min_distance("robot"),
        "min_clearance_human_known_m": geometry.min_distance("human"),
        "workspace_violation_m": float(-geometry.workspace.min()) if len(geometry.times) else None,
        "max_speed_m_per_s": finite_or_none(speed.max()) if len(speed) else None,
        "safety_property": safety_property(geometry, scenario.controller.time_step),
    }


def identity_summary(scenario) -> dict:
    return {"scenario": scenario.name, "policy": scenario.controller.policy.name,
            "planner": scenario.controller.planner.name, "human_model": scenario.human.model.name,
            "seed": int(scenario.simulation.seed)}


def task_summary(scenario, log: dict, S: np.ndarray) -> dict:
    """Whether and when the object reached the target."""
    arrived = np.array([at_target(scenario, s) for s in S])
    reached = bool(arrived.any())
    return {"reached_target": reached,
            "time_to_target_s": float(log["time"][np.argmax(arrived)]) if reached else None,
            "final_distance_to_target_m": float(np.linalg.norm(S[-1, 0:3] - np.asarray(scenario.target.xyz)))}


def effort_summary(scenario, log: dict) -> dict:
    """The human's force, the robot's modes and trust (Table II's measures)."""
    Ts = scenario.controller.time_step
    times = log["time"]
    force_norm = np.linalg.norm(np.column_stack([log["uh_Fx"], log["uh_Fy"], log["uh_Fz"]]), axis=1)
    valid = np.isfinite(force_norm)
    mode = np.nan_to_num(log.get("mode", np.zeros(len(times))))
    safe_stop = mode == MODE_SAFE_STOP
    alpha = log.get("alpha", np.ones(len(times)))
    return {
        "peak_human_force_N": float(force_norm[valid].max()) if valid.any() else None,
        "intervening_force_s": float(Ts * np.count_nonzero(force_norm[valid] > INTERVENING_FORCE_N)),
        "safe_stop_s": float(Ts * np.count_nonzero(safe_stop)),
        "safe_stop_intervals_s": intervals(times, safe_stop, Ts),
        "released_s": float(Ts * np.count_nonzero(mode == MODE_RELEASED)),
        "mean_alpha": finite_or_none(np.nanmean(alpha)),
        "min_alpha": finite_or_none(np.nanmin(alpha)),
        "inferred_points": int(np.nan_to_num(log.get("inferred_points", [0])[-1])),
    }


def mpc_summary(log: dict) -> dict:
    """The planner's update times, failures and fallbacks."""
    update = log["mpc_update_ms"][np.isfinite(log["mpc_update_ms"])]
    fallback = np.nan_to_num(log["mpc_fallback"])
    return {
        "update_ms_p50": finite_or_none(np.percentile(update, 50)) if len(update) else None,
        "update_ms_p99": finite_or_none(np.percentile(update, 99)) if len(update) else None,
        "update_ms_max": finite_or_none(update.max()) if len(update) else None,
        "solver_failures": int(np.count_nonzero(np.nan_to_num(log["mpc_solver_success"], nan=1) < 0.5)),
        "fallback_shifted_plan_steps": int(np.count_nonzero(fallback == 1)),
        "fallback_brake_steps": int(np.count_nonzero(fallback == 2)),
    }


def safety_summary(scenario, log: dict) -> dict | None:
    """The ``safety`` entry, from the filter's status (None without it): time
    active and speed-capped, periods without a certificate
    (``infeasible_steps``, on the log's rows), the least physical margin
    left after a worst-case stop, the largest correction."""
    if "safety_feasible" not in log:
        return None
    Ts = scenario.controller.time_step
    return {
        "filter": scenario.controller.safety_filter.name,
        "active_s": float(Ts * np.count_nonzero(filter_active(log))),
        "speed_capped_s": float(Ts * np.count_nonzero(np.nan_to_num(log["safety_speed_capped"]) > 0.5)),
        "infeasible_steps": int(np.count_nonzero(np.nan_to_num(log["safety_feasible"], nan=1) < 0.5)),
        "min_barrier_m": finite_or_none(np.nanmin(log["safety_min_barrier_m"])),
        "max_correction_N": finite_or_none(np.nanmax(log["safety_correction_N"])),
    }


def arm_summary(scenario, log: dict) -> dict | None:
    """The ``arm`` entry, from the joints' columns (None without them): the
    peak torque and joint speed per joint as fractions of the rated limits
    (the torque: the plant's net actuation over every servo step where it
    was measured, ``arm_peak_torque_fraction*``; else the torques the wrench
    would need, at the ticks), the largest tracking error, every interval in
    which the arm could not follow; with the arm's estimate of the human's
    wrench (``uh_est_*``), the time at a torque limit, the tracking error and
    the estimate's error."""
    if "q1" not in log:
        return None
    Ts = scenario.controller.time_step
    if "arm_peak_torque_fraction1" in log:
        peak = np.array([log[f"arm_peak_torque_fraction{i}"][-1] for i in range(1, 7)])
    else:
        tau = np.column_stack([log[f"tau{i}"] for i in range(1, 7)])
        peak = np.nanmax(np.abs(tau), axis=0) / TORQUE_LIMITS_NM
    q = np.column_stack([log[f"q{i}"] for i in range(1, 7)])
    speed = np.abs(np.diff(q, axis=0)) / Ts if len(q) > 1 else np.zeros((1, 6))
    status = np.nan_to_num(log["arm_status"]).astype(int)
    cannot = []
    for code in CANNOT_FOLLOW:
        for interval in intervals(log["time"], status == code, Ts):
            cannot.append({"start_s": interval[0], "end_s": interval[1], "reason": TRACKING_STATUS[code]})
    summary = {
        "model": scenario.robot.arm.name,
        "peak_torque_fraction": [finite_or_none(v) for v in peak],
        "peak_speed_fraction": [finite_or_none(v) for v in np.nanmax(speed, axis=0) / SPEED_LIMIT_RAD_PER_S],
        "max_position_error_m": finite_or_none(np.nanmax(log["arm_position_error_m"])),
        "cannot_follow": sorted(cannot, key=lambda c: c["start_s"]),
    }
    if "uh_est_Fx" in log:
        error = np.column_stack([log[f"uh_est_{n}"] - log[f"uh_{n}"] for n in ("Fx", "Fy", "Fz")])
        # The estimate at a tick is the controller's last (one admittance period old).
        stopped = np.flatnonzero(status == PROTECTIVE_STOP)
        summary.update({
            # When the arm's protective stop came (the run ends there), or None.
            "protective_stop_s": float(log["time"][stopped[0]]) if len(stopped) else None,
            "torque_saturated_s": finite_or_none(log["arm_torque_saturated_s"][-1]),
            "max_tracking_error_m": finite_or_none(np.nanmax(log["arm_position_error_m"])),
            "human_wrench_estimate_rms_N": finite_or_none(np.sqrt(np.nanmean(np.sum(error ** 2, axis=1)))),
        })
    return summary


def summarize(scenario, log: dict, error: str | None = None, wall_time_s: float | None = None,
              fine_log: dict | None = None) -> dict:
    """The per-run summary (summary.json); see the README for every key.

    ``log``: the rows at every Ts (``diagrams/run.py``); ``fine_log``: the
    object's state at the fine rate, which the clearances are measured on."""
    S = np.column_stack([log[n] for n in STATE_NAMES])
    geometry = run_geometry(scenario, log, fine_log)
    summary = {**identity_summary(scenario), **geometry_summary(scenario, geometry),
               **task_summary(scenario, log, S), **effort_summary(scenario, log),
               "simulated_s": float(log["time"][-1]), "steps": int(len(log["time"])),
               "wall_time_s": wall_time_s, "error": error}
    safety = safety_summary(scenario, log)
    if safety is not None:
        summary["safety"] = safety
    if "mpc_update_ms" in log:
        summary["mpc"] = mpc_summary(log)
    arm = arm_summary(scenario, log)
    if arm is not None:
        summary["arm"] = arm
    return summary
