"""Simulate one scenario, log every step, summarise the run, write its files.

``simulate(scenario)`` returns a :class:`RunResult` with the per-step log
(a dict of columns) and the summary; ``write_run(result, out_dir)`` writes
``log.csv``, ``summary.json`` and, if a Meshcat recorded it, ``meshcat.html``.

Log rows: row k holds the time t_k = k Ts, the object state S(t_k), and every
signal that acts over [t_k, t_k + Ts): the wrenches, the planner's outputs,
the arbiter's alpha and mode, the human's intent, the arm's joints and
torques. (Drake's loggers sample those held signals at t_{k+1}, before the
tick's updates; we shift them back one row.) The log's columns are this
module's (:data:`LOGGED_OUTPUTS`): each output the diagram exports under its
prefix, an entry per name of the output's namedview.

The fine log (``RunResult.fine_log``, ``log_fine.csv``) holds the object's
state and the two wrenches on it at the fastest period of the run's
controllers (:func:`fine_period`: the safety filter's, or the human's if
faster), shifted the same way; the summary's clearances are measured on it.
"""

from __future__ import annotations

import csv
import math
import dataclasses as dc
import json
import time
import typing
from pathlib import Path

import numpy as np
from pydrake.common import RandomGenerator
from pydrake.systems.analysis import ApplySimulatorConfig, Simulator, SimulatorConfig
from pydrake.systems.framework import DiagramBuilder, EventStatus
from pydrake.systems.primitives import LogVectorOutput

from cotransport.diagrams.builder import MakeCollaborativeTransportDiagram
from cotransport.diagrams.metrics import (arrived, finite_or_none, stall_cause, summarize, target_distance,
                                         way_is_free)
from cotransport.diagrams.settings import fine_period
from cotransport.systems.arbiter import ArbiterStatus
from cotransport.systems.arm import PROTECTIVE_STOP, ArmActuation, ArmTracking, JointPositions, JointTorques
from cotransport.systems.humans import HumanIntent
from cotransport.systems.model import STATE_NAMES, Wrench
from cotransport.systems.mpc import MpcDiagnostics
from cotransport.systems.safety import SafetyStatus

_PROGRESS_M = 0.02  # closer to the target by this counts as progress (simulation.stall_timeout_s)
_DIVERGED_M = 1.0  # this far out of the workspace the run has diverged: it stops with an error

class LoggedOutput(typing.NamedTuple):
    """An exported output the run logs: its columns are ``prefix + name`` for
    each name of ``view`` (the output's namedview)."""

    port: str
    prefix: str
    view: type

    @property
    def columns(self) -> tuple:
        return tuple(self.prefix + name for name in self.view.get_fields())


# The log's columns after the time and the state, in order: every one of
# these outputs the diagram exports (the filter's status and the arm's
# outputs only where there are). A variant that exports an output of its own
# appends its LoggedOutput here to have it logged.
LOGGED_OUTPUTS = [
    LoggedOutput("human_wrench", "uh_", Wrench),
    LoggedOutput("robot_wrench", "ur_", Wrench),
    LoggedOutput("policy_robot_wrench", "ur_policy_", Wrench),
    LoggedOutput("safety_status", "safety_", SafetyStatus),
    LoggedOutput("measured_human_wrench", "uh_meas_", Wrench),
    LoggedOutput("u_star", "ustar_", Wrench),
    LoggedOutput("u_hat_h", "uhat_h_", Wrench),
    LoggedOutput("arbiter_status", "", ArbiterStatus),
    LoggedOutput("mpc_diagnostics", "mpc_", MpcDiagnostics),
    LoggedOutput("human_intent", "human_", HumanIntent),
    LoggedOutput("joint_positions", "", JointPositions),
    LoggedOutput("joint_torques", "", JointTorques),
    LoggedOutput("arm_tracking", "arm_", ArmTracking),
    LoggedOutput("human_wrench_estimate", "uh_est_", Wrench),
    LoggedOutput("arm_actuation", "arm_", ArmActuation),
]


def logged_outputs(diagram) -> tuple:
    """The LOGGED_OUTPUTS ``diagram`` exports, in the log's column order."""
    return tuple(logged for logged in LOGGED_OUTPUTS if diagram.HasOutputPort(logged.port))


# The fine log (at the safety filter's period): the wrenches that move the object.
_FINE_LOGGED = (LoggedOutput("human_wrench", "uh_", Wrench), LoggedOutput("robot_wrench", "ur_", Wrench))


@dc.dataclass
class RunResult:
    scenario: object
    log: dict  # column name -> (rows,) array
    summary: dict
    error: str | None = None
    fine_log: dict | None = None  # the same, at fine_period(scenario): time, state, wrenches


def simulator_config(scenario, realtime_rate: float = 0.0) -> SimulatorConfig:
    """Fixed-step Runge-Kutta 3, ``simulation.integration_substeps`` steps per Ts."""
    substeps = max(1, int(scenario.simulation.integration_substeps))
    return SimulatorConfig(integration_scheme="runge_kutta3",
                           max_step_size=scenario.controller.time_step / substeps,
                           use_error_control=False, target_realtime_rate=realtime_rate)


class PreparedRun:
    """One scenario's diagram, simulator and loggers, ready to run in steps
    (:func:`prepare_run`; :func:`simulate` runs one to its end, the live mode
    step by step). ``advance`` stops the run (returns False) when the object
    reaches the target at rest (``simulation.stop_at_target``), stalls
    (``simulation.stall_timeout_s``), leaves the workspace by more than 1 m,
    the arm makes a protective stop or the simulator raises; ``end_reason``
    and ``error`` say which."""

    def __init__(self, scenario, meshcat=None, realtime_rate: float = 0.0):
        self.scenario = scenario
        Ts = scenario.controller.time_step
        builder = DiagramBuilder()
        self.transport = builder.AddNamedSystem(
            "transport", MakeCollaborativeTransportDiagram(scenario, meshcat, realtime=realtime_rate > 0))
        self.logged = logged_outputs(self.transport)
        self.loggers = {"object_state": LogVectorOutput(self.transport.GetOutputPort("object_state"), builder, Ts)}
        for logged in self.logged:
            self.loggers[logged.port] = LogVectorOutput(self.transport.GetOutputPort(logged.port), builder, Ts)
        fine = fine_period(scenario)
        self.fine_loggers = {"object_state": LogVectorOutput(self.transport.GetOutputPort("object_state"), builder, fine)}
        for logged in _FINE_LOGGED:
            self.fine_loggers[logged.port] = LogVectorOutput(self.transport.GetOutputPort(logged.port), builder, fine)
        self.diagram = builder.Build()
        self.simulator = Simulator(self.diagram)
        ApplySimulatorConfig(simulator_config(scenario, realtime_rate), self.simulator)
        self.context = self.simulator.get_mutable_context()
        self.diagram.SetRandomContext(self.context, RandomGenerator(int(scenario.simulation.seed)))
        self.end_reason, self.error = "time_limit", None
        self.wall_s = 0.0
        self._transport_context = self.transport.GetMyContextFromRoot(self.context)
        self._state_port = self.transport.GetOutputPort("object_state")
        self._progress = {"best_m": np.inf, "best_at_s": 0.0}  # run bookkeeping, not a system's state
        self._lower = tuple(float(v) for v in scenario.workspace.lower)
        self._upper = tuple(float(v) for v in scenario.workspace.upper)
        self._goal = tuple(float(v) for v in scenario.target.xyz)
        self._stop_at_target, self._stall_s = scenario.simulation.stop_at_target, scenario.simulation.stall_timeout_s
        # The run is judged at every controller tick: the safety filter's, within Ts.
        self._monitor_period = fine_period(scenario)
        self._tracking_port = (self.transport.GetOutputPort("arm_tracking") if self.transport.HasOutputPort("arm_tracking")
                               else None)
        self.simulator.set_monitor(self._monitor)

    def _monitor(self, root_context):
        t = root_context.get_time()
        if abs(t / self._monitor_period - round(t / self._monitor_period)) > 1e-6:
            return EventStatus.DidNothing()  # between the controllers' ticks (the dynamic arm's servo steps)
        # Floats, not numpy: this runs at every tick, on 12 numbers.
        S = self._state_port.Eval(self._transport_context).tolist()
        x, y, z, vx, vy, vz = S[0], S[1], S[2], S[6], S[7], S[8]
        (lx, ly, lz), (ux, uy, uz) = self._lower, self._upper
        out = max(lx - x, ly - y, lz - z, x - ux, y - uy, z - uz)
        if not math.isfinite(sum(S)) or not out <= _DIVERGED_M:
            self.end_reason = "diverged"
            return EventStatus.ReachedTermination(
                self.diagram, f"the object left the workspace by more than {_DIVERGED_M} m")
        if self._tracking_port is not None and \
                ArmTracking(self._tracking_port.Eval(self._transport_context)).status == PROTECTIVE_STOP:
            self.end_reason = "protective_stop"
            return EventStatus.ReachedTermination(self.diagram, "the arm's protective stop: a joint's rated torque")
        distance = target_distance(self._goal, x, y, z)
        if self._stop_at_target and t > 0 and arrived(self.scenario.simulation, distance, vx, vy, vz):
            self.end_reason = "at_target"
            return EventStatus.ReachedTermination(self.diagram, "object at the target, at rest")
        if distance < self._progress["best_m"] - _PROGRESS_M:
            self._progress.update(best_m=distance, best_at_s=t)
        if self._stall_s > 0 and t - self._progress["best_at_s"] > self._stall_s:
            self.end_reason = "stalled"
            return EventStatus.ReachedTermination(self.diagram, f"no progress toward the target for {self._stall_s} s")
        return EventStatus.DidNothing()

    def start(self) -> bool:
        """Initialize the simulator; False if that ended the run."""
        return self._guarded(lambda: self.simulator.Initialize())

    def advance(self, t: float) -> bool:
        """Simulate to time t; False once the run has ended (see the class doc)."""
        if self.end_reason != "time_limit" or self.error:
            return False
        return self._guarded(lambda: self.simulator.AdvanceTo(t))

    def _guarded(self, step) -> bool:
        start = time.perf_counter()
        # A diverging run overflows before it is stopped; it is reported in
        # the summary's "error", so numpy's warnings on the way add nothing.
        saved_errors = np.seterr(over="ignore", invalid="ignore")
        try:
            status = step()
            return status.reason() != status.ReturnReason.kReachedTerminationCondition
        except Exception as e:  # e.g. EulerSingularityError: keep what was logged
            self.error = f"{type(e).__name__}: {e}"
            self.end_reason = "error"
            return False
        finally:
            np.seterr(**saved_errors)
            self.wall_s += time.perf_counter() - start

    def reset(self, seed: int) -> None:
        """Every state back to its start and new random ones from ``seed``; the
        clock and the logs go on."""
        t = self.context.get_time()
        start = self.diagram.CreateDefaultContext()
        self.diagram.SetRandomContext(start, RandomGenerator(int(seed)))
        start.SetTime(t)
        self.context.SetTimeStateAndParametersFrom(start)
        self._progress.update(best_m=np.inf, best_at_s=t)
        self.simulator.Initialize()


def prepare_run(scenario, meshcat=None, realtime_rate: float = 0.0) -> PreparedRun:
    """The scenario's diagram and simulator, not yet started (see :class:`PreparedRun`)."""
    return PreparedRun(scenario, meshcat, realtime_rate)


def simulate(scenario, meshcat=None, progress: bool = False, realtime_rate: float = 0.0,
             duration_s: float | None = None) -> RunResult:
    """Run one scenario with the real Drake simulator (see module doc)."""
    run = prepare_run(scenario, meshcat, realtime_rate)
    end = scenario.simulation.duration_s if duration_s is None else duration_s
    bar = None
    if progress:
        from tqdm import tqdm
        bar = tqdm(total=round(end, 2), unit="sim s", desc=scenario.name, leave=False)
    try:
        going = run.start()
        t = 0.0
        while going and t < end - 1e-9:
            going = run.advance(min(end, t + 1.0))
            if bar is not None:
                bar.update(round(run.context.get_time() - t, 2))
            t = run.context.get_time()
    finally:
        if bar is not None:
            bar.close()
    return finish_run(run)


def finish_run(run: PreparedRun) -> RunResult:
    """The log and summary of what ``run`` simulated."""
    scenario, context, loggers = run.scenario, run.context, run.loggers
    # One more sample at the final time so that the last held signals are logged.
    for logger in list(loggers.values()) + list(run.fine_loggers.values()):
        logger.ForcedPublish(logger.GetMyContextFromRoot(context))
    log = _assemble_log(loggers, run.logged, context)
    fine_log = _assemble_log(run.fine_loggers, _FINE_LOGGED, context)
    error = run.error
    with np.errstate(over="ignore", invalid="ignore"):
        summary = summarize(scenario, log, error=error, wall_time_s=run.wall_s, fine_log=fine_log)
    summary["end_reason"] = run.end_reason
    stalled = run.end_reason == "stalled"
    summary["stall_cause"] = stall_cause(scenario, log) if stalled else None
    summary["stall_free_way"] = way_is_free(scenario, [log[k][-1] for k in ("x", "y", "z")]) if stalled else None
    from cotransport.diagrams.guarantee import run_guarantee
    summary["guarantee"] = run_guarantee(scenario, log)
    if run.end_reason == "diverged" and not summary["error"]:
        summary["error"] = error = f"diverged: the object left the workspace by more than {_DIVERGED_M} m"
    return RunResult(scenario=scenario, log=log, summary=summary, error=error, fine_log=fine_log)


def _assemble_log(loggers, outputs, context) -> dict:
    state_log = loggers["object_state"].FindLog(context)
    times = state_log.sample_times()
    # Drop duplicate samples (the forced publish may repeat the last time).
    keep = np.concatenate([[True], np.diff(times) > 1e-9])
    times, states = times[keep], state_log.data()[:, keep]
    log = {"time": times}
    for i, name in enumerate(STATE_NAMES):
        log[name] = states[i]
    for logged in outputs:
        if logged.port not in loggers:
            continue
        data_log = loggers[logged.port].FindLog(context)
        t_in, data = data_log.sample_times(), data_log.data()
        keep_in = np.concatenate([[True], np.diff(t_in) > 1e-9])
        t_in, data = t_in[keep_in], data[:, keep_in]
        shifted = np.full((data.shape[0], len(times)), np.nan)
        # The held signal sampled at t_{k+1} is the one that acted over [t_k, t_{k+1}).
        keys, wanted = np.round(t_in, 9), np.round(times[1:], 9)
        j = np.minimum(np.searchsorted(keys, wanted), max(len(keys) - 1, 0))
        found = np.flatnonzero(keys[j] == wanted) if len(keys) else np.zeros(0, int)
        shifted[:, found] = data[:, j[found]]
        if len(times) > 1:
            shifted[:, -1] = shifted[:, -2]
        for i, column in enumerate(logged.columns):
            log[column] = shifted[i]
    return log


def write_log(log: dict, path) -> None:
    """A log (column name -> array) as CSV, 9 significant digits."""
    columns = list(log)
    with Path(path).open("w", newline="") as f:
        csv.writer(f).writerow(columns)
        if len(log[columns[0]]):
            np.savetxt(f, np.column_stack([np.asarray(log[c], float) for c in columns]), fmt="%.9g", delimiter=",",
                       newline="\r\n")  # csv.writer's line ends


def write_run(result: RunResult, out_dir, meshcat=None) -> dict:
    """Write log.csv, log_fine.csv, summary.json (and meshcat.html with a
    Meshcat); returns the paths."""
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    write_log(result.log, out / "log.csv")
    paths = {"log": out / "log.csv", "summary": out / "summary.json"}
    if result.fine_log is not None:
        write_log(result.fine_log, out / "log_fine.csv")
        paths["fine_log"] = out / "log_fine.csv"
    (out / "summary.json").write_text(json.dumps(result.summary, indent=2, default=finite_or_none) + "\n")
    if meshcat is not None:
        (out / "meshcat.html").write_text(meshcat.StaticHtml())
        paths["meshcat"] = out / "meshcat.html"
    return paths


def frame_scene(meshcat, scenario) -> None:
    """Point the Meshcat camera at the workspace from the human's side."""
    lo, hi = np.asarray(scenario.workspace.lower), np.asarray(scenario.workspace.upper)
    middle = np.array([scenario.start.xyz[0], 0.5 * (lo[1] + hi[1]), 0.35])
    meshcat.SetCameraPose(middle + np.array([-1.15, -0.95, 0.75]), middle)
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
