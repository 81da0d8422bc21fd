"""The simulated object (DiscreteObjectDynamics, kernels.object_step) against
a fine reference integration of equation (1), and the order of a tick."""

import numpy as np
import pytest
from pydrake.systems.analysis import Simulator
from pydrake.systems.framework import DiagramBuilder, LeafSystem
from scipy.integrate import solve_ivp

from cotransport.systems.model import (DiscreteObjectDynamics, ObjectModel, admittance_model, model_problems,
                                      object_model)
from cotransport.systems.model.kernels import STEP_BAD_MODEL, STEP_OK, object_step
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


def _admittance_rhs(x, u_h, u_r, m, J, Mv, Jv, D, Dr, tau, c):
    """The arm's admittance holding the object, written out independently: the
    wrist reads the object's push on the flange less the driver's share c of
    its inertial terms, r = [u^h - (1 - c) m a_W, tau^h - (1 - c)(J w' + w x J w)],
    low-passed to z; the arm's virtual body moves as M_v a_W = z_F + u^r - D v_W,
    J_v w' + w x J_v w = z_tau + tau^r - D_r w."""
    from cotransport.systems.model.rotations import rotation_matrix_WB
    rpy, v, w, F_lp, T_lp = x[3:6], x[6:9], x[9:12], x[12:15], x[15:18]
    R = rotation_matrix_WB(rpy)
    a_W = (F_lp + u_r[0:3] - D * (R @ v)) / Mv
    w_dot = (T_lp + u_r[3:6] - Dr * w - np.cross(w, Jv * w)) / Jv
    S_dot = continuous_dynamics(x[0:12], np.zeros(6), PARAMS)  # the kinematics
    S_dot[6:9] = R.T @ a_W - np.cross(w, v)
    S_dot[9:12] = w_dot
    reading = np.concatenate([u_h[0:3] - (1 - c) * m * a_W, u_h[3:6] - (1 - c) * (J * w_dot + np.cross(w, J * w))])
    return np.concatenate([S_dot, (reading - x[12:18]) / tau])


def _admittance(Mv=15.0, Jv=(0.3, 0.4, 0.5), D=40.0, Dr=2.0, tau=0.0, c=0.0):
    model = ObjectModel(object_model(PARAMS).copy())
    model.virtual_mass, model.damping, model.rotational_damping = Mv, D, Dr
    model.lowpass_time_constant_s, model.inertial_compensation = tau, c
    model[8:11] = Jv
    return model[:]


def test_the_admittance_is_a_parameter_change_and_six_states():
    m, J = PARAMS.mass, np.asarray(PARAMS.inertia_diagonal)
    Mv, Jv, D, Dr, tau, c = 15.0, np.array([0.3, 0.4, 0.5]), 40.0, 2.0, 0.01, 0.3
    model = _admittance(Mv, Jv, D, Dr, tau, c)
    np.testing.assert_array_equal(model, admittance_model(PARAMS, Mv, Jv, D, Dr, tau, c))
    rng = np.random.default_rng(3)
    x0 = np.concatenate([rng.uniform(-0.3, 0.3, 12), rng.normal(size=6) * [5, 5, 5, 0.5, 0.5, 0.5]])
    u_h, u_r = rng.normal(size=6) * [20, 20, 20, 2, 2, 2], rng.normal(size=6) * [20, 20, 20, 2, 2, 2]
    # Fine steps: this checks the model; at 2 ms the 10 ms low-pass's RK4 error is ~1e-5 N.
    y, status, _ = object_step(np.append(x0, 0.0), u_h, u_r, 0.05, 250, model)
    exact = solve_ivp(lambda t, x: _admittance_rhs(x, u_h, u_r, m, J, Mv, Jv, D, Dr, tau, c), (0, 0.05), x0,
                      rtol=1e-12, atol=1e-14, method="DOP853").y[:, -1]
    assert status == STEP_OK and np.linalg.norm(y[12:18] - x0[12:18]) > 1.0  # the low-pass moved
    np.testing.assert_allclose(y[:-1], exact, rtol=0, atol=1e-8)


def _rigid_body(S0, u, h, mass, inertia, D, Dr):
    """A free rigid body of this mass and inertia under the held wrench u less
    the damping -D v_W, -D_r w (equation (1)'s numpy right-hand side), DOP853."""
    from cotransport.systems.model.rotations import rotation_matrix_WB
    params = RigidBodyParameters(mass, tuple(inertia))

    def rhs(t, S):
        damping = np.concatenate([D * (rotation_matrix_WB(S[3:6]) @ S[6:9]), Dr * S[9:12]])
        return continuous_dynamics(S, u - damping, params)

    return solve_ivp(rhs, (0.0, h), S0, rtol=1e-13, atol=1e-15, method="DOP853").y[:, -1]


def _start_and_wrenches(seed):
    rng = np.random.default_rng(seed)
    S0 = np.concatenate([rng.uniform(-0.3, 0.3, 6), rng.uniform(-0.5, 0.5, 3), rng.uniform(-1, 1, 3)])
    return S0, rng.normal(size=6) * [30, 30, 30, 2, 2, 2], rng.normal(size=6) * [30, 30, 30, 2, 2, 2]


def test_the_admittance_without_low_pass_or_compensation_is_a_body_of_both_masses():
    """Reading the object's push unfiltered and uncompensated, M_v a = u^h -
    m a + u^r - D v: the arm and the object move as one rigid body of mass
    M_v + m and inertia J_v + J under u^h + u^r - D v (the object's inertia
    counted once)."""
    Mv, Jv, D, Dr = 15.0, np.array([0.3, 0.4, 0.5]), 40.0, 2.0
    J = np.asarray(PARAMS.inertia_diagonal)
    for seed in range(5):
        S0, u_h, u_r = _start_and_wrenches(seed)
        y, status, _ = object_step(np.append(S0, 0.0), u_h, u_r, 0.2, 100, _admittance(Mv, Jv, D, Dr))
        exact = _rigid_body(S0, u_h + u_r, 0.2, Mv + PARAMS.mass, Jv + J, D, Dr)
        assert status == STEP_OK and np.linalg.norm(y[6:9] - S0[6:9]) > 0.05  # it accelerated
        np.testing.assert_allclose(y[:-1], exact, rtol=0, atol=1e-9)


def test_the_low_pass_with_a_vanishing_time_constant_is_the_body_of_both_masses():
    """The wrist's low-pass (18 states) as its cutoff grows, started at its
    input: it tends to the same body of mass M_v + m, its gap shrinking with
    the time constant (as tau: 9e-4 at 1 ms, 9e-5 at 0.1 ms). Counting the
    object's inertia in the virtual body as well would leave a body of
    M_v + 2 m and J_v + 2 J, 0.1 m/s and 0.2 rad/s off here."""
    Mv, Jv, D, Dr = 15.0, np.array([0.3, 0.4, 0.5]), 40.0, 2.0
    m, J = PARAMS.mass, np.asarray(PARAMS.inertia_diagonal)
    S0, u_h, u_r = _start_and_wrenches(7)
    exact = _rigid_body(S0, u_h + u_r, 0.2, Mv + m, Jv + J, D, Dr)
    # The reading at S0 when the low-pass is its input: the body of both masses' accelerations.
    from cotransport.systems.model.rotations import rotation_matrix_WB
    R = rotation_matrix_WB(S0[3:6])
    w = S0[9:12]
    a_W = (u_h[0:3] + u_r[0:3] - D * (R @ S0[6:9])) / (Mv + m)
    w_dot = (u_h[3:6] + u_r[3:6] - Dr * w - np.cross(w, (Jv + J) * w)) / (Jv + J)
    z0 = np.concatenate([u_h[0:3] - m * a_W, u_h[3:6] - (J * w_dot + np.cross(w, J * w))])
    gaps = []
    for tau in (1e-3, 1e-4):
        y, status, _ = object_step(np.concatenate([S0, z0, [0.0]]), u_h, u_r, 0.2, int(0.2 / (tau / 10)),
                                   _admittance(Mv, Jv, D, Dr, tau=tau))
        assert status == STEP_OK
        gaps.append(np.abs(y[0:12] - exact).max())
    assert gaps[1] < 2e-4 and 5 < gaps[0] / gaps[1] < 20, gaps


def test_a_model_that_is_none_of_the_three_objects_is_refused():
    admittance = _admittance()
    lowpass = _admittance(tau=0.01)
    assert not list(model_problems(object_model(PARAMS), 12))
    assert not list(model_problems(admittance, 12)) and not list(model_problems(lowpass, 18))
    bad = {"low-pass without its states": (lowpass, 12), "low-pass states without a time constant": (admittance, 18),
           "low-pass states without an admittance": (object_model(PARAMS), 18),
           "the vector before inertial_compensation": (admittance[:-1], 12)}
    for fields, value in ((("inertial_compensation",), 1.5), (("virtual_Jy",), 0.0), (("mass",), -1.0),
                          (("damping",), -1.0), (("virtual_mass",), -2.0)):
        model = ObjectModel(admittance.copy())
        setattr(model, fields[0], value)
        bad[f"{fields[0]} = {value}"] = (model[:], 12)
    for name, (model, states) in bad.items():
        assert list(model_problems(model, states)), name
        with pytest.raises(ValueError):
            DiscreteObjectDynamics(model, H, np.zeros(states))
        assert object_step(np.zeros(states + 1), np.zeros(6), np.zeros(6), H, 1, model)[1] == STEP_BAD_MODEL, name
    # Set in a Context after the build: the step refuses it with the same reasons.
    obj = DiscreteObjectDynamics(object_model(PARAMS), H, np.zeros(12))
    context = obj.CreateDefaultContext()
    obj.GetInputPort("human_wrench").FixValue(context, np.zeros(6))
    obj.GetInputPort("robot_wrench").FixValue(context, np.zeros(6))
    obj.model(context).inertial_compensation = 0.5
    context.SetTime(H)
    with pytest.raises(ValueError, match="inertial_compensation"):
        obj.GetOutputPort("object_state").Eval(context)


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


def _state_one_step_on(S):
    """The object's output a step after starting at S, with no wrench."""
    obj = DiscreteObjectDynamics(object_model(PARAMS), H, S)
    context = obj.CreateDefaultContext()
    obj.GetInputPort("human_wrench").FixValue(context, np.zeros(6))
    obj.GetInputPort("robot_wrench").FixValue(context, np.zeros(6))
    context.SetTime(H)
    return obj.GetOutputPort("object_state").Eval(context)


def test_a_singular_attitude_stops_the_run_with_a_clear_error():
    S = np.zeros(12)
    S[4] = np.pi / 2 - 1e-3
    with pytest.raises(EulerSingularityError, match="singular"):
        _state_one_step_on(S)
    S[4] = np.nan
    with pytest.raises(FloatingPointError, match="diverged"):
        _state_one_step_on(S)


@pytest.mark.parametrize("lowpass_s", [0.0, 0.01])
def test_under_the_admittance_the_weight_is_read_and_the_policys_support_holds_it(lowpass_s):
    """With gravity, a held object whose u^r carries its weight (as equation
    (1)'s policy does) stays at rest under either admittance form, and
    without that support it sinks as a body of M_v + m would."""
    params = RigidBodyParameters(PARAMS.mass, PARAMS.inertia_diagonal, (0.0, 0.0, -9.81))
    model = admittance_model(params, 11.25, (0.5, 0.5, 0.5), 400.0, 1.0, lowpass_s)
    weight = np.array([0.0, 0.0, params.mass * 9.81, 0.0, 0.0, 0.0])
    S = np.concatenate([[0.5, 0.0, 0.4], np.zeros(9)])
    x = np.concatenate([S, -weight]) if lowpass_s else S  # the reading at rest: the weight, downward
    held, status, _ = object_step(np.append(x, 0.0), np.zeros(6), weight, 1.0, 500, model)
    assert status == STEP_OK
    np.testing.assert_allclose(held[0:12], S, atol=1e-9)
    sunk, status, _ = object_step(np.append(x, 0.0), np.zeros(6), np.zeros(6), 1.0, 500, model)
    total = 11.25 + params.mass  # v_z(t) -> -m g / D with the time constant (M_v + m) / D
    assert status == STEP_OK and sunk[8] == pytest.approx(-params.mass * 9.81 / 400.0 * (1 - np.exp(-400.0 / total)),
                                                          rel=5e-3)
