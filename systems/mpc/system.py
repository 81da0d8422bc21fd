"""MpcPlanner: the LeafSystem that runs a :class:`Planner` every Ts and splits
its result by equations (3) and (4)."""

from __future__ import annotations

import dataclasses as dc
import time

import numpy as np
from pydrake.common.containers import namedview
from pydrake.common.value import Value
from pydrake.systems.framework import LeafSystem

from cotransport.systems.mpc.settings import MpcSettings, Plan, Planner
from cotransport.systems.mpc.terms import braking_input

DIAGNOSTIC_NAMES = ("solver_success", "solve_ms", "update_ms", "iterations", "fallback", "cost",
                    "waypoints_ahead")

FALLBACK_NONE, FALLBACK_SHIFTED, FALLBACK_BRAKE = 0, 1, 2

_WAYPOINT_REACHED_M = 0.05

MpcDiagnostics = namedview("MpcDiagnostics", DIAGNOSTIC_NAMES)


@dc.dataclass
class MpcMemory:
    """The planner's abstract state: its last plan (the warm start) and outputs."""

    plan: Plan | None = None
    u_star: np.ndarray = dc.field(default_factory=lambda: np.zeros(6))
    diagnostics: np.ndarray = dc.field(default_factory=lambda: np.zeros(len(DIAGNOSTIC_NAMES)))
    fallback_streak: int = 0
    waypoint: int = 0  # index into the route of the waypoint tracked
    route: np.ndarray | None = None  # the route planned at the last tick, from where the object was


class MpcPlanner(LeafSystem):
    """Solves problem (2) every Ts; equations (3) and (4) split the result.

    Input ports:
        object_state (12): S_t, see object_dynamics.
        inferred_obstacle_points (abstract, (n, 3) array, W, m): the arbiter's
            virtual obstacle points of equation (6); may be empty.
    Output ports (zero-order hold, updated at every multiple of Ts):
        u_star (6): u*_t, the total optimal wrench (force W N, torque O N·m).
        u_hat_h (6): p u*_t, the estimated human wrench, equation (3).
        u_star_r (6): u*_t - u_hat_h, the robot's share, equation (4).
        planned_trajectory (abstract, (N + 1, 12) array): S_0..S_N of the plan.
        diagnostics (7): solver success (0/1), solver ms, whole update ms,
            iterations, fallback (0 none, 1 shifted previous plan, 2 brake), cost,
            the route's waypoints still ahead of the target (0: tracking the target).

    A failed or over-budget solve never reaches the outputs: the previous
    plan shifted by one step is used while it lasts, then a braking input.

    The plan tracks the waypoints of a route over (or under) the boxes the
    robot knows, then the target (``MpcSettings.route_from``). The route is
    planned at every tick from where the object is, so it only holds
    waypoints for boxes still in the way: a box passed, or one the human led
    the object around, drops out, and the plan never pulls the object back
    to a via point it has gone past (with the way to the target free it
    tracks the target itself). A via point within 5 cm is taken as reached
    and the next one is tracked. The route and the waypoint tracked live in
    the Context (the abstract state), with the last plan.
    """

    def __init__(self, planner: Planner, p: float, time_step: float, solve_time_budget_s: float):
        super().__init__()
        self._planner = planner
        self._settings = planner.settings
        self._p = p
        self._budget = solve_time_budget_s
        self._state_port = self.DeclareVectorInputPort("object_state", 12)
        self._points_port = self.DeclareAbstractInputPort(
            "inferred_obstacle_points", Value(np.zeros((0, 3))))
        self._memory_index = self.DeclareAbstractState(Value(MpcMemory()))
        self.DeclarePeriodicUnrestrictedUpdateEvent(time_step, 0.0, self._update)
        ticket = {self.abstract_state_ticket(self._memory_index)}
        self.DeclareVectorOutputPort("u_star", 6, self._calc_u_star, prerequisites_of_calc=ticket)
        self.DeclareVectorOutputPort("u_hat_h", 6, self._calc_u_hat_h, prerequisites_of_calc=ticket)
        self.DeclareVectorOutputPort("u_star_r", 6, self._calc_u_star_r, prerequisites_of_calc=ticket)
        self.DeclareAbstractOutputPort("planned_trajectory", lambda: Value(np.zeros((0, 12))),
                                       self._calc_plan, prerequisites_of_calc=ticket)
        self.DeclareVectorOutputPort("diagnostics", len(DIAGNOSTIC_NAMES), self._calc_diagnostics,
                                     prerequisites_of_calc=ticket)

    @property
    def settings(self) -> MpcSettings:
        return self._settings

    def _memory(self, context) -> MpcMemory:
        return context.get_abstract_state(self._memory_index).get_value()

    def _update(self, context, state):
        start = time.perf_counter()
        S = self._state_port.Eval(context)
        points = self._points_port.Eval(context)
        old = self._memory(context)
        route, waypoint = self._settings.route_from(S[0:3]), 0
        while route is not None and waypoint < len(route) - 1 and \
                np.linalg.norm(S[0:3] - route[waypoint]) < _WAYPOINT_REACHED_M:
            waypoint += 1
        try:
            plan = self._planner.solve(S, old.plan, points, self._settings.waypoint_target(waypoint, route),
                                       old.u_star)
        except Exception as e:  # a solver crash must not reach the actuators
            plan = Plan(u=np.zeros((self._settings.horizon, 6)), x=np.tile(S, (self._settings.horizon + 1, 1)),
                        success=False, status=f"exception: {e}")
        elapsed = time.perf_counter() - start
        fallback = FALLBACK_NONE
        ok = plan.success and np.all(np.isfinite(plan.u)) and elapsed <= self._budget
        if ok:
            u_star, streak = plan.u[0], 0
        elif old.plan is not None and old.plan.success and old.fallback_streak + 1 < len(old.plan.u):
            streak = old.fallback_streak + 1
            plan = dc.replace(old.plan, u=np.vstack([old.plan.u[1:], old.plan.u[-1:]]),
                              x=np.vstack([S, old.plan.x[2:], old.plan.x[-1:]]))
            u_star, fallback = plan.u[0], FALLBACK_SHIFTED
        else:
            streak = old.fallback_streak + 1
            u_star, fallback = braking_input(self._settings, S), FALLBACK_BRAKE
            plan = None
        total_ms = 1000 * (time.perf_counter() - start)
        diagnostics = np.array([float(ok), 1000 * (plan.solve_time_s if plan else 0.0), total_ms,
                                plan.iterations if plan else 0, fallback,
                                plan.cost if plan else np.nan,
                                0 if route is None else len(route) - 1 - waypoint])
        state.get_mutable_abstract_state(self._memory_index).set_value(
            MpcMemory(plan=plan, u_star=np.asarray(u_star, float).copy(), diagnostics=diagnostics,
                      fallback_streak=streak, waypoint=waypoint, route=route))

    def _calc_u_star(self, context, output):
        output.SetFromVector(self._memory(context).u_star)

    def _calc_u_hat_h(self, context, output):
        output.SetFromVector(self._p * self._memory(context).u_star)

    def _calc_u_star_r(self, context, output):
        output.SetFromVector((1.0 - self._p) * self._memory(context).u_star)

    def _calc_plan(self, context, output):
        plan = self._memory(context).plan
        output.set_value(np.zeros((0, 12)) if plan is None else plan.x)

    def _calc_diagnostics(self, context, output):
        output.SetFromVector(self._memory(context).diagnostics)

