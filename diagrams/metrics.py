"""What a run measured: the summary of its log (``summary.json``).

Every key is listed in the README. Collisions are judged exactly (the
separating-axis test, whoever knows the obstacle); clearances on a fine grid
of the object's surface.
"""

from __future__ import annotations


import numpy as np

from cotransport.diagrams.settings import half_size, obstacle_set, transport_task
from cotransport.systems.arbitration import MODE_RELEASED, MODE_SAFE_STOP
from cotransport.systems.object_dynamics import STATE_NAMES
from cotransport.systems.obstacles import (ObstacleSet, object_box_penetrations, object_surface_points,
                                           route_over_boxes)
from cotransport.systems.rotations import rotation_matrices
from cotransport.systems.interfaces import finite_or_none, intervals as _intervals

INTERVENING_FORCE_N = 30.0  # Table II's "intervening force" threshold
STALL_CAUSES = ("mutual hold before a robot-known obstacle", "bracing against a human-known obstacle",
                "route waypoint", "other")
_STALL_WINDOW_S = 1.0  # a stall is judged from the run's last second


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
        scenario.controller.safety_filter.active(log)[last]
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
    sim = scenario.simulation
    position_error = np.linalg.norm(S[0:3] - np.asarray(scenario.target.xyz))
    speed = np.linalg.norm(S[6:9])
    return position_error <= sim.target_tolerance_m and speed <= sim.target_speed_tolerance_m_per_s


def summarize(scenario, log: dict, error: str | None = None, wall_time_s: float | None = None) -> dict:
    """The per-run summary (summary.json); see the README for every key."""
    Ts = scenario.controller.time_step
    times = log["time"]
    S = np.column_stack([log[n] for n in STATE_NAMES])
    half = half_size(scenario)
    obstacles = obstacle_set(scenario)
    depth = np.column_stack([object_box_penetrations(S, half, o) for o in obstacles.all]) \
        if len(obstacles) else np.zeros((len(S), 0))
    collided = depth > 1e-9
    collisions = []
    for j, o in enumerate(obstacles.all):
        if np.any(collided[:, j]):
            collisions.append({"obstacle": o.name, "known_by": o.known_by,
                               "first_time_s": float(times[np.argmax(collided[:, j])]),
                               "max_penetration_m": float(depth[:, j].max())})
    points_O = object_surface_points(half, per_edge=5)
    R = rotation_matrices(S[:, 3:6])
    surface_W = (S[:, None, 0:3] + np.einsum("kij,mj->kmi", R, points_O)).reshape(-1, 3)

    def min_clearance(who):
        group = [o for o in obstacles.all if o.known_to(who)]
        if not group:
            return None
        d, _, _ = ObstacleSet(group).distances(surface_W)
        return float(d.min())

    arrived = np.array([at_target(scenario, s) for s in S])
    reached = bool(arrived.any())
    F_h = np.column_stack([log["uh_Fx"], log["uh_Fy"], log["uh_Fz"]])
    force_norm = np.linalg.norm(F_h, axis=1)
    valid = np.isfinite(force_norm)
    mode = log.get("mode", np.zeros(len(times)))
    safe_stop = np.nan_to_num(mode) == MODE_SAFE_STOP
    speed = np.linalg.norm(np.einsum("kij,kj->ki", R, S[:, 6:9]), axis=1)
    alpha = log.get("alpha", np.ones(len(times)))
    summary = {
        "scenario": scenario.name,
        "policy": scenario.controller.policy.name,
        "planner": scenario.controller.planner.name,
        "human_model": scenario.human.model.name,
        "seed": int(scenario.simulation.seed),
        "collision_free": not collisions,
        "collisions": collisions,
        "reached_target": reached,
        "time_to_target_s": float(times[np.argmax(arrived)]) if reached else None,
        "final_distance_to_target_m": float(np.linalg.norm(S[-1, 0:3] - np.asarray(scenario.target.xyz))),
        "peak_human_force_N": float(force_norm[valid].max()) if valid.any() else None,
        "intervening_force_s": float(Ts * np.count_nonzero(force_norm[valid] > INTERVENING_FORCE_N)),
        "min_clearance_robot_known_m": min_clearance("robot"),
        "min_clearance_human_known_m": min_clearance("human"),
        "workspace_violation_m": float(max(obstacles.workspace_violation(s, half) for s in S)),
        "safe_stop_s": float(Ts * np.count_nonzero(safe_stop)),
        "safe_stop_intervals_s": _intervals(times, safe_stop, Ts),
        "released_s": float(Ts * np.count_nonzero(np.nan_to_num(mode) == MODE_RELEASED)),
        "max_speed_m_per_s": finite_or_none(np.nanmax(speed)) if len(speed) else None,
        "mean_alpha": finite_or_none(np.nanmean(alpha)),
        "min_alpha": finite_or_none(np.nanmin(alpha)),
        "inferred_points": int(np.nan_to_num(log.get("inferred_points", [0])[-1])),
        "simulated_s": float(times[-1]),
        "steps": int(len(times)),
        "wall_time_s": wall_time_s,
        "error": error,
    }
    task = transport_task(scenario)
    safety = scenario.controller.safety_filter.summary(log, task)
    if safety is not None:
        summary["safety"] = safety
    if "mpc_update_ms" in log:
        update = log["mpc_update_ms"][np.isfinite(log["mpc_update_ms"])]
        fallback = np.nan_to_num(log["mpc_fallback"])
        summary["mpc"] = {
            "update_ms_p50": finite_or_none(np.percentile(update, 50)) if len(update) else None,
            "update_ms_p99": finite_or_none(np.percentile(update, 99)) if len(update) else None,
            "update_ms_max": finite_or_none(update.max()) if len(update) else None,
            "solver_failures": int(np.count_nonzero(np.nan_to_num(log["mpc_solver_success"], nan=1) < 0.5)),
            "fallback_shifted_plan_steps": int(np.count_nonzero(fallback == 1)),
            "fallback_brake_steps": int(np.count_nonzero(fallback == 2)),
        }
    arm = scenario.robot.arm.summary(log, task)
    if arm is not None:
        summary["arm"] = arm
    return summary


