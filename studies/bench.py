"""``cotransport bench mpc``: the fast planner's speed and quality, measured.

States are sampled along closed-loop runs of the shipped scenarios (default,
fig3 with ``mpc_only``, fig4 with ``trust_safe_stop``): at each sampled tick we
keep exactly what the planner saw there (the object state, its warm start, the
inferred points, the waypoint target, the wrench applied last). On those
states, side by side in one process:

* ``fast_update_ms``: the whole FastMpc update (linearisation, condensing,
  coefficient updates, the DAQP solves, extraction), wall clock;
* ``sparse_update_ms``: the same for SparseMpc (Clarabel), on the same
  states, and ``sparse_over_fast_p50``, the ratio of their medians;
* ``reference_ms``: the SNOPT reference planner on the same state, warm
  started from the fast plan (rolled out through the nonlinear model), so
  that it measures how far the fast plan is from a local optimum next to it;
* ``cost_ratio``: the true cost of problem (2) (nonlinear dynamics rolled out
  from the fast plan's inputs) over the reference's;
* ``max_violation_m``: the deepest penetration of the fast plan's rollout into
  an obstacle the robot knows (0 when none);
* ``closed_loop``: the runs' own in-loop MPC update times (including the
  LeafSystem) and their minimum clearance to robot-known obstacles.

Timings are medians and percentiles from one run on the same machine; they
depend on its load.
"""

from __future__ import annotations

import dataclasses as dc
import logging
import time

import numpy as np
from pydrake.common import RandomGenerator
from pydrake.systems.analysis import ResetIntegratorFromFlags, Simulator

from cotransport.diagrams.builder import MakeCollaborativeTransportDiagram
from cotransport.diagrams.scenario import load_scenario, shipped_scenario
from cotransport.diagrams.settings import mpc_settings
from cotransport.systems.mpc import (FastMpc, MpcDiagnostics, ReferencePlanner, SparseMpc, plan_cost,
                                     plan_violation)
from cotransport.systems.object_dynamics import discrete_step
from cotransport.systems.obstacles import object_box_penetrations, object_points_W, object_surface_points

BENCH_RUNS = (("default", "trust_safe_stop", 6.0),
              ("fig3_box_known_to_human", "mpc_only", 6.0),
              ("fig4_wall_unknown_to_human", "trust_safe_stop", 6.0))


def _percentiles(values_ms) -> dict:
    v = np.asarray(values_ms, float)
    return {"p50": float(np.percentile(v, 50)), "p99": float(np.percentile(v, 99)), "max": float(v.max())}


def sample_planner_inputs(name: str, policy: str, duration_s: float):
    """Run one scenario and record, at every tick, what the MPC update saw."""
    scenario = load_scenario(shipped_scenario(name), check_reach=False, **{"controller.policy": policy})
    scenario.robot.simulate_arm = False
    diagram = MakeCollaborativeTransportDiagram(scenario)
    simulator = Simulator(diagram)
    ResetIntegratorFromFlags(simulator, "runge_kutta3", scenario.controller.time_step).set_fixed_step_mode(True)
    context = simulator.get_mutable_context()
    diagram.SetRandomContext(context, RandomGenerator(scenario.simulation.seed))
    mpc = diagram.GetSubsystemByName("mpc")
    mpc_context = mpc.GetMyContextFromRoot(context)
    samples, update_ms, states = [], [], []
    Ts = scenario.controller.time_step
    for k in range(1, int(round(duration_s / Ts))):
        try:
            simulator.AdvanceTo(k * Ts)  # the update at k Ts has not run yet
        except Exception:
            break
        memory = mpc_context.get_abstract_state(0).get_value()
        S = mpc.GetInputPort("object_state").Eval(mpc_context).copy()
        points = mpc.GetInputPort("inferred_obstacle_points").Eval(mpc_context).copy()
        target = mpc.settings.waypoint_target(memory.waypoint, memory.route)
        samples.append((scenario, S, memory.plan, points, target, memory.u_star.copy()))
        states.append(S)
        if k > 1:
            update_ms.append(float(MpcDiagnostics(memory.diagnostics).update_ms))
    return scenario, samples, update_ms, _robot_known_clearance(scenario, np.array(states))


def _robot_known_clearance(scenario, states: np.ndarray) -> float:
    """The closed loop's smallest clearance, m, to what the robot knows: boxes
    by the exact box-box test (a lower bound on the distance), walls and the
    workspace faces on a fine grid of the object's surface."""
    settings = mpc_settings(scenario)
    half = settings.half_size
    clearance = [-object_box_penetrations(states, half, box).max() for box in settings.boxes]
    if len(settings.half_spaces):
        points = object_surface_points(half, per_edge=7)
        for S in states:
            clearance.append(settings.half_spaces.distances(object_points_W(S, points))[0].min())
    return float(min(clearance))


def benchmark_mpc(n_states: int = 200, progress: bool = False, with_reference: bool = True,
                  run_seconds: float | None = None) -> dict:
    """The report described in the module doc; ``run_seconds`` shortens the
    sampled runs (default: BENCH_RUNS' 6 s each)."""
    logging.getLogger("drake").setLevel(logging.WARNING)
    samples, in_loop_ms, clearances = [], [], {}
    for name, policy, duration in BENCH_RUNS:
        duration = duration if run_seconds is None else run_seconds
        _, run_samples, update_ms, clearance = sample_planner_inputs(name, policy, duration)
        samples += run_samples
        in_loop_ms += update_ms
        clearances[f"{name}:{policy}"] = clearance
    picks = np.linspace(0, len(samples) - 1, min(n_states, len(samples))).round().astype(int)
    planners = {}
    fast_ms, sparse_ms, reference_ms, ratios, violations = [], [], [], [], []
    fast_fell_back = 0
    reference_failures = 0
    iterator = picks
    if progress:
        from tqdm import tqdm
        iterator = tqdm(picks, desc="bench mpc", unit="state")
    for i in iterator:
        scenario, S, previous, points, target, u_previous = samples[i]
        key = scenario.name
        if key not in planners:
            settings = mpc_settings(scenario)
            planners[key] = (settings, FastMpc(settings), SparseMpc(settings), ReferencePlanner(settings))
        settings, fast, sparse, reference = planners[key]
        start = time.perf_counter()
        sparse.solve(S, previous, points, target, u_previous)
        sparse_ms.append(1000 * (time.perf_counter() - start))
        start = time.perf_counter()
        plan = fast.solve(S, previous, points, target, u_previous)
        fast_ms.append(1000 * (time.perf_counter() - start))
        if "then sparse" in plan.status:
            fast_fell_back += 1
        rollout = [S]
        for u in plan.u:
            rollout.append(discrete_step(rollout[-1], u, settings.time_step, settings.params))
        rollout = np.array(rollout)
        violations.append(max(0.0, plan_violation(settings, rollout[1:])))
        if with_reference:
            start = time.perf_counter()
            try:
                ref = reference.solve(S, previous, points, target, u_previous,
                                      initial_guess=dc.replace(plan, x=rollout))
            except RuntimeError:
                reference_failures += 1
                continue
            reference_ms.append(1000 * (time.perf_counter() - start))
            if not ref.success:
                reference_failures += 1
            else:
                ratios.append(plan_cost(settings, S, plan.u, rollout, points, target) / ref.cost)
    report = {
        "states": int(len(picks)),
        "fast_update_ms": _percentiles(fast_ms),
        "fast_steps_solved_by_sparse": fast_fell_back,
        "sparse_update_ms": _percentiles(sparse_ms),
        "sparse_over_fast_p50": float(np.median(sparse_ms) / np.median(fast_ms)),
        "max_violation_m": float(max(violations)),
        "closed_loop": {"mpc_update_ms_in_diagram": _percentiles(in_loop_ms),
                        "min_clearance_robot_known_m": clearances},
        "runs": [f"{name}:{policy}:{duration}s" for name, policy, duration in BENCH_RUNS],
    }
    if with_reference:
        report["reference_ms"] = _percentiles(reference_ms)
        report["speedup_p50"] = report["reference_ms"]["p50"] / report["fast_update_ms"]["p50"]
        report["cost_ratio"] = {"median": float(np.median(ratios)), "worst": float(np.max(ratios)),
                                "states_compared": len(ratios)}
        report["reference_failures"] = reference_failures
    return report
