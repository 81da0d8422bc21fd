"""The fast MPC's peers in ``cotransport bench mpc``, each from its own guess.

:class:`CasadiPlanner` is problem (2) as most Python MPC users would write it:
CasADi ``Opti`` with IPOPT, multiple shooting over the same RK4 model
(written again in CasADi's symbols, the same equations as
``object_dynamics.continuous_dynamics``), the same cost (Q_s, Q_i, the
terminal LQR cost), input box, rate limits and first-input bounds, the speed
and tilt limits as soft constraints with the fast planners' L1 penalty, and
every sample point of the object kept ``safety_margin`` outside each
robot-known wall and workspace face (linear) and each box (a squared-hinge
distance; hard, so a start inside the margin has no solution, and an edge
between points may cut a thin box). It knows no inferred obstacle points
(the bench's runs make none).
"""

from __future__ import annotations

import math
import time

import numpy as np

from cotransport.systems.mpc.settings import MpcSettings, Plan, wrapped_target
from cotransport.systems.mpc.terms import first_input_bounds, shifted_guess
from cotransport.systems.model import discrete_step

# The speed and tilt slacks are IPOPT's variables in units of this many m/s
# (rad/s, rad): their L1 penalty is then the fast planners' (slack_weight,
# 1e8 per unit) with a gradient of 1e6, as large as the tracking cost's, which
# IPOPT's gradient scaling handles; a penalty of 1e6 per unit was so soft
# that IPOPT's plans cruised at 0.59 m/s under the 0.25 m/s limit and cost
# 40 % less than plans that kept it.
_SLACK_UNIT = 1e-2


def _dynamics(ca, x, u, params):
    roll, pitch, yaw = x[3], x[4], x[5]
    cr, sr, cp, sp, cy, sy = ca.cos(roll), ca.sin(roll), ca.cos(pitch), ca.sin(pitch), ca.cos(yaw), ca.sin(yaw)
    R = ca.vertcat(ca.horzcat(cy * cp, cy * sp * sr - sy * cr, cy * sp * cr + sy * sr),
                   ca.horzcat(sy * cp, sy * sp * sr + cy * cr, sy * sp * cr - cy * sr),
                   ca.horzcat(-sp, cp * sr, cp * cr))
    v, w = x[6:9], x[9:12]
    J = ca.DM(list(params.inertia_diagonal))
    a_W = u[0:3] / params.mass + ca.DM(list(params.gravity_W))
    wx, wy, wz = w[0], w[1], w[2]
    rpy_dot = ca.vertcat(wx + sr * sp / cp * wy + cr * sp / cp * wz, cr * wy - sr * wz, (sr * wy + cr * wz) / cp)
    D, D_r = params.damping_N_s_per_m, params.rotational_damping_N_m_s_per_rad
    return ca.vertcat(R @ v, rpy_dot, R.T @ a_W - ca.cross(w, v) - (D / params.mass) * v,
                      (u[3:6] - ca.cross(w, J * w) - D_r * w) / J), R


class CasadiPlanner:
    """See the module doc. ``solve`` has the Planner interface (plus an
    optional ``initial_guess``); the Opti problem is built once."""

    def __init__(self, settings: MpcSettings):
        import casadi as ca
        self.settings = s = settings
        self._ca = ca
        N, h = s.horizon, s.time_step
        opti = self._opti = ca.Opti()
        X, U = opti.variable(12, N + 1), opti.variable(6, N)
        self._X, self._U = X, U
        self._S0, self._target = opti.parameter(12), opti.parameter(12)
        self._u0_lower, self._u0_upper = opti.parameter(6), opti.parameter(6)
        speed_slack, tilt_slack = opti.variable(6), opti.variable(2)
        x = ca.MX.sym("x", 12)
        u = ca.MX.sym("u", 6)
        f = ca.Function("f", [x, u], [_dynamics(ca, x, u, s.params)[0]])
        k1 = f(x, u)
        k2 = f(x + 0.5 * h * k1, u)
        k3 = f(x + 0.5 * h * k2, u)
        k4 = f(x + h * k3, u)
        step = ca.Function("step", [x, u], [x + h / 6 * (k1 + 2 * k2 + 2 * k3 + k4)])
        Qs, Qi = ca.DM(s.Qs_full), ca.DM(np.diag(s.Q_i))
        cost = s.slack_weight * _SLACK_UNIT * (ca.sum1(speed_slack) + ca.sum1(tilt_slack))
        speed_excess, tilt_excess = _SLACK_UNIT * speed_slack, _SLACK_UNIT * tilt_slack
        opti.subject_to(X[:, 0] == self._S0)
        opti.subject_to(opti.bounded(0, speed_slack, ca.inf))
        opti.subject_to(opti.bounded(0, tilt_slack, ca.inf))
        limits = ca.DM([s.speed_limit] * 3 + [s.angular_speed_limit] * 3)
        points = s.sample_points_O
        walls = [o for o in s.obstacles.all if o.kind == "wall"]
        for k in range(N):
            opti.subject_to(X[:, k + 1] == step(X[:, k], U[:, k]))
            opti.subject_to(opti.bounded(ca.DM(-s.u_max), U[:, k], ca.DM(s.u_max)))
            if k == 0:
                opti.subject_to(opti.bounded(self._u0_lower, U[:, 0], self._u0_upper))
            elif s.rate_limit is not None:
                opti.subject_to(opti.bounded(ca.DM(-s.rate_limit), U[:, k] - U[:, k - 1], ca.DM(s.rate_limit)))
            e = X[:, k + 1] - self._target
            cost += ca.bilin(Qs, e, e) + ca.bilin(Qi, U[:, k], U[:, k])
            xk = X[:, k + 1]
            _, R = _dynamics(ca, xk, U[:, k], s.params)
            speeds = ca.vertcat(R @ xk[6:9], xk[9:12])
            if math.isfinite(s.speed_limit) and math.isfinite(s.angular_speed_limit):
                opti.subject_to(opti.bounded(-limits - speed_excess, speeds, limits + speed_excess))
            opti.subject_to(opti.bounded(-s.max_tilt - tilt_excess, xk[3:5], s.max_tilt + tilt_excess))
            P = ca.repmat(xk[0:3], 1, len(points)) + R @ ca.DM(points.T)  # (3, m)
            for o in walls:
                opti.subject_to(-(ca.DM(o.normal).T @ (P - ca.repmat(ca.DM(o.point), 1, len(points))))
                                >= s.safety_margin)
            for o in s.boxes:
                lo, hi = ca.DM(o.center - o.half_size), ca.DM(o.center + o.half_size)
                outside = ca.fmax(ca.fmax(ca.repmat(lo, 1, len(points)) - P, P - ca.repmat(hi, 1, len(points))), 0)
                opti.subject_to(ca.sum1(outside ** 2) >= s.safety_margin ** 2)
        if s.terminal_P is not None:
            e = X[:, N] - self._target
            cost += ca.bilin(ca.DM(s.terminal_P), e, e)
        opti.minimize(cost)
        opti.solver("ipopt", {"print_time": False}, {"print_level": 0, "sb": "yes", "max_iter": 300, "tol": 1e-6})

    def solve(self, S, previous: Plan | None = None, inferred_points=None, target=None, u_previous=None,
              initial_guess: Plan | None = None) -> Plan:
        s, opti, N = self.settings, self._opti, self.settings.horizon
        S = np.asarray(S, float)
        opti.set_value(self._S0, S)
        opti.set_value(self._target, wrapped_target(s, S, target))
        lower, upper = first_input_bounds(s, u_previous)
        opti.set_value(self._u0_lower, lower)
        opti.set_value(self._u0_upper, upper)
        if initial_guess is not None:
            x0, u0 = initial_guess.x, initial_guess.u
        else:
            x0, u0 = shifted_guess(previous, S, N)
            for k in range(N):
                x0[k + 1] = discrete_step(x0[k], u0[k], s.time_step, s.params)
        opti.set_initial(self._X, x0.T)
        opti.set_initial(self._U, u0.T)
        start = time.perf_counter()
        try:
            solution = opti.solve()
            u, x, success = solution.value(self._U).T, solution.value(self._X).T, True
        except RuntimeError:
            u, x, success = opti.debug.value(self._U).T, opti.debug.value(self._X).T, False
        return Plan(u=np.atleast_2d(u), x=np.atleast_2d(x), success=success,
                    solve_time_s=time.perf_counter() - start, status="ipopt")
