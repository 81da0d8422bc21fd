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
import time
from pathlib import Path

import numpy as np
from pydrake.common import RandomGenerator
from pydrake.systems.analysis import ApplySimulatorConfig, Simulator, SimulatorConfig
from pydrake.systems.framework import DiagramBuilder, EventStatus
from pydrake.systems.primitives import LogVectorOutput

from cotransport.diagrams.builder import MakeCollaborativeTransportDiagram
from cotransport.diagrams.metrics import at_target, finite_or_none, stall_cause, summarize
from cotransport.systems.arbitration import STATUS_NAMES
from cotransport.systems.humans import INTENT_NAMES
from cotransport.systems.mpc import DIAGNOSTIC_NAMES
from cotransport.systems.object_dynamics import STATE_NAMES, WRENCH_NAMES
from cotransport.systems.safety import SAFETY_STATUS_NAMES

_PROGRESS_M = 0.02  # closer to the target by this counts as progress (simulation.stall_timeout_s)
_DIVERGED_M = 1.0  # this far out of the workspace the run has diverged: it stops with an error

_LOGGED = [  # (exported port, column prefix, column names)
    ("human_wrench", "uh_", WRENCH_NAMES),
    ("robot_wrench", "ur_", WRENCH_NAMES),
    ("policy_robot_wrench", "ur_policy_", WRENCH_NAMES),
    ("safety_status", "safety_", SAFETY_STATUS_NAMES),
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


def simulator_config(scenario, realtime_rate: float = 0.0) -> SimulatorConfig:
    """Fixed-step Runge-Kutta 3, ``simulation.integration_substeps`` steps per Ts."""
    substeps = max(1, int(scenario.simulation.integration_substeps))
    return SimulatorConfig(integration_scheme="runge_kutta3",
                           max_step_size=scenario.controller.time_step / substeps,
                           use_error_control=False, target_realtime_rate=realtime_rate)


def simulate(scenario, meshcat=None, progress: bool = False, realtime_rate: float = 0.0,
             duration_s: float | None = None, planner=None) -> RunResult:
    """Run one scenario with the real Drake simulator (see module doc)."""
    Ts = scenario.controller.time_step
    builder = DiagramBuilder()
    transport = builder.AddNamedSystem(
        "transport", MakeCollaborativeTransportDiagram(scenario, meshcat, planner=planner,
                                                       realtime=realtime_rate > 0))
    loggers = {"object_state": LogVectorOutput(transport.GetOutputPort("object_state"), builder, Ts)}
    for port, _, _ in _LOGGED:
        if transport.HasOutputPort(port):
            loggers[port] = LogVectorOutput(transport.GetOutputPort(port), builder, Ts)
    diagram = builder.Build()
    simulator = Simulator(diagram)
    ApplySimulatorConfig(simulator_config(scenario, realtime_rate), simulator)
    context = simulator.get_mutable_context()
    diagram.SetRandomContext(context, RandomGenerator(int(scenario.simulation.seed)))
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
        if scenario.simulation.stop_at_target and t > 0 and at_target(scenario, S):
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
    summary["stall_cause"] = stall_cause(scenario, log) if end_reason["reason"] == "stalled" else None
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
    (out / "summary.json").write_text(json.dumps(result.summary, indent=2, default=finite_or_none) + "\n")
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


LOCAL_HOST = "localhost"


def make_meshcat(host: str = LOCAL_HOST):
    """A Meshcat server listening on ``host`` only: this machine by default.
    Drake's own default listens on every interface, where anyone who can
    reach the port could open the page (and, live, push the object)."""
    import logging
    from pydrake.geometry import Meshcat, MeshcatParams
    if host not in (LOCAL_HOST, "127.0.0.1", "::1"):
        logging.getLogger("cotransport").warning(
            "Meshcat listens on %s: anyone who can reach it can open the page and, live, push the object", host)
    params = MeshcatParams()
    params.host = host
    return Meshcat(params)


def record_run(scenario, out_dir, progress: bool = False, host: str = LOCAL_HOST, **kwargs) -> RunResult:
    """Simulate with a Meshcat recording and write all three files."""
    meshcat = make_meshcat(host)
    frame_scene(meshcat, scenario)
    meshcat.StartRecording(set_visualizations_while_recording=True)
    result = simulate(scenario, meshcat=meshcat, progress=progress, **kwargs)
    meshcat.StopRecording()
    meshcat.PublishRecording()
    write_run(result, out_dir, meshcat)
    return result
