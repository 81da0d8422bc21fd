"""``cotransport bench mpc``: the fast planner's speed and quality, measured.

States are sampled along closed-loop runs of the shipped scenarios (default,
fig3 with ``mpc_only``, fig4 with ``trust_safe_stop``): at each sampled tick we
keep exactly what the planner saw there (the object state, its warm start, the
inferred points, the waypoint target, the wrench applied last). On those
states, side by side in one process:

* ``fast_update_ms``: the whole FastMpc update (linearisation, condensing,
  the rows, the DAQP solves, extraction), wall clock, over every state
  twice: in a pass of its own before the sparse planner's and again after
  it (no solve runs right after another planner's, whose work would have
  emptied the caches); ``fast_update_cpu_ms`` the same updates' CPU time
  (the thread's), which a busy machine inflates less;
* ``sparse_update_ms``: the same for SparseMpc (Clarabel), on the same
  states, and ``sparse_over_fast_p50``, the ratio of their medians;
* ``local_optimality_check``: the SNOPT reference planner warm started from
  the fast plan (rolled out through the nonlinear model) and the cost ratio
  to it: how far the fast plan is from a local optimum next to it;
* ``peers`` (``peer_comparison``): CasADi Opti + IPOPT
  (:mod:`cotransport.studies.peers`), SNOPT (the reference planner) and the
  sparse Clarabel planner, each from its own guess (its own shifted previous
  plan, else a neutral one; SNOPT the best of those two starts), on an evenly
  spaced subset of the states (``peer_states``), with p50/p99/max, the cost
  ratio fast/peer (true cost of problem (2), median and worst) and failures,
  and ``speedup_p50`` per peer; the fast planner is timed again on the same
  subset for those ratios;
* ``fast_update_breakdown_ms``: the median of each part of the fast update;
* ``max_violation_m``: the deepest overlap of the fast plan's rollout with an
  obstacle the robot knows or the workspace's outside (0 when none): the
  separating-axis depth for a box, the deepest corner for a wall
  (:func:`plan_overlap`), exact for the object's box; and
  ``max_violation_points_m``, the same by the sample points the planners
  constrain (which an edge can pass between into a thin box);
  ``local_optimality_check`` also gives ``violation_over_reference_m``, how
  much deeper the fast plan goes than SNOPT's plan next to it (on a state
  that starts inside the margin or too fast to stop, no plan avoids all of
  it), and each peer its own ``max_violation_m``;
* ``closed_loop``: the runs' own in-loop MPC update times (including the
  LeafSystem) and their minimum clearance to robot-known obstacles.

Timings are medians and percentiles from one run on the same machine; they
depend on its load.
"""

from __future__ import annotations

import cProfile
import dataclasses as dc
import logging
import pstats
import time

import numpy as np
from pydrake.common import RandomGenerator
from pydrake.systems.analysis import ResetIntegratorFromFlags, Simulator
from tqdm import tqdm

from cotransport.diagrams.builder import MakeCollaborativeTransportDiagram
from cotransport.diagrams.clearance import measure_run
from cotransport.diagrams.run import make_meshcat, simulate
from cotransport.diagrams.scenario import ObstacleConfig, load_scenario, shipped_scenario
from cotransport.diagrams.settings import half_size, mpc_settings, obstacle_set
from cotransport.studies.peers import CasadiPlanner
from cotransport.systems.mpc import (FastMpc, MpcDiagnostics, ReferencePlanner, SparseMpc, plan_cost,
                                     plan_overlap, plan_violation)
from cotransport.systems.mpc.fast import FAST_UPDATE_PARTS
from cotransport.systems.model import discrete_step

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
    """The closed loop's smallest clearance, m, to what the robot knows and
    the workspace's faces (problem (2)'s obstacles), by the runs' one measure
    (:mod:`cotransport.diagrams.clearance`) on the planner's states, every Ts."""
    obstacles = obstacle_set(scenario)
    times = scenario.controller.time_step * np.arange(len(states))
    geometry = measure_run(obstacles.known_to("robot").all, half_size(scenario), obstacles.workspace_lower,
                           obstacles.workspace_upper, times, states)
    nearest = geometry.min_distance("robot")
    return float(min(geometry.workspace.min(), np.inf if nearest is None else nearest))


def _rollout(settings, S, u):
    x = [S]
    for uk in u:
        x.append(discrete_step(x[-1], uk, settings.time_step, settings.params))
    return np.array(x)


def benchmark_peers(samples, picks, progress: bool = False) -> dict:
    """Each peer on the same states, each from its own guess (its own previous
    plan shifted when the state before in the same run was its last one, else
    the neutral guess: hold the state, no input), never from the fast plan.
    Returns the peers' timings, cost ratios (the fast plan's true cost over
    the peer's) and failures, and the fast planner's timing on these states."""
    built, last, fast_ms = {}, {}, []
    results = {name: {"ms": [], "ratios": [], "failures": 0, "violations": []}
               for name in ("casadi_ipopt", "snopt_reference", "sparse_clarabel")}
    for i in picks:
        scenario = samples[i][0]
        if scenario.name not in built:
            settings = mpc_settings(scenario)
            built[scenario.name] = (settings, FastMpc(settings), CasadiPlanner(settings), ReferencePlanner(settings),
                                    SparseMpc(settings))
    fast_costs = []
    for i in picks:  # the fast planner in a pass of its own (see benchmark_mpc)
        scenario, S, previous, points, target, u_previous = samples[i]
        settings, fast = built[scenario.name][0:2]
        start = time.perf_counter()
        plan = fast.solve(S, previous, points, target, u_previous)
        fast_ms.append(1000 * (time.perf_counter() - start))
        fast_costs.append(plan_cost(settings, S, plan.u, _rollout(settings, S, plan.u), points, target))
    iterator = list(zip(picks, fast_costs))
    if progress:
        iterator = tqdm(iterator, desc="bench peers", unit="state")
    for i, fast_cost in iterator:
        scenario, S, previous, points, target, u_previous = samples[i]
        settings, _, casadi, reference, sparse = built[scenario.name]
        for name, solver in (("casadi_ipopt", casadi), ("snopt_reference", reference), ("sparse_clarabel", sparse)):
            own = last.get((scenario.name, name))  # its own last plan in this run, shifted by the solver
            guesses = [None, own] if name == "snopt_reference" and own is not None else [own]
            best, elapsed = None, 0.0
            for guess in guesses:  # SNOPT: the best of its starts, the time of all of them
                start = time.perf_counter()
                try:
                    peer = solver.solve(S, guess, points, target, u_previous)
                except RuntimeError:
                    peer = None
                elapsed += time.perf_counter() - start
                if peer is not None and peer.success:
                    rollout = _rollout(settings, S, peer.u)
                    cost = plan_cost(settings, S, peer.u, rollout, points, target)
                    if best is None or cost < best[0]:
                        best = (cost, peer, max(0.0, plan_overlap(settings, rollout[1:])))
            results[name]["ms"].append(1000 * elapsed)
            if best is None:
                results[name]["failures"] += 1
                last.pop((scenario.name, name), None)
            else:
                results[name]["ratios"].append(fast_cost / best[0])
                results[name]["violations"].append(best[2])
                last[(scenario.name, name)] = best[1]
    fast_p50 = float(np.median(fast_ms))
    peers = {}
    for name, r in results.items():
        peers[name] = {**_percentiles(r["ms"]), "failures": r["failures"],
                       "cost_ratio_median": float(np.median(r["ratios"])) if r["ratios"] else None,
                       "cost_ratio_worst": float(np.max(r["ratios"])) if r["ratios"] else None,
                       "max_violation_m": float(np.max(r["violations"])) if r["violations"] else None}
    return {"states": len(picks), "fast_update_ms": _percentiles(fast_ms), "peers": peers,
            "speedup_p50": {name: p["p50"] / fast_p50 for name, p in peers.items()}}


def benchmark_mpc(n_states: int = 200, progress: bool = False, with_reference: bool = True,
                  run_seconds: float | None = None, peer_states: int = 40) -> dict:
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
    for i in picks:
        scenario = samples[i][0]
        if scenario.name not in planners:
            settings = mpc_settings(scenario)
            planners[scenario.name] = (settings, FastMpc(settings), SparseMpc(settings), ReferencePlanner(settings))

    def timed_pass(which: int, description: str):
        """Every picked state through one planner, timed; each planner has a
        pass of its own, so no solve runs on caches another planner filled."""
        plans, times, cpu_times = [], [], []
        iterator = picks
        if progress:
            iterator = tqdm(picks, desc=description, unit="state")
        for i in iterator:
            scenario, S, previous, points, target, u_previous = samples[i]
            planner = planners[scenario.name][which]
            cpu_start, start = time.thread_time(), time.perf_counter()
            plans.append(planner.solve(S, previous, points, target, u_previous))
            times.append(1000 * (time.perf_counter() - start))
            cpu_times.append(1000 * (time.thread_time() - cpu_start))
        return plans, times, cpu_times

    # The fast planner before and after the sparse one (its times pooled), so
    # that a drift in the machine's load shows in both.
    fast_plans, fast_ms, fast_cpu_ms = timed_pass(1, "bench mpc: fast")
    _, sparse_ms, _ = timed_pass(2, "bench mpc: sparse")
    _, fast_again_ms, fast_again_cpu_ms = timed_pass(1, "bench mpc: fast again")
    fast_ms += fast_again_ms
    fast_cpu_ms += fast_again_cpu_ms
    reference_ms, ratios, violations, point_violations, breakdown, over_reference = [], [], [], [], [], []
    fast_fell_back = sum("then sparse" in plan.status for plan in fast_plans)
    reference_failures = 0
    iterator = zip(picks, fast_plans)
    if progress:
        iterator = tqdm(list(iterator), desc="bench mpc: reference", unit="state")
    for i, plan in iterator:
        scenario, S, previous, points, target, u_previous = samples[i]
        settings, _, _, reference = planners[scenario.name]
        if plan.timings:
            breakdown.append([1000 * plan.timings[part] for part in FAST_UPDATE_PARTS])
        rollout = [S]
        for u in plan.u:
            rollout.append(discrete_step(rollout[-1], u, settings.time_step, settings.params))
        rollout = np.array(rollout)
        violations.append(max(0.0, plan_overlap(settings, rollout[1:])))
        point_violations.append(max(0.0, plan_violation(settings, rollout[1:])))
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
                reference_overlap = max(0.0, plan_overlap(settings, _rollout(settings, S, ref.u)[1:]))
                over_reference.append(violations[-1] - reference_overlap)
    report = {
        "states": int(len(picks)),
        "fast_update_ms": _percentiles(fast_ms),
        "fast_update_cpu_ms": _percentiles(fast_cpu_ms),
        # The median of each part of the fast update (they need not add up to
        # the update's median), and the parts' share of the summed medians.
        "fast_update_breakdown_ms": dict(zip(FAST_UPDATE_PARTS, np.median(breakdown, axis=0).tolist())),
        "fast_steps_solved_by_sparse": fast_fell_back,
        "sparse_update_ms": _percentiles(sparse_ms),
        "sparse_over_fast_p50": float(np.median(sparse_ms) / np.median(fast_ms)),
        "max_violation_m": float(max(violations)),
        "max_violation_points_m": float(max(point_violations)),
        "closed_loop": {"mpc_update_ms_in_diagram": _percentiles(in_loop_ms),
                        "min_clearance_robot_known_m": clearances},
        "runs": [f"{name}:{policy}:{duration}s" for name, policy, duration in BENCH_RUNS],
    }
    if with_reference:
        # SNOPT warm-started from the fast plan's rollout: how far the fast
        # plan is from a local optimum next to it (not its quality: see peers).
        report["local_optimality_check"] = {
            "reference_ms": _percentiles(reference_ms),
            "cost_ratio": {"median": float(np.median(ratios)), "worst": float(np.max(ratios)),
                           "states_compared": len(ratios)},
            "violation_over_reference_m": {"worst": float(np.max(over_reference)) if over_reference else None},
            "reference_failures": reference_failures}
    if peer_states > 0:
        peer_picks = picks[np.linspace(0, len(picks) - 1, min(peer_states, len(picks))).round().astype(int)]
        report["peer_comparison"] = benchmark_peers(samples, peer_picks, progress)
        report["peers"] = report["peer_comparison"]["peers"]
        report["speedup_p50"] = report["peer_comparison"]["speedup_p50"]
    return report


SCALING_HORIZONS = (10, 20, 40)
SCALING_BOXES = (0, 2, 4, 8)


def scaling_scenario(boxes: int):
    """The default scenario with ``boxes`` robot-known boxes beside its path
    (within the planner's activation distance, out of the way)."""
    scenario = load_scenario(shipped_scenario("default"), check_reach=False)
    scenario.obstacles = [ObstacleConfig(name=f"box{i}", kind="box", known_by="robot",
                                         center=[0.55 + (0.32 if i % 2 else -0.32), 0.3 - 0.6 * i / max(boxes, 1), 0.45],
                                         size=[0.1, 0.1, 0.1]) for i in range(boxes)]
    return scenario


def benchmark_scaling(steps: int = 40, progress: bool = False) -> dict:
    """The fast update's p50 (ms) over horizons and numbers of robot-known
    boxes, each in a closed loop of ``steps`` updates on the planning model
    from the default scenario's start, and the fitted growth: time ~ N^a (no
    box), and the added time per box at N = 20."""
    logging.getLogger("drake").setLevel(logging.WARNING)
    grid = {}
    cases = [(N, b) for N in SCALING_HORIZONS for b in SCALING_BOXES]
    if progress:
        cases = tqdm(cases, desc="bench scaling", unit="case")
    for N, boxes in cases:
        scenario = scaling_scenario(boxes)
        scenario.controller.mpc.horizon = N
        settings = mpc_settings(scenario)
        planner = FastMpc(settings)
        S, previous, times = scenario.start_state.copy(), None, []
        for _ in range(steps):
            start = time.perf_counter()
            plan = planner.solve(S, previous, None, settings.waypoint_target(0), None if previous is None
                                 else previous.u[0])
            times.append(1000 * (time.perf_counter() - start))
            previous = plan
            S = discrete_step(S, plan.u[0], settings.time_step, settings.params)
        grid[f"N={N},boxes={boxes}"] = float(np.median(times[2:]))
    none = [grid[f"N={N},boxes=0"] for N in SCALING_HORIZONS]
    exponent = float(np.polyfit(np.log(SCALING_HORIZONS), np.log(none), 1)[0])
    at20 = [grid[f"N=20,boxes={b}"] for b in SCALING_BOXES]
    per_box = float(np.polyfit(SCALING_BOXES, at20, 1)[0])
    return {"p50_ms": grid, "horizon_exponent_no_box": exponent, "ms_per_box_at_N20": per_box,
            "N40_over_N20": grid["N=40,boxes=0"] / grid["N=20,boxes=0"],
            "boxes8_over_boxes0_at_N20": grid["N=20,boxes=8"] / grid["N=20,boxes=0"], "steps": steps}


# The Drake callbacks of each system: its share of a run's wall time is their
# cumulative time under the profiler (upstream outputs they evaluate are held
# states, so little is counted twice).
SIM_CALLBACKS = {
    "mpc": ("systems/mpc/system.py", "_update"),
    "arbiter": ("systems/arbiter/arbitration.py", "_calc_decision"),
    "safety_filter": ("systems/safety/filter.py", "filter"),
    "human": ("systems/humans/blended.py", "_update"),
    "arm": ("systems/arm/ur5e.py", ("_follow", "_calc_torques")),
    "object_dynamics": ("systems/model/object_dynamics.py", "DoCalcTimeDerivatives"),
    "drawing": ("diagrams/drawing.py", "_draw"),
}


def benchmark_sim(duration_s: float = 5.0, with_meshcat: bool = True) -> dict:
    """Simulated seconds per wall second for each shipped scenario (the arm
    on, the default configuration, a Meshcat recording if asked), the share
    of wall time per system (from a second, profiled run), and the same run
    with the dynamic arm (``dynamic_arm``: its wall time over the kinematic
    arm's, measured one after the other)."""
    logging.getLogger("drake").setLevel(logging.WARNING)
    report = {}
    for name in ("default", "fig3_box_known_to_human", "fig4_wall_unknown_to_human"):
        scenario = load_scenario(shipped_scenario(name), check_reach=False)
        scenario.simulation.stop_at_target = False
        scenario.simulation.stall_timeout_s = 0.0
        meshcat = make_meshcat() if with_meshcat else None
        start = time.perf_counter()
        simulate(scenario, meshcat=meshcat, duration_s=duration_s)
        wall = time.perf_counter() - start
        profile = cProfile.Profile()
        profile.enable()
        profiled_start = time.perf_counter()
        simulate(scenario, meshcat=meshcat, duration_s=duration_s)
        profiled_wall = time.perf_counter() - profiled_start
        profile.disable()
        stats = pstats.Stats(profile).stats
        shares = {}
        for system, (path, functions) in SIM_CALLBACKS.items():
            functions = (functions,) if isinstance(functions, str) else functions
            cumulative = sum(entry[3] for (file, _, function), entry in stats.items()
                             if file.replace("\\", "/").endswith(path) and function in functions)
            shares[system] = cumulative / profiled_wall
        shares["simulator_and_other"] = max(0.0, 1.0 - sum(shares.values()))
        report[name] = {"simulated_s": duration_s, "wall_s": wall, "sim_s_per_wall_s": duration_s / wall,
                        "wall_share": shares}
        # The same run with the arm as a plant (robot.arm: dynamic), right after.
        dynamic = load_scenario(shipped_scenario(name), check_reach=False, **{"robot.arm": "dynamic"})
        dynamic.simulation.stop_at_target = False
        dynamic.simulation.stall_timeout_s = 0.0
        start = time.perf_counter()
        simulate(dynamic, meshcat=meshcat, duration_s=duration_s)
        dynamic_wall = time.perf_counter() - start
        report[name]["dynamic_arm"] = {"wall_s": dynamic_wall, "sim_s_per_wall_s": duration_s / dynamic_wall,
                                       "wall_over_kinematic": dynamic_wall / wall}
    return report
