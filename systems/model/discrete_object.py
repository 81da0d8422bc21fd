"""The simulated object: equation (1) stepped exactly as its inputs are held.

Every controller of the diagram is discrete, so the wrench on the object is
piecewise constant: over each period of the fastest one (the safety
filter's 2 ms; Ts without it) both wrenches are held, and the object's state
at the next tick is the zero-order-hold flow of equation (1), computed by
the compiled RK4 step (:func:`cotransport.systems.model.kernels.object_step`,
in equal steps of at most ``max_step_s``). :class:`ObjectDynamics` stays the
continuous model that tests and the planner differentiate.

Ports of :class:`DiscreteObjectDynamics`: ``human_wrench`` (6) and
``robot_wrench`` (6) in (force W N, torque O N·m, at the centre of mass);
``object_state`` (12, S at the present time: the last tick's state carried
forward by the step with the inputs as they stand) out. Given a decision of
the robot's wrench (a filter's ``FilterStep``), ``robot_wrench`` is the
policy's, decided on S at every tick and held, and ``applied_robot_wrench``
(6) and ``status`` (the decision's) are out. The model vector
(:data:`ObjectModel`) also describes the object held by the arm's admittance
(with the wrist's low-pass, 18 states; ``object_state`` is then x[0:12]),
which no arm uses yet. The order of a tick, the model vector and why the
step lives here: ``docs/architecture.md``, *Timing*.
"""

from __future__ import annotations

import numpy as np
from pydrake.common.containers import namedview
from pydrake.systems.framework import BasicVector, LeafSystem, NumericParameterIndex

from cotransport.systems.model import kernels
from cotransport.systems.model.object_dynamics import STATE_SIZE, EulerSingularityError, RigidBodyParameters

MODEL_NAMES = ("mass", "Jx", "Jy", "Jz", "gx", "gy", "gz", "virtual_mass", "virtual_Jx", "virtual_Jy", "virtual_Jz",
               "damping", "rotational_damping", "lowpass_time_constant_s", "inertial_compensation")
ObjectModel = namedview("ObjectModel", MODEL_NAMES)
"""The object's model vector, the step's one parameter (SI units throughout).

* ``mass`` m (kg), ``Jx, Jy, Jz`` J (kg·m², principal, body axes B), ``gx,
  gy, gz`` g (m/s², world W): the object.
* ``virtual_mass`` M_v (kg), ``virtual_Jx..Jz`` J_v (kg·m², B): the arm's
  admittance, a virtual rigid body; ``damping`` D (N·s/m, on v in W),
  ``rotational_damping`` D_r (N·m·s/rad, on w in B);
  ``lowpass_time_constant_s`` tau (s) of the wrist reading's first-order
  low-pass (1 / (2 pi f_c)); ``inertial_compensation`` c in [0, 1], the share
  of the object's inertial reading the driver removes (0 none, 1 all).

Inputs u^h, u^r: force in W (N), torque in B (N·m), at the centre of mass.
Three objects, by M_v and the state's size (:func:`model_problems`):

* M_v = 0, 12 states: the object alone, m a_W = u^h + u^r + m g - D v_W,
  J w' + w x J w = tau^h + tau^r - D_r w (J_v, tau, c zero; with D = D_r = 0
  equation (1), as :func:`object_model` makes it).
* M_v > 0, 18 states: the object held rigidly by an arm under admittance
  control, whose wrist sensor reads the object's push on the flange
  r = [u^h + m g - (1 - c) m a_W, tau^h - (1 - c)(J w' + w x J w)] (W, B;
  the weight is read, no payload setting: u^r carries its support, as in
  equation (1)):
  M_v a_W = z_F + u^r - D v_W, J_v w' + w x J_v w = z_tau + tau^r - D_r w,
  z' = (r - z) / tau, z = x[12:18] the low-passed reading (N in W, N·m in B).
* M_v > 0, 12 states: the same without the low-pass (z = r, tau = 0): a rigid
  body of mass M_v + (1 - c) m and inertia J_v + (1 - c) J under u^h + u^r
  + m g less the damping (its D and D_r).
"""

ADMITTANCE_STATES = 6  # the low-passed wrist force (W) and torque (B), after S
MAX_STEP_S = 0.002  # the RK4 steps' default largest length, s (tests/test_discrete_object.py bounds its error)
_ON_TICK = 1e-9  # relative: an interval this close to the period is the period


def object_model(params: RigidBodyParameters) -> np.ndarray:
    """The model vector of equation (1) for these mass properties."""
    model = ObjectModel(np.zeros(len(MODEL_NAMES)))
    model.mass = params.mass
    model[1:4] = params.inertia_diagonal
    model[4:7] = params.gravity_W
    return model[:]


def admittance_model(params: RigidBodyParameters, virtual_mass: float, virtual_inertia, damping: float,
                     rotational_damping: float, lowpass_time_constant_s: float = 0.0,
                     inertial_compensation: float = 0.0) -> np.ndarray:
    """The model vector of the object held by the arm's admittance (see
    :data:`ObjectModel`; a low-pass time constant > 0 needs 18 states)."""
    model = ObjectModel(object_model(params))
    model.virtual_mass = virtual_mass
    model[8:11] = virtual_inertia
    model.damping, model.rotational_damping = damping, rotational_damping
    model.lowpass_time_constant_s, model.inertial_compensation = lowpass_time_constant_s, inertial_compensation
    return model[:]


def model_problems(model, states: int):
    """Why ``model`` is none of :data:`ObjectModel`'s three objects for a
    state of ``states`` entries: (field, message) pairs, none when it is."""
    values = np.asarray(model, float).ravel()
    if len(values) != len(MODEL_NAMES):
        yield "model", f"{len(MODEL_NAMES)} entries ({', '.join(MODEL_NAMES)}), got {len(values)}"
        return
    model = ObjectModel(values)
    if not np.all(np.isfinite(model[:])):
        yield "model", "every entry must be finite"
    if not (model.mass > 0 and np.all(model[1:4] > 0)):
        yield "mass", "the mass and the principal inertia must be > 0"
    if not 0 <= model.inertial_compensation <= 1:
        yield "inertial_compensation", f"must be in [0, 1], got {model.inertial_compensation}"
    if model.damping < 0 or model.rotational_damping < 0:
        yield "damping", "the damping must be >= 0"
    admittance = model.virtual_mass > 0
    if model.virtual_mass < 0:
        yield "virtual_mass", f"must be >= 0, got {model.virtual_mass}"
    if admittance and not np.all(model[8:11] > 0):
        yield "virtual_Jx", "an admittance (virtual_mass > 0) needs a virtual inertia > 0 about every axis"
    if not admittance and np.any(model[8:11] != 0):
        yield "virtual_Jx", "a virtual inertia without a virtual mass: set virtual_mass > 0, or the inertia to 0"
    if states == STATE_SIZE + ADMITTANCE_STATES:
        if not admittance:
            yield "virtual_mass", "the wrist's low-pass states (18) belong to an admittance: virtual_mass > 0"
        if not model.lowpass_time_constant_s > 0:
            yield "lowpass_time_constant_s", "18 states low-pass the wrist reading: the time constant must be > 0"
    elif states == STATE_SIZE:
        if model.lowpass_time_constant_s != 0:
            yield "lowpass_time_constant_s", "a low-pass needs its 6 states (18 in all); without one it is 0"
        if not admittance and model.inertial_compensation != 0:
            yield "inertial_compensation", "compensates a wrist reading: only under an admittance (virtual_mass > 0)"
    else:
        yield "initial_state", f"12 or 18 entries, got {states}"


def _raise_for(status: int, pitch: float, model=None, states: int = 0) -> None:
    if status == kernels.STEP_BAD_MODEL:
        problems = "; ".join(f"{field}: {message}" for field, message in model_problems(model, states))
        raise ValueError(f"the object's model: {problems or 'not valid'}")
    if status == kernels.STEP_NOT_FINITE:
        raise FloatingPointError("the object's pitch is not finite: the simulation diverged")
    raise EulerSingularityError(
        f"object pitch reached {np.degrees(pitch):.2f} deg: Z-Y-X Euler rates are singular at ±90 deg; the run "
        "is stopped rather than integrating NaNs (start the object closer to level, or limit the torques that "
        "tip it)")


class DiscreteObjectDynamics(LeafSystem):
    """The object of equation (1), stepped at ``period_s`` (see the module doc).

    Args:
        model: the model vector (:func:`object_model`, :data:`ObjectModel`),
            a numeric parameter of the Context.
        period_s: how often its inputs may change, s (the fastest controller's).
        initial_state: S (12), or S and the admittance's low-pass (18).
        decision: a ``FilterStep`` deciding the robot's wrench at every tick
            on the state there, or None (``robot_wrench`` acts as it stands).
        max_step_s: the RK4 steps' largest length, s.

    State (discrete): x (12 or 18) at the last tick and that tick's time;
    with a decision, its wrench, status and memory. The update at every tick
    stores x there (and the decision on it); without a decision it is an
    unrestricted update, which Drake applies before the discrete ones, so
    that it steps with the wrenches of the interval that just ended even
    where a controller's update changes one at this tick.
    """

    def __init__(self, model, period_s: float, initial_state, decision=None, max_step_s: float = MAX_STEP_S):
        super().__init__()
        x0 = np.asarray(initial_state, float)
        problems = "; ".join(f"{field}: {message}" for field, message in model_problems(model, len(x0)))
        if problems:
            raise ValueError(f"DiscreteObjectDynamics: {problems}")
        self._period = float(period_s)
        self._steps = max(1, int(np.ceil(self._period / max_step_s - _ON_TICK)))
        self._max_step = self._period / self._steps
        self._decision = decision
        self._human_port = self.DeclareVectorInputPort("human_wrench", 6)
        self._robot_port = self.DeclareVectorInputPort("robot_wrench", 6)
        self._model_index = self.DeclareNumericParameter(BasicVector(np.asarray(model, float)))
        self._n = len(x0)
        # x at the last tick, then that tick's time.
        self._x_index = self.DeclareDiscreteState(np.concatenate([x0, [0.0]]))
        tickets = {self.time_ticket(), self.xd_ticket(), self.numeric_parameter_ticket(NumericParameterIndex(
            self._model_index)), self._human_port.ticket()}
        if decision is None:
            tickets.add(self._robot_port.ticket())
            self.DeclarePeriodicUnrestrictedUpdateEvent(self._period, 0.0, self._step)
        else:
            self._wrench_index = self.DeclareDiscreteState(6)
            self._status_index = self.DeclareDiscreteState(decision.status_size)
            self._memory_index = self.DeclareDiscreteState(decision.initial_memory())
            self.DeclareStateOutputPort("applied_robot_wrench", self._wrench_index)
            self.DeclareStateOutputPort("status", self._status_index)
            self.DeclarePeriodicDiscreteUpdateEvent(self._period, 0.0, self._decide)
        # After a reset (the clock's state back at 0 at a later time) the last tick is now.
        self.DeclareInitializationUnrestrictedUpdateEvent(self._start)
        self._state_port = self.DeclareVectorOutputPort("object_state", STATE_SIZE, self._calc_state,
                                                        prerequisites_of_calc=tickets)

    @property
    def period_s(self) -> float:
        return self._period

    @property
    def decision(self):
        """The ``FilterStep`` that decides the robot's wrench at its ticks, or None."""
        return self._decision

    def model(self, context) -> ObjectModel:
        """The model vector in ``context`` (a view: set it to change the object;
        the step raises ValueError on a model :func:`model_problems` rejects)."""
        return ObjectModel(context.get_mutable_numeric_parameter(self._model_index).get_mutable_value())

    def _applied(self, context) -> np.ndarray:
        if self._decision is None:
            return self._robot_port.Eval(context)
        return context.get_discrete_state(self._wrench_index).get_value()

    def _now(self, context) -> np.ndarray:
        """[x, t] at the context's time t: the last tick's x, stepped with the held wrenches."""
        stored = context.get_discrete_state(self._x_index).get_value()
        t = context.get_time()
        h = t - stored[self._n]
        if h <= 0.0:
            out = stored.copy()
            out[self._n] = t
            return out
        if abs(h - self._period) <= _ON_TICK * self._period:
            h, steps = self._period, self._steps  # a tick: the same h every period
        else:
            steps = max(1, int(np.ceil(h / self._max_step - _ON_TICK)))
        y, status, pitch = kernels.object_step(stored, self._human_port.Eval(context), self._applied(context), h,
                                               steps, context.get_numeric_parameter(self._model_index).get_value())
        if status != kernels.STEP_OK:
            _raise_for(status, pitch, context.get_numeric_parameter(self._model_index).get_value(), self._n)
        y[self._n] = t
        return y

    def _calc_state(self, context, output):
        output.SetFromVector(self._now(context)[0:STATE_SIZE])

    def _start(self, context, state):
        state.get_mutable_discrete_state(self._x_index).SetAtIndex(self._n, context.get_time())

    def _now_once(self, context) -> np.ndarray:
        """:meth:`_now`, from the output's value where it holds all of x (computed once per tick)."""
        if self._n == STATE_SIZE:
            return np.append(self._state_port.Eval(context), context.get_time())
        return self._now(context)

    def _step(self, context, state):
        state.get_mutable_discrete_state(self._x_index).SetFromVector(self._now_once(context))

    def _decide(self, context, discrete_state):
        now = self._now_once(context)
        wrench, status, memory = self._decision.decide(now[0:STATE_SIZE], self._robot_port.Eval(context),
                                                       context.get_discrete_state(self._memory_index).get_value())
        discrete_state.set_value(self._x_index, now)
        discrete_state.set_value(self._wrench_index, wrench)
        discrete_state.set_value(self._status_index, status)
        discrete_state.set_value(self._memory_index, memory)
