"""Simulate one scenario, log every step, summarise the run, write its files.

``simulate(scenario)`` returns a :class:`RunResult` with the per-step log
(a dict of columns) and the summary; ``write_run(result, out_dir)`` writes
``log.csv``, ``summary.json`` and, if a Meshcat recorded it, ``meshcat.html``.

Log rows: row k holds the time t_k = k Ts, the object state S(t_k), and every
signal that acts over [t_k, t_k + Ts): the wrenches, the planner's outputs,
the arbiter's alpha and mode, the human's intent, the arm's joints and
torques. (Drake's loggers sample those held signals at t_{k+1}, before the
tick's updates; we shift them back one row.)
"""

from __future__ import annotations

import csv
import dataclasses as dc
import json
import math
import time
from pathlib import Path

import numpy as np
from pydrake.common import RandomGenerator
from pydrake.systems.analysis import ResetIntegratorFromFlags, Simulator
from pydrake.systems.framework import DiagramBuilder, EventStatus
from pydrake.systems.primitives import LogVectorOutput

from cotransport.diagrams.builder import MakeCollaborativeTransportDiagram
from cotransport.systems.arbitration import STATUS_NAMES
from cotransport.systems.human import INTENT_NAMES
from cotransport.systems.mpc import DIAGNOSTIC_NAMES
from cotransport.systems.object_dynamics import STATE_NAMES, WRENCH_NAMES, rotation_matrix_WB
from cotransport.systems.obstacles import ObstacleSet, object_box_penetrations, object_surface_points
from cotransport.systems.ur5e import SPEED_LIMIT_RAD_PER_S, STATUS_NAMES as ARM_STATUS, TORQUE_LIMITS_NM

INTERVENING_FORCE_N = 30.0  # Table II's "intervening force" threshold
_PROGRESS_M = 0.02  # closer to the target by this counts as progress (simulation.stall_timeout_s)
_DIVERGED_M = 1.0  # this far out of the workspace the run has diverged: it stops with an error

_LOGGED = [  # (exported port, column prefix, column names)
    ("human_wrench", "uh_", WRENCH_NAMES),
    ("robot_wrench", "ur_", WRENCH_NAMES),
    ("measured_human_wrench", "uh_meas_", WRENCH_NAMES),
    ("u_star", "ustar_", WRENCH_NAMES),
    ("u_hat_h", "uhat_h_", WRENCH_NAMES),
    ("arbiter_status", "", STATUS_NAMES),
    ("mpc_diagnostics", "mpc_", DIAGNOSTIC_NAMES),
    ("human_intent", "human_", INTENT_NAMES),
    ("joint_positions", "q", tuple(str(i) for i in range(1, 7))),
    ("joint_torques", "tau", tuple(str(i) for i in range(1, 7))),
    ("arm_tracking", "arm_", ("position_error_m", "angle_error_rad", "min_singular_value", "status")),
]


@dc.dataclass
class RunResult:
    scenario: object
    log: dict  # column name -> (rows,) array
    summary: dict
    error: str | None = None


def _at_target(scenario, S) -> bool:
    sim = scenario.simulation
    position_error = np.linalg.norm(S[0:3] - np.asarray(scenario.target.xyz))
    speed = np.linalg.norm(S[6:9])
    return position_error <= sim.target_tolerance_m and speed <= sim.target_speed_tolerance_m_per_s


def simulate(scenario, meshcat=None, progress: bool = False, realtime_rate: float = 0.0,
             duration_s: float | None = None, planner=None) -> RunResult:
    """Run one scenario with the real Drake simulator (see module doc)."""
    Ts = scenario.controller.time_step
    builder = DiagramBuilder()
    transport = builder.AddNamedSystem(
        "transport", MakeCollaborativeTransportDiagram(scenario, meshcat, planner=planner))
    loggers = {"object_state": LogVectorOutput(transport.GetOutputPort("object_state"), builder, Ts)}
    for port, _, _ in _LOGGED:
        if transport.HasOutputPort(port):
            loggers[port] = LogVectorOutput(transport.GetOutputPort(port), builder, Ts)
    diagram = builder.Build()
    simulator = Simulator(diagram)
    substeps = max(1, int(scenario.simulation.integration_substeps))
    integrator = ResetIntegratorFromFlags(simulator, "runge_kutta3", Ts / substeps)
    integrator.set_fixed_step_mode(True)
    context = simulator.get_mutable_context()
    diagram.SetRandomContext(context, RandomGenerator(int(scenario.simulation.seed)))
    simulator.set_target_realtime_rate(realtime_rate)
    transport_context = transport.GetMyContextFromRoot(context)
    state_port = transport.GetOutputPort("object_state")
    stall_s = scenario.simulation.stall_timeout_s
    progress_memory = {"best_m": np.inf, "best_at_s": 0.0}  # run bookkeeping, not a system's state
    end_reason = {"reason": "time_limit"}
    goal = np.asarray(scenario.target.xyz, float)
    lower, upper = np.asarray(scenario.workspace.lower, float), np.asarray(scenario.workspace.upper, float)
    # The monitor also stops a diverging run.

    def monitor(root_context):
        S = state_port.Eval(transport_context)
        t = root_context.get_time()
        if not np.all(np.isfinite(S)) or max(np.max(lower - S[0:3]), np.max(S[0:3] - upper)) > _DIVERGED_M:
            end_reason["reason"] = "diverged"
            return EventStatus.ReachedTermination(
                diagram, f"the object left the workspace by more than {_DIVERGED_M} m")
        if scenario.simulation.stop_at_target and t > 0 and _at_target(scenario, S):
            end_reason["reason"] = "at_target"
            return EventStatus.ReachedTermination(diagram, "object at the target, at rest")
        distance = float(np.linalg.norm(S[0:3] - goal))
        if distance < progress_memory["best_m"] - _PROGRESS_M:
            progress_memory.update(best_m=distance, best_at_s=t)
        if stall_s > 0 and t - progress_memory["best_at_s"] > stall_s:
            end_reason["reason"] = "stalled"
            return EventStatus.ReachedTermination(
                diagram, f"no progress toward the target for {stall_s} s")
        return EventStatus.DidNothing()

    simulator.set_monitor(monitor)

    end = scenario.simulation.duration_s if duration_s is None else duration_s
    error = None
    wall_start = time.perf_counter()
    bar = None
    if progress:
        from tqdm import tqdm
        bar = tqdm(total=round(end, 2), unit="sim s", desc=scenario.name, leave=False)
    try:
        # A diverging run overflows before it is stopped; it is reported in
        # the summary's "error", so numpy's warnings on the way add nothing.
        saved_errors = np.seterr(over="ignore", invalid="ignore")
        simulator.Initialize()
        t = 0.0
        while t < end - 1e-9:
            t_next = min(end, t + 1.0)
            status = simulator.AdvanceTo(t_next)
            if bar is not None:
                bar.update(round(context.get_time() - t, 2))
            t = context.get_time()
            if status.reason() == status.ReturnReason.kReachedTerminationCondition:
                break
    except Exception as e:  # e.g. EulerSingularityError: keep what was logged
        error = f"{type(e).__name__}: {e}"
        end_reason["reason"] = "error"
    finally:
        np.seterr(**saved_errors)
        if bar is not None:
            bar.close()
    wall = time.perf_counter() - wall_start
    # One more sample at the final time so that the last held signals are logged.
    for logger in loggers.values():
        logger.ForcedPublish(logger.GetMyContextFromRoot(context))
    log = _assemble_log(loggers, context)
    with np.errstate(over="ignore", invalid="ignore"):
        summary = summarize(scenario, log, error=error, wall_time_s=wall)
    summary["end_reason"] = end_reason["reason"]
    if end_reason["reason"] == "diverged" and not summary["error"]:
        summary["error"] = error = f"diverged: the object left the workspace by more than {_DIVERGED_M} m"
    return RunResult(scenario=scenario, log=log, summary=summary, error=error)


def _assemble_log(loggers, context) -> dict:
    state_log = loggers["object_state"].FindLog(context)
    times = state_log.sample_times()
    # Drop duplicate samples (the forced publish may repeat the last time).
    keep = np.concatenate([[True], np.diff(times) > 1e-9])
    times, states = times[keep], state_log.data()[:, keep]
    log = {"time": times}
    for i, name in enumerate(STATE_NAMES):
        log[name] = states[i]
    for port, prefix, names in _LOGGED:
        if port not in loggers:
            continue
        data_log = loggers[port].FindLog(context)
        t_in, data = data_log.sample_times(), data_log.data()
        keep_in = np.concatenate([[True], np.diff(t_in) > 1e-9])
        t_in, data = t_in[keep_in], data[:, keep_in]
        shifted = np.full((data.shape[0], len(times)), np.nan)
        # The held signal sampled at t_{k+1} is the one that acted over [t_k, t_{k+1}).
        index = {round(t, 9): k for k, t in enumerate(t_in)}
        for k, t in enumerate(times[:-1]):
            j = index.get(round(times[k + 1], 9))
            if j is not None:
                shifted[:, k] = data[:, j]
        if len(times) > 1:
            shifted[:, -1] = shifted[:, -2]
        for i, name in enumerate(names):
            log[prefix + name] = shifted[i]
    return log


def _finite_or_none(x):
    if x is None:
        return None
    x = float(x)
    return x if math.isfinite(x) else None


def _intervals(times, mask, step) -> list:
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


def summarize(scenario, log: dict, error: str | None = None, wall_time_s: float | None = None) -> dict:
    """The per-run summary (summary.json); see the README for every key."""
    Ts = scenario.controller.time_step
    times = log["time"]
    S = np.column_stack([log[n] for n in STATE_NAMES])
    half = 0.5 * np.asarray(scenario.object.size, float)
    obstacles = ObstacleSet.from_scenario(scenario)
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
    R = np.stack([rotation_matrix_WB(s[3:6]) for s in S])
    surface_W = (S[:, None, 0:3] + np.einsum("kij,mj->kmi", R, points_O)).reshape(-1, 3)

    def min_clearance(who):
        group = [o for o in obstacles.all if o.known_to(who)]
        if not group:
            return None
        d, _, _ = ObstacleSet(group).distances(surface_W)
        return float(d.min())

    at_target = np.array([_at_target(scenario, s) for s in S])
    reached = bool(at_target.any())
    F_h = np.column_stack([log["uh_Fx"], log["uh_Fy"], log["uh_Fz"]])
    force_norm = np.linalg.norm(F_h, axis=1)
    valid = np.isfinite(force_norm)
    mode = log.get("mode", np.zeros(len(times)))
    alpha = log.get("alpha", np.ones(len(times)))
    summary = {
        "scenario": scenario.name,
        "policy": scenario.controller.policy,
        "planner": scenario.controller.planner,
        "human_model": scenario.human.model,
        "seed": int(scenario.simulation.seed),
        "collision_free": not collisions,
        "collisions": collisions,
        "reached_target": reached,
        "time_to_target_s": float(times[np.argmax(at_target)]) if reached else None,
        "final_distance_to_target_m": float(np.linalg.norm(S[-1, 0:3] - np.asarray(scenario.target.xyz))),
        "peak_human_force_N": float(force_norm[valid].max()) if valid.any() else None,
        "intervening_force_s": float(Ts * np.count_nonzero(force_norm[valid] > INTERVENING_FORCE_N)),
        "min_clearance_robot_known_m": min_clearance("robot"),
        "min_clearance_human_known_m": min_clearance("human"),
        "workspace_violation_m": float(max(obstacles.workspace_violation(s, half) for s in S)),
        "safe_stop_s": float(Ts * np.count_nonzero(np.nan_to_num(mode) > 0.5)),
        "safe_stop_intervals_s": _intervals(times, np.nan_to_num(mode) > 0.5, Ts),
        "mean_alpha": _finite_or_none(np.nanmean(alpha)),
        "min_alpha": _finite_or_none(np.nanmin(alpha)),
        "inferred_points": int(np.nan_to_num(log.get("inferred_points", [0])[-1])),
        "simulated_s": float(times[-1]),
        "steps": int(len(times)),
        "wall_time_s": wall_time_s,
        "error": error,
    }
    if "mpc_update_ms" in log:
        update = log["mpc_update_ms"][np.isfinite(log["mpc_update_ms"])]
        fallback = np.nan_to_num(log["mpc_fallback"])
        summary["mpc"] = {
            "update_ms_p50": _finite_or_none(np.percentile(update, 50)) if len(update) else None,
            "update_ms_p99": _finite_or_none(np.percentile(update, 99)) if len(update) else None,
            "update_ms_max": _finite_or_none(update.max()) if len(update) else None,
            "solver_failures": int(np.count_nonzero(np.nan_to_num(log["mpc_solver_success"], nan=1) < 0.5)),
            "fallback_shifted_plan_steps": int(np.count_nonzero(fallback == 1)),
            "fallback_brake_steps": int(np.count_nonzero(fallback == 2)),
        }
    if "tau1" in log:
        tau = np.column_stack([log[f"tau{i}"] for i in range(1, 7)])
        q = np.column_stack([log[f"q{i}"] for i in range(1, 7)])
        speed = np.abs(np.diff(q, axis=0)) / Ts if len(q) > 1 else np.zeros((1, 6))
        status = np.nan_to_num(log["arm_status"]).astype(int)
        cannot = []
        for code in (1, 2, 3):
            for interval in _intervals(times, status == code, Ts):
                cannot.append({"start_s": interval[0], "end_s": interval[1], "reason": ARM_STATUS[code]})
        summary["arm"] = {
            "peak_torque_fraction": [_finite_or_none(v) for v in np.nanmax(np.abs(tau), axis=0) / TORQUE_LIMITS_NM],
            "peak_speed_fraction": [_finite_or_none(v) for v in np.nanmax(speed, axis=0) / SPEED_LIMIT_RAD_PER_S],
            "max_position_error_m": _finite_or_none(np.nanmax(log["arm_position_error_m"])),
            "cannot_follow": sorted(cannot, key=lambda c: c["start_s"]),
        }
    return summary


def write_run(result: RunResult, out_dir, meshcat=None) -> dict:
    """Write log.csv, summary.json (and meshcat.html with a Meshcat); returns the paths."""
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    columns = list(result.log)
    with (out / "log.csv").open("w", newline="") as f:
        writer = csv.writer(f)
        writer.writerow(columns)
        for row in zip(*(result.log[c] for c in columns)):
            writer.writerow([f"{v:.9g}" for v in row])
    (out / "summary.json").write_text(json.dumps(result.summary, indent=2, default=_finite_or_none) + "\n")
    paths = {"log": out / "log.csv", "summary": out / "summary.json"}
    if meshcat is not None:
        (out / "meshcat.html").write_text(meshcat.StaticHtml())
        paths["meshcat"] = out / "meshcat.html"
    return paths


def frame_scene(meshcat, scenario) -> None:
    """Point the Meshcat camera at the workspace from the human's side."""
    lo, hi = np.asarray(scenario.workspace.lower), np.asarray(scenario.workspace.upper)
    middle = np.array([scenario.start.xyz[0], 0.5 * (lo[1] + hi[1]), 0.35])
    meshcat.SetCameraPose(middle + np.array([-1.6, -1.3, 1.0]), middle)
    meshcat.SetProperty("/Axes", "visible", False)


def record_run(scenario, out_dir, progress: bool = False, **kwargs) -> RunResult:
    """Simulate with a Meshcat recording and write all three files."""
    from pydrake.geometry import Meshcat
    meshcat = Meshcat()
    frame_scene(meshcat, scenario)
    meshcat.StartRecording(set_visualizations_while_recording=True)
    result = simulate(scenario, meshcat=meshcat, progress=progress, **kwargs)
    meshcat.StopRecording()
    meshcat.PublishRecording()
    write_run(result, out_dir, meshcat)
    return result
