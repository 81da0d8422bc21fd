"""The simulated object (DiscreteObjectDynamics, kernels.object_step) against
a fine reference integration of equation (1), and the order of a tick."""

import numpy as np
import pytest
from pydrake.systems.analysis import Simulator
from pydrake.systems.framework import DiagramBuilder, LeafSystem
from scipy.integrate import solve_ivp

from cotransport.systems.model import DiscreteObjectDynamics, ObjectModel, object_model
from cotransport.systems.model.kernels import STEP_OK, object_step
from cotransport.systems.model.object_dynamics import (EulerSingularityError, RigidBodyParameters,
                                                       continuous_dynamics, discrete_step)

# The default scenario's box: 10 kg, 0.6 x 0.3 x 0.1 m.
PARAMS = RigidBodyParameters(10.0, (10 / 12 * (0.3**2 + 0.1**2), 10 / 12 * (0.6**2 + 0.1**2),
                                    10 / 12 * (0.6**2 + 0.3**2)))
U_MAX = np.array([170.0, 170, 170, 25, 25, 25])  # U^r + U^h at the defaults
H = 0.002
# One 2 ms step from a state within the filter's bounds (speed 1 m/s, rates
# 1 rad/s) under any held wrench of U^r + U^h: measured worst 3.5e-11 m,
# 7.4e-11 rad, 1.1e-9 m/s, 6e-10 rad/s; the filter's rows keep 1 um and
# 1 um/s of room (docs/safety.md, *What lies outside*).
STEP_BOUND = np.array([1e-10] * 3 + [2e-10] * 3 + [3e-9] * 3 + [2e-9] * 3)


def _reference(S0, u, h, params=PARAMS):
    """Equation (1) with u held over h: DOP853 at rtol 1e-13."""
    sol = solve_ivp(lambda t, s: continuous_dynamics(s, u, params), (0.0, h), S0, rtol=1e-13, atol=1e-15,
                    method="DOP853")
    return sol.y[:, -1]


def _step(S, u_h, u_r=np.zeros(6), h=H, steps=1, params=PARAMS):
    y, status, _ = object_step(np.append(S, 0.0), u_h, u_r, h, steps, object_model(params))
    assert status == STEP_OK
    return y[:-1]


def test_one_step_is_within_its_bound_of_the_exact_flow_at_the_filters_limits():
    rng = np.random.default_rng(1)
    worst = np.zeros(12)
    for _ in range(200):
        S0 = np.concatenate([rng.uniform(-0.5, 0.5, 3), rng.uniform(-1, 1, 3), rng.uniform(-1, 1, 3) / np.sqrt(3),
                             rng.uniform(-1, 1, 3)])
        u = rng.choice([-1.0, 1.0], 6) * U_MAX  # the corners of the box: the largest accelerations
        split = rng.uniform(0, 1, 6)
        worst = np.maximum(worst, np.abs(_step(S0, split * u, (1 - split) * u) - _reference(S0, u, H)))
    assert np.all(worst <= STEP_BOUND), worst
    assert worst.max() > 1e-13  # the reference resolves the step's error: the check can fail


def test_a_six_second_run_stays_near_the_exact_trajectory():
    """Held wrenches switching every 50 ms for 6 s, against the exact flow
    from the same start: the error grows with the run, the 2 ms steps keep it
    at micrometres."""
    rng = np.random.default_rng(0)
    S0 = np.concatenate([[0.5, 0.3, 0.45], rng.uniform(-0.3, 0.3, 3), rng.uniform(-0.5, 0.5, 3),
                         rng.uniform(-1, 1, 3)])
    wrenches = rng.uniform(-1, 1, (120, 6)) * U_MAX * np.array([0.3] * 3 + [0.02] * 3)
    x, exact = S0.copy(), S0.copy()
    for u in wrenches:
        for _ in range(25):
            x = _step(x, u)
        exact = _reference(exact, u, 0.05)
    assert np.linalg.norm(x - S0) > 1.0  # it moved
    np.testing.assert_allclose(x, exact, atol=1e-6)


def test_equation_one_model_is_the_planners_rk4():
    """Without the admittance's terms the step is equation (1)'s RK4
    (object_dynamics.discrete_step, the planner's scheme), to rounding."""
    rng = np.random.default_rng(2)
    params = RigidBodyParameters(4.0, (0.05, 0.11, 0.13), (0.0, 0.0, -9.81))
    for _ in range(20):
        S = rng.uniform(-0.5, 0.5, 12)
        u_h, u_r = rng.normal(size=6) * 5, rng.normal(size=6) * 5
        np.testing.assert_allclose(_step(S, u_h, u_r, h=0.05, steps=3, params=params),
                                   discrete_step(S, u_h + u_r, 0.05, params, substeps=3), rtol=0, atol=1e-13)


def _admittance_rhs(x, u_h, u_r, m, J, g, Mv, Jv, D, Dr, tau, c):
    """The object held by an admittance controller, written out independently:
    the wrist reads r = u^h + m g - (1 - c) m a_W (torque tau^h - (1 - c)(J w'
    + w x J w)), the controller renders M_v a_W = y + F_r - D v_W and J_v w'
    = y_tau + tau_r - D_r w, y the reading's low-pass."""
    from cotransport.systems.model.rotations import rotation_matrix_WB
    rpy, v, w, F_lp, T_lp = x[3:6], x[6:9], x[9:12], x[12:15], x[15:18]
    R = rotation_matrix_WB(rpy)
    a_W = (F_lp + u_r[0:3] - D * (R @ v)) / Mv
    w_dot = (T_lp + u_r[3:6] - Dr * w) / Jv
    S_dot = continuous_dynamics(x[0:12], np.zeros(6), PARAMS)  # the kinematics
    S_dot[6:9] = R.T @ a_W - np.cross(w, v)
    S_dot[9:12] = w_dot
    reading_F = u_h[0:3] + m * np.asarray(g) - (1 - c) * m * a_W
    reading_T = u_h[3:6] - (1 - c) * (J * w_dot + np.cross(w, J * w))
    return np.concatenate([S_dot, (reading_F - F_lp) / tau, (reading_T - T_lp) / tau])


def _admittance_model(Mv, Jv, D, Dr, tau, c):
    model = ObjectModel(object_model(PARAMS).copy())
    model.virtual_mass, model.damping, model.rotational_damping, model.lowpass_time_constant_s = Mv, D, Dr, tau
    model.inertia_compensation = c
    model[8:11] = Jv
    return model[:]


@pytest.mark.parametrize("c", [0.0, 0.6])
def test_the_admittance_is_a_parameter_change_and_six_states(c):
    m, J, g = PARAMS.mass, np.asarray(PARAMS.inertia_diagonal), PARAMS.gravity_W
    Mv, Jv, D, Dr, tau = 15.0, np.array([0.3, 0.4, 0.5]), 40.0, 2.0, 0.01
    rng = np.random.default_rng(3)
    x0 = np.concatenate([rng.uniform(-0.3, 0.3, 12), rng.normal(size=6) * [5, 5, 5, 0.5, 0.5, 0.5]])
    u_h, u_r = rng.normal(size=6) * [20, 20, 20, 2, 2, 2], rng.normal(size=6) * [20, 20, 20, 2, 2, 2]
    # Fine steps: this checks the model; at 2 ms the 10 ms low-pass's RK4 error is ~1e-5 N.
    y, status, _ = object_step(np.append(x0, 0.0), u_h, u_r, 0.05, 250, _admittance_model(Mv, Jv, D, Dr, tau, c))
    exact = solve_ivp(lambda t, x: _admittance_rhs(x, u_h, u_r, m, J, g, Mv, Jv, D, Dr, tau, c), (0, 0.05), x0,
                      rtol=1e-12, atol=1e-14, method="DOP853").y[:, -1]
    assert status == STEP_OK and np.linalg.norm(y[12:18] - x0[12:18]) > 1.0  # the low-pass moved
    np.testing.assert_allclose(y[:-1], exact, rtol=0, atol=1e-8)


def test_a_fast_wrist_filter_makes_the_admittance_a_heavier_damped_body():
    """With the reading's low-pass much faster than the motion and no
    compensation, the held object moves as one body of mass M_v + m under
    u^h + u^r + m g - D v: the object's inertia counted once."""
    Mv, D = 11.25, 400.0
    model = _admittance_model(Mv, 0.5, D, 1.0, 1e-4, 0.0)
    u_h, u_r = np.array([30.0, -10.0, 5.0, 0, 0, 0]), np.array([10.0, 0.0, PARAMS.mass * 9.81, 0, 0, 0])
    x = np.concatenate([[0.5, 0.0, 0.4], np.zeros(9), u_h[0:3] + PARAMS.mass * np.asarray(PARAMS.gravity_W), np.zeros(3)])
    y, status, _ = object_step(np.append(x, 0.0), u_h, u_r, 0.5, 25000, model)
    total = Mv + PARAMS.mass
    force = u_h[0:3] + u_r[0:3] + PARAMS.mass * np.asarray(PARAMS.gravity_W)
    # v(t) = F/D (1 - exp(-D t / (M_v + m))), p(t) its integral.
    t = 0.5
    v = force / D * (1 - np.exp(-D * t / total))
    p = x[0:3] + force / D * (t - total / D * (1 - np.exp(-D * t / total)))
    assert status == STEP_OK
    np.testing.assert_allclose(y[6:9], v, rtol=2e-3, atol=1e-5)
    np.testing.assert_allclose(y[0:3], p, rtol=0, atol=1e-4)


class _Schedule(LeafSystem):
    """A controller that latches schedule[k] at t = k period: a discrete
    (like the humans) or an unrestricted update (like the arbiter)."""

    def __init__(self, schedule, period, unrestricted=False):
        super().__init__()
        self._schedule, self._period = np.asarray(schedule, float), period
        index = self.DeclareDiscreteState(6)
        self.DeclareStateOutputPort("y", index)
        if unrestricted:
            self.DeclarePeriodicUnrestrictedUpdateEvent(
                period, 0.0, lambda c, s: s.get_mutable_discrete_state(0).SetFromVector(self._at(c)))
        else:
            self.DeclarePeriodicDiscreteUpdateEvent(period, 0.0, lambda c, d: d.set_value(0, self._at(c)))

    def _at(self, context):
        return self._schedule[min(int(round(context.get_time() / self._period)), len(self._schedule) - 1)]


class _Passthrough:
    """A decision that lets the policy's wrench act (a FilterStep)."""

    status_size, period_s, u_h_max = 1, H, np.full(6, np.inf)

    def initial_memory(self):
        return np.zeros(1)

    def decide(self, S, nominal, memory):
        return np.asarray(nominal, float).copy(), np.ones(1), memory


@pytest.mark.parametrize("decision", [None, _Passthrough()], ids=["live robot wrench", "decided"])
def test_a_wrench_latched_at_a_tick_acts_from_that_tick(decision):
    """A human (discrete update) and a policy (unrestricted update) that both
    change at t = k Ts: the object moves with the new wrenches from t = k Ts
    on, as a continuous plant would after the tick's updates. (Periods exact
    in binary: with 2 ms and 50 ms, k 0.002 and k' 0.05 may differ in the
    last bit, and a decision then sees the policy's change at its next tick,
    as the safety filter always has.)"""
    Ts, period, ticks = 2.0**-4, 2.0**-9, 6
    rng = np.random.default_rng(4)
    human = rng.normal(size=(ticks, 6)) * [10, 10, 10, 0.5, 0.5, 0.5]
    policy = rng.normal(size=(ticks, 6)) * [10, 10, 10, 0.5, 0.5, 0.5]
    S0 = np.array([0.5, 0.0, 0.4, 0.1, -0.1, 0.2, 0.1, 0.0, -0.1, 0.2, 0.1, -0.3])
    builder = DiagramBuilder()
    obj = builder.AddSystem(DiscreteObjectDynamics(object_model(PARAMS), period, S0, decision=decision))
    h = builder.AddSystem(_Schedule(human, Ts))
    r = builder.AddSystem(_Schedule(policy, Ts, unrestricted=True))
    builder.Connect(h.get_output_port(), obj.GetInputPort("human_wrench"))
    builder.Connect(r.get_output_port(), obj.GetInputPort("robot_wrench"))
    diagram = builder.Build()
    simulator = Simulator(diagram)
    port = obj.GetOutputPort("object_state")
    exact = S0.copy()
    for k in range(ticks):
        simulator.AdvanceTo((k + 1) * Ts)
        # A decision reads the policy at its ticks after the unrestricted update: from t = k Ts on too.
        exact = _reference(exact, human[k] + policy[k], Ts)
        S = port.Eval(obj.GetMyContextFromRoot(simulator.get_context()))
        np.testing.assert_allclose(S, exact, rtol=0, atol=1e-8)


def test_the_state_between_ticks_is_the_step_over_the_time_elapsed():
    builder = DiagramBuilder()
    obj = builder.AddSystem(DiscreteObjectDynamics(object_model(PARAMS), H, np.zeros(12)))
    u = np.array([10.0, -5.0, 2.0, 0.3, -0.2, 0.1])
    diagram = builder.Build()
    context = diagram.CreateDefaultContext()
    obj.GetInputPort("human_wrench").FixValue(obj.GetMyContextFromRoot(context), u)
    obj.GetInputPort("robot_wrench").FixValue(obj.GetMyContextFromRoot(context), np.zeros(6))
    simulator = Simulator(diagram, context)
    simulator.AdvanceTo(0.0071)  # 3 ticks and 1.1 ms
    S = obj.GetOutputPort("object_state").Eval(obj.GetMyContextFromRoot(simulator.get_context()))
    np.testing.assert_allclose(S, _reference(np.zeros(12), u, 0.0071), rtol=0, atol=1e-12)


def test_the_model_is_a_parameter_of_the_context():
    obj = DiscreteObjectDynamics(object_model(PARAMS), H, np.zeros(12))
    context = obj.CreateDefaultContext()
    obj.GetInputPort("human_wrench").FixValue(context, np.array([10.0, 0, 0, 0, 0, 0]))
    obj.GetInputPort("robot_wrench").FixValue(context, np.zeros(6))
    context.SetTime(H)
    heavy = obj.GetOutputPort("object_state").Eval(context)[6]
    obj.model(context).mass = 5.0
    light = obj.GetOutputPort("object_state").Eval(context)[6]
    assert light == pytest.approx(2 * heavy, rel=1e-12)


def test_reset_to_a_later_time_starts_the_clock_there():
    obj = DiscreteObjectDynamics(object_model(PARAMS), H, np.ones(12) * 0.1)
    simulator = Simulator(obj)
    context = simulator.get_mutable_context()
    obj.GetInputPort("human_wrench").FixValue(context, np.array([10.0, 0, 0, 0, 0, 0]))
    obj.GetInputPort("robot_wrench").FixValue(context, np.zeros(6))
    context.SetTime(5.0)  # the default state, at a later time (PreparedRun.reset)
    simulator.Initialize()
    np.testing.assert_allclose(obj.GetOutputPort("object_state").Eval(context), np.ones(12) * 0.1)


def test_a_singular_attitude_stops_the_run_with_a_clear_error():
    S = np.zeros(12)
    S[4] = np.pi / 2 - 1e-3
    obj = DiscreteObjectDynamics(object_model(PARAMS), H, S)
    context = obj.CreateDefaultContext()
    obj.GetInputPort("human_wrench").FixValue(context, np.zeros(6))
    obj.GetInputPort("robot_wrench").FixValue(context, np.zeros(6))
    context.SetTime(H)
    with pytest.raises(EulerSingularityError, match="singular"):
        obj.GetOutputPort("object_state").Eval(context)
    S[4] = np.nan
    obj = DiscreteObjectDynamics(object_model(PARAMS), H, S)
    context = obj.CreateDefaultContext()
    obj.GetInputPort("human_wrench").FixValue(context, np.zeros(6))
    obj.GetInputPort("robot_wrench").FixValue(context, np.zeros(6))
    context.SetTime(H)
    with pytest.raises(FloatingPointError, match="diverged"):
        obj.GetOutputPort("object_state").Eval(context)
