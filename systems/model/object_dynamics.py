"""The transported object: the paper's 12-state rigid body, equation (1).

State S (12), in the paper's order::

    S = [X, Y, Z,            position of the centre of mass in the world W, m
         roll, pitch, yaw,   Z-Y-X Euler angles of the body B in W, rad
         v_x, v_y, v_z,      velocity of the centre of mass, expressed in B, m/s
         w_x, w_y, w_z]      angular velocity of B in W, expressed in B, rad/s

Input u (6), the wrench applied at the centre of mass::

    u = [F_x, F_y, F_z,      force, expressed in W (world axes), N
         tau_x, tau_y, tau_z]  torque, expressed in B (body axes), N·m

Where this differs from the paper, and why:

* Rotation. The printed matrix ``Q_{B/I}`` mixes up its angles (its (1,2)
  entry reads ``c phi s theta s phi - c phi s psi``). We use the standard
  Z-Y-X convention, ``R_WB = Rz(yaw) Ry(pitch) Rx(roll)``, Drake's
  ``RollPitchYaw`` (:mod:`cotransport.systems.model.rotations`).
* Euler rates. The printed ``W^{-1}`` is the Z-Y-X rate matrix for the angle
  order (yaw, pitch, roll), not for the state order (roll, pitch, yaw). We use
  ``roll' = w_x + sin(roll) tan(pitch) w_y + cos(roll) tan(pitch) w_z``,
  ``pitch' = cos(roll) w_y - sin(roll) w_z``,
  ``yaw' = (sin(roll) w_y + cos(roll) w_z) / cos(pitch)``.
  They are singular at pitch = ±90°; we raise :class:`EulerSingularityError`
  rather than integrate NaNs. (Drake's ``CalcRpyDtFromAngularVelocityInChild``
  computes the same rates, equal to ours within 1e-14, tested; the simulator
  keeps this form, which the batched Jacobians below differentiate.)
* Translational dynamics. The paper writes ``v' = F / M - Omega v`` with F in
  world axes and v in body axes; the force must be rotated into the body
  frame: ``v' = R_WB^T (F / M + g_W) - w × v``.
* Gravity. The paper's model has none (both agents carry the weight):
  ``g_W = 0`` is our default and a scenario option.

The discrete-time model ``f(S, u)`` of equation (3) (:func:`discrete_step`) is
the classical fourth-order Runge-Kutta scheme over ``Ts`` with the input held
constant (zero-order hold), split into ``substeps`` equal steps. The MPC
planner uses this very function (and its exact Jacobian,
:func:`discrete_step_with_jacobians`), so planner and simulator share one model.
"""

from __future__ import annotations

import sys
from dataclasses import dataclass

import numpy as np
from pydrake.autodiffutils import AutoDiffXd
from pydrake.common.containers import namedview
from pydrake.symbolic import Expression
from pydrake.systems.framework import BasicVector_, LeafSystem_
from pydrake.systems.scalar_conversion import TemplateSystem

from cotransport.systems.model.rotations import rotation_matrices_and_partials, rotation_matrix_WB

STATE_SIZE = 12
INPUT_SIZE = 6
STATE_NAMES = ("x", "y", "z", "roll", "pitch", "yaw",
               "vx", "vy", "vz", "wx", "wy", "wz")
WRENCH_NAMES = ("Fx", "Fy", "Fz", "tx", "ty", "tz")
# The named entries of a state port (S) and of a wrench port (u: force W, torque O).
ObjectState = namedview("ObjectState", STATE_NAMES)
Wrench = namedview("Wrench", WRENCH_NAMES)

# Within ~0.5 degree of pitch = ±90 degrees the Euler rates blow up.
_MIN_COS_PITCH = 1e-2


class EulerSingularityError(RuntimeError):
    """The object pitched to ±90 degrees, where Z-Y-X Euler rates are singular."""


@dataclass(frozen=True)
class RigidBodyParameters:
    """Mass properties of the object (about its centre of mass, body axes)."""

    mass: float  # kg
    inertia_diagonal: tuple[float, float, float]  # J_x, J_y, J_z, kg·m²
    gravity_W: tuple[float, float, float] = (0.0, 0.0, 0.0)  # m/s², world axes
    # Viscous damping of the body's motion (0 for a free object; the loop an
    # admittance renders has its damper here): F = -D v_W, tau = -D_r w_B.
    damping_N_s_per_m: float = 0.0
    rotational_damping_N_m_s_per_rad: float = 0.0

    @property
    def inertia(self) -> np.ndarray:
        return np.diag(self.inertia_diagonal)


def _check_pitch(pitch) -> None:
    value = pitch.value() if isinstance(pitch, AutoDiffXd) else pitch
    if isinstance(value, Expression):
        return
    if not np.isfinite(float(value)):
        raise FloatingPointError("the object's pitch is not finite: the simulation diverged")
    if abs(np.cos(float(value))) < _MIN_COS_PITCH:
        raise EulerSingularityError(
            f"object pitch reached {np.degrees(float(value)):.2f} deg: Z-Y-X "
            "Euler rates are singular at ±90 deg; the run is stopped rather "
            "than integrating NaNs (start the object closer to level, or "
            "limit the torques that tip it)")


def continuous_dynamics(S, u, params: RigidBodyParameters):
    """dS/dt = f_c(S, u), equation (1) with the corrections in the module doc.

    Works for float, AutoDiffXd and symbolic Expression arrays.
    """
    rpy, v_B, w_B = S[3:6], S[6:9], S[9:12]
    _check_pitch(rpy[1])
    R_WB = rotation_matrix_WB(rpy)
    roll, pitch = rpy[0], rpy[1]
    cr, sr = np.cos(roll), np.sin(roll)
    cp, tp = np.cos(pitch), np.tan(pitch)
    J = np.asarray(params.inertia_diagonal, dtype=float)
    a_W = np.asarray(u[0:3]) / params.mass + np.asarray(params.gravity_W)
    wx, wy, wz = w_B[0], w_B[1], w_B[2]
    rpy_dot = np.array([
        wx + sr * tp * wy + cr * tp * wz,
        cr * wy - sr * wz,
        (sr * wy + cr * wz) / cp,
    ])
    p_dot = R_WB @ np.asarray(v_B)
    v_dot = R_WB.T @ a_W - cross3(w_B, v_B) - (params.damping_N_s_per_m / params.mass) * np.asarray(v_B)
    Jw = J * np.asarray(w_B)
    w_dot = (np.asarray(u[3:6]) - cross3(w_B, Jw) - params.rotational_damping_N_m_s_per_rad * np.asarray(w_B)) / J
    return np.concatenate([p_dot, rpy_dot, v_dot, w_dot])


def cross3(a, b):
    """a x b of two 3-vectors: np.cross's arithmetic, without its axis handling
    (most of its time at this size), for float, AutoDiffXd and Expression."""
    return np.array([a[1] * b[2] - a[2] * b[1], a[2] * b[0] - a[0] * b[2], a[0] * b[1] - a[1] * b[0]])


def discrete_step(S, u, time_step: float, params: RigidBodyParameters,
                  substeps: int = 1):
    """S_{t+Ts} = f(S_t, u_t): RK4 over ``time_step`` in ``substeps`` steps, u held."""
    h = time_step / substeps
    x = S
    for _ in range(substeps):
        k1 = continuous_dynamics(x, u, params)
        k2 = continuous_dynamics(x + 0.5 * h * k1, u, params)
        k3 = continuous_dynamics(x + 0.5 * h * k2, u, params)
        k4 = continuous_dynamics(x + h * k3, u, params)
        x = x + (h / 6.0) * (k1 + 2.0 * k2 + 2.0 * k3 + k4)
    return x


# ---------------------------------------------------------------------------
# Batched float implementation with analytic Jacobians, for the MPC.
# Every array has a leading batch axis n; checked against AutoDiffXd and
# finite differences in tests/test_object_dynamics.py.
# ---------------------------------------------------------------------------

def _skew(w: np.ndarray) -> np.ndarray:
    n = w.shape[0]
    S = np.zeros((n, 3, 3))
    S[:, 0, 1], S[:, 0, 2] = -w[:, 2], w[:, 1]
    S[:, 1, 0], S[:, 1, 2] = w[:, 2], -w[:, 0]
    S[:, 2, 0], S[:, 2, 1] = -w[:, 1], w[:, 0]
    return S


def _cross(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    out = np.empty_like(a)
    out[:, 0] = a[:, 1] * b[:, 2] - a[:, 2] * b[:, 1]
    out[:, 1] = a[:, 2] * b[:, 0] - a[:, 0] * b[:, 2]
    out[:, 2] = a[:, 0] * b[:, 1] - a[:, 1] * b[:, 0]
    return out


def batched_dynamics_and_jacobians(S: np.ndarray, u: np.ndarray,
                                   params: RigidBodyParameters):
    """f_c, df_c/dS and df_c/du for n states at once.

    Args:
        S: (n, 12) states. u: (n, 6) wrenches.
    Returns:
        (f (n,12), A (n,12,12), B (n,12,6)).
    """
    n = S.shape[0]
    rpy, v, w = S[:, 3:6], S[:, 6:9], S[:, 9:12]
    cp = np.cos(rpy[:, 1])
    if np.any(np.abs(cp) < _MIN_COS_PITCH):
        _check_pitch(rpy[np.argmin(np.abs(cp)), 1])
    J = np.asarray(params.inertia_diagonal, dtype=float)
    R, dR = rotation_matrices_and_partials(rpy)
    a_W = u[:, 0:3] / params.mass + np.asarray(params.gravity_W)
    cr, sr = np.cos(rpy[:, 0]), np.sin(rpy[:, 0])
    sp = np.sin(rpy[:, 1])
    tp = sp / cp
    wx, wy, wz = w[:, 0], w[:, 1], w[:, 2]
    s_w = sr * wy + cr * wz  # recurring in the Euler rates
    c_w = cr * wy - sr * wz  # d(s_w)/d(roll)
    Jw = J * w

    f = np.empty((n, 12))
    f[:, 0:3] = np.einsum("nij,nj->ni", R, v)
    f[:, 3] = wx + tp * s_w
    f[:, 4] = c_w
    f[:, 5] = s_w / cp
    D, D_r = params.damping_N_s_per_m, params.rotational_damping_N_m_s_per_rad
    f[:, 6:9] = np.einsum("nji,nj->ni", R, a_W) - _cross(w, v) - (D / params.mass) * v
    f[:, 9:12] = (u[:, 3:6] - _cross(w, Jw) - D_r * w) / J

    A = np.zeros((n, 12, 12))
    B = np.zeros((n, 12, 6))
    dR_all = np.stack(dR, axis=1)  # (n, 3 angles, 3, 3)
    A[:, 0:3, 3:6] = np.einsum("naij,nj->nia", dR_all, v)
    A[:, 6:9, 3:6] = np.einsum("naji,nj->nia", dR_all, a_W)
    A[:, 0:3, 6:9] = R
    A[:, 3, 3] = tp * c_w
    A[:, 3, 4] = s_w / cp**2
    A[:, 3, 9] = 1.0
    A[:, 3, 10] = tp * sr
    A[:, 3, 11] = tp * cr
    A[:, 4, 3] = -s_w
    A[:, 4, 10] = cr
    A[:, 4, 11] = -sr
    A[:, 5, 3] = c_w / cp
    A[:, 5, 4] = s_w * sp / cp**2
    A[:, 5, 10] = sr / cp
    A[:, 5, 11] = cr / cp
    A[:, 6:9, 6:9] = -_skew(w) - (D / params.mass) * np.eye(3)
    A[:, 6:9, 9:12] = _skew(v)
    # d/dw of -(w × Jw) = -[w]x J + [Jw]x, then divided row-wise by J.
    A[:, 9:12, 9:12] = (-_skew(w) * J[None, None, :] + _skew(Jw) - D_r * np.eye(3)) / J[None, :, None]
    B[:, 6:9, 0:3] = np.swapaxes(R, 1, 2) / params.mass
    B[:, 9:12, 3:6] = np.diag(1.0 / J)
    return f, A, B


def discrete_step_with_jacobians(S: np.ndarray, u: np.ndarray, time_step: float,
                                 params: RigidBodyParameters, substeps: int = 1):
    """Batched :func:`discrete_step` and its exact Jacobians.

    Args:
        S: (n, 12) states. u: (n, 6) held wrenches.
    Returns:
        (S_next (n,12), dS_next/dS (n,12,12), dS_next/du (n,12,6)), the
        Jacobians of the very RK4 scheme, by the chain rule through its stages.
    """
    n = S.shape[0]
    h = time_step / substeps
    eye = np.broadcast_to(np.eye(12), (n, 12, 12))
    x = S.copy()
    Ax = np.array(eye)
    Bx = np.zeros((n, 12, 6))
    for _ in range(substeps):
        k1, A1, B1 = batched_dynamics_and_jacobians(x, u, params)
        dk1x, dk1u = A1, B1
        k2, A2, B2 = batched_dynamics_and_jacobians(x + 0.5 * h * k1, u, params)
        dk2x = A2 @ (eye + 0.5 * h * dk1x)
        dk2u = A2 @ (0.5 * h * dk1u) + B2
        k3, A3, B3 = batched_dynamics_and_jacobians(x + 0.5 * h * k2, u, params)
        dk3x = A3 @ (eye + 0.5 * h * dk2x)
        dk3u = A3 @ (0.5 * h * dk2u) + B3
        k4, A4, B4 = batched_dynamics_and_jacobians(x + h * k3, u, params)
        dk4x = A4 @ (eye + h * dk3x)
        dk4u = A4 @ (h * dk3u) + B4
        step_x = eye + (h / 6.0) * (dk1x + 2 * dk2x + 2 * dk3x + dk4x)
        step_u = (h / 6.0) * (dk1u + 2 * dk2u + 2 * dk3u + dk4u)
        x = x + (h / 6.0) * (k1 + 2 * k2 + 2 * k3 + k4)
        Bx = step_x @ Bx + step_u
        Ax = step_x @ Ax
    return x, Ax, Bx


# scope: this module (else pydrake looks it up with inspect.stack()).
@TemplateSystem.define("ObjectDynamics_", T_list=[float, AutoDiffXd, Expression], scope=sys.modules[__name__])
def ObjectDynamics_(T):

    class Impl(LeafSystem_[T]):
        """Continuous-time rigid-body dynamics of the transported object.

        Input ports:
            human_wrench (6): u^h, the human's wrench referred to the centre of
                mass: force in world axes (N), torque in body axes (N·m).
            robot_wrench (6): u^r, the robot's wrench, same convention.
        Output ports:
            object_state (12): S, see the module docstring.

        Args:
            params: mass properties and gravity.
            initial_state: S in a default Context (zeros if None).

        The inputs add, u = u^h + u^r. Scalar-convertible: ``ToAutoDiffXd()``
        and ``ToSymbolic()`` give this very model.
        """

        def _construct(self, params: RigidBodyParameters, initial_state=None, converter=None):
            LeafSystem_[T].__init__(self, converter)
            self._params = params
            self._initial_state = (np.zeros(STATE_SIZE) if initial_state is None
                                   else np.asarray(initial_state, float))
            self._human_port = self.DeclareVectorInputPort("human_wrench", INPUT_SIZE)
            self._robot_port = self.DeclareVectorInputPort("robot_wrench", INPUT_SIZE)
            state_index = self.DeclareContinuousState(
                BasicVector_[T](self._initial_state.tolist()), 6, 6, 0)
            self._state_port = self.DeclareStateOutputPort("object_state", state_index)

        def _construct_copy(self, other, converter=None):
            Impl._construct(self, other._params, other._initial_state, converter=converter)

        @property
        def params(self) -> RigidBodyParameters:
            return self._params

        def DoCalcTimeDerivatives(self, context, derivatives):
            S = context.get_continuous_state_vector().CopyToVector()
            u = self._human_port.Eval(context) + self._robot_port.Eval(context)
            derivatives.get_mutable_vector().SetFromVector(
                continuous_dynamics(S, u, self._params))

    return Impl


def __getattr__(name: str):
    """``ObjectDynamics``, the float instantiation, made on first use (PEP 562):
    instantiating a TemplateSystem has pydrake look its module up with
    inspect.stack(), a sixth of a second at import, which a run of the
    discrete object (DiscreteObjectDynamics) need not pay."""
    if name == "ObjectDynamics":
        return ObjectDynamics_[None]
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
