"""Compiled twins of the object's model (numba, ``cache=True``): the Z-Y-X
rotation and its partials (:func:`rotation_and_partials`, the arithmetic of
:func:`cotransport.systems.model.rotations.rotation_matrices_and_partials`;
:func:`rotation_matrix`, the rotation alone), the one compiled rotation
every jitted caller uses (the planner's rows, the safety filter's decision),
and the RK4 step f(S, u) of equation (3) with its exact Jacobians for n
states at once (:func:`rk4_with_jacobians`, the arithmetic of
:func:`cotransport.systems.model.object_dynamics.discrete_step_with_jacobians`,
itself checked against AutoDiffXd), written per sample with explicit loops.
The planner linearises with them, the dynamic arm's admittance steps its
virtual object with them. Tested against the numpy reference
(``tests/test_mpc.py``; the rotations bit for bit, ``tests/test_rotations.py``).

:func:`object_step` is the simulated object's zero-order-hold step: RK4 with
both wrenches held, on the model vector ``ObjectModel``
(:mod:`cotransport.systems.model.discrete_object`: mass, inertia, gravity, and
an admittance's virtual mass and inertia, damping, wrist low-pass and
inertial compensation; with those zero, equation (1) as
:func:`cotransport.systems.model.object_dynamics.continuous_dynamics`
computes it) and a state of 12 entries, or 18 with the admittance's low-passed
wrist wrench; the equations are ``ObjectModel``'s docstring.
"""

from __future__ import annotations

import numba
import numpy as np


@numba.njit(cache=True)
def rotation_and_partials(roll, pitch, yaw, R, dR):
    cr, sr = np.cos(roll), np.sin(roll)
    cp, sp = np.cos(pitch), np.sin(pitch)
    cy, sy = np.cos(yaw), np.sin(yaw)
    R[0, 0], R[0, 1], R[0, 2] = cy * cp, cy * sp * sr - sy * cr, cy * sp * cr + sy * sr
    R[1, 0], R[1, 1], R[1, 2] = sy * cp, sy * sp * sr + cy * cr, sy * sp * cr - cy * sr
    R[2, 0], R[2, 1], R[2, 2] = -sp, cp * sr, cp * cr
    dR[:] = 0.0
    dR[0, 0, 1], dR[0, 0, 2] = cy * sp * cr + sy * sr, -cy * sp * sr + sy * cr
    dR[0, 1, 1], dR[0, 1, 2] = sy * sp * cr - cy * sr, -sy * sp * sr - cy * cr
    dR[0, 2, 1], dR[0, 2, 2] = cp * cr, -cp * sr
    dR[1, 0, 0], dR[1, 0, 1], dR[1, 0, 2] = -cy * sp, cy * cp * sr, cy * cp * cr
    dR[1, 1, 0], dR[1, 1, 1], dR[1, 1, 2] = -sy * sp, sy * cp * sr, sy * cp * cr
    dR[1, 2, 0], dR[1, 2, 1], dR[1, 2, 2] = -cp, -sp * sr, -sp * cr
    for j in range(3):
        dR[2, 0, j] = -R[1, j]
        dR[2, 1, j] = R[0, j]


@numba.njit(cache=True)
def rotation_matrix(roll, pitch, yaw):
    """R_WB alone, as a new (3, 3) array (:func:`rotation_and_partials`'s R)."""
    R = np.empty((3, 3))
    dR = np.empty((3, 3, 3))
    rotation_and_partials(roll, pitch, yaw, R, dR)
    return R


@numba.njit(cache=True)
def _dynamics(x, u, mass, J, gravity, damping, f, A, B, R, dR):
    """f_c(x, u) and its Jacobians (A 12x12, B 12x6) into the given arrays;
    ``damping`` (2,): the body's viscous damping, N·s/m on v and N·m·s/rad on w."""
    roll, pitch, yaw = x[3], x[4], x[5]
    rotation_and_partials(roll, pitch, yaw, R, dR)
    v0, v1, v2 = x[6], x[7], x[8]
    wx, wy, wz = x[9], x[10], x[11]
    a0, a1, a2 = u[0] / mass + gravity[0], u[1] / mass + gravity[1], u[2] / mass + gravity[2]
    cr, sr = np.cos(roll), np.sin(roll)
    cp, sp = np.cos(pitch), np.sin(pitch)
    tp = sp / cp
    s_w = sr * wy + cr * wz
    c_w = cr * wy - sr * wz
    Jx, Jy, Jz = J[0], J[1], J[2]
    for i in range(3):
        f[i] = R[i, 0] * v0 + R[i, 1] * v1 + R[i, 2] * v2
    f[3] = wx + tp * s_w
    f[4] = c_w
    f[5] = s_w / cp
    # v' = R^T a_W - w x v
    dv, dw = damping[0] / mass, damping[1]
    f[6] = R[0, 0] * a0 + R[1, 0] * a1 + R[2, 0] * a2 - (wy * v2 - wz * v1) - dv * v0
    f[7] = R[0, 1] * a0 + R[1, 1] * a1 + R[2, 1] * a2 - (wz * v0 - wx * v2) - dv * v1
    f[8] = R[0, 2] * a0 + R[1, 2] * a1 + R[2, 2] * a2 - (wx * v1 - wy * v0) - dv * v2
    Jw0, Jw1, Jw2 = Jx * wx, Jy * wy, Jz * wz
    f[9] = (u[3] - (wy * Jw2 - wz * Jw1) - dw * wx) / Jx
    f[10] = (u[4] - (wz * Jw0 - wx * Jw2) - dw * wy) / Jy
    f[11] = (u[5] - (wx * Jw1 - wy * Jw0) - dw * wz) / Jz
    A[:] = 0.0
    B[:] = 0.0
    for a in range(3):
        for i in range(3):
            A[i, 3 + a] = dR[a, i, 0] * v0 + dR[a, i, 1] * v1 + dR[a, i, 2] * v2
            A[6 + i, 3 + a] = dR[a, 0, i] * a0 + dR[a, 1, i] * a1 + dR[a, 2, i] * a2
    for i in range(3):
        for j in range(3):
            A[i, 6 + j] = R[i, j]
            B[6 + i, j] = R[j, i] / mass
    A[3, 3] = tp * c_w
    A[3, 4] = s_w / cp**2
    A[3, 9] = 1.0
    A[3, 10] = tp * sr
    A[3, 11] = tp * cr
    A[4, 3] = -s_w
    A[4, 10] = cr
    A[4, 11] = -sr
    A[5, 3] = c_w / cp
    A[5, 4] = s_w * sp / cp**2
    A[5, 10] = sr / cp
    A[5, 11] = cr / cp
    # d/dv of -(w x v) = -[w]x ; d/dw of -(w x v) = [v]x
    A[6, 7], A[6, 8] = wz, -wy
    A[7, 6], A[7, 8] = -wz, wx
    A[8, 6], A[8, 7] = wy, -wx
    A[6, 10], A[6, 11] = -v2, v1
    A[7, 9], A[7, 11] = v2, -v0
    A[8, 9], A[8, 10] = -v1, v0
    # d/dw of -(w x Jw) / J = (-[w]x J + [Jw]x) / J, row-wise
    A[9, 10] = (wz * Jy - Jw2) / Jx
    A[9, 11] = (-wy * Jz + Jw1) / Jx
    A[10, 9] = (-wz * Jx + Jw2) / Jy
    A[10, 11] = (wx * Jz - Jw0) / Jy
    A[11, 9] = (wy * Jx - Jw1) / Jz
    A[11, 10] = (-wx * Jy + Jw0) / Jz
    A[6, 6], A[7, 7], A[8, 8] = -dv, -dv, -dv
    A[9, 9], A[10, 10], A[11, 11] = -dw / Jx, -dw / Jy, -dw / Jz
    B[9, 3], B[10, 4], B[11, 5] = 1.0 / Jx, 1.0 / Jy, 1.0 / Jz


@numba.njit(cache=True)
def _base_plus_product(base, c, A, M, out):
    """out = base + c A M for the continuous Jacobian A (12x12, its zeros skipped)."""
    columns = out.shape[1]
    for i in range(12):
        for j in range(columns):
            out[i, j] = base[i, j]
        for l in range(12):
            a = A[i, l]
            if a != 0.0:
                ca = c * a
                for j in range(columns):
                    out[i, j] += ca * M[l, j]


@numba.njit(cache=True)
def rk4_with_jacobians(S, u, h, mass, J, gravity, damping):
    """RK4 over h with u held, for n states at once (``damping``: (2,), the
    body's N·s/m and N·m·s/rad, zeros for a free object): (S_next (n,12),
    dS_next/dS (n,12,12), dS_next/du (n,12,6)). The stages' Jacobians by the
    chain rule, dk_s/dx = A_s (I + c dk_s-1/dx), with explicit loops (no
    temporaries: at 12x12 the calls and allocations cost more than the flops)."""
    n = S.shape[0]
    out = np.empty((n, 12))
    Ax = np.empty((n, 12, 12))
    Bx = np.empty((n, 12, 6))
    f = np.empty(12)
    A = np.empty((12, 12))
    Bc = np.empty((12, 6))
    R = np.empty((3, 3))
    dR = np.empty((3, 3, 3))
    k = np.empty((4, 12))
    dkx = np.empty((4, 12, 12))
    dku = np.empty((4, 12, 6))
    xs = np.empty(12)
    w = (1.0, 2.0, 2.0, 1.0)
    for m in range(n):
        for stage in range(4):
            scale = 0.0 if stage == 0 else (h if stage == 3 else 0.5 * h)
            for i in range(12):
                xs[i] = S[m, i] if stage == 0 else S[m, i] + scale * k[stage - 1, i]
            _dynamics(xs, u[m], mass, J, gravity, damping, f, A, Bc, R, dR)
            k[stage] = f
            if stage == 0:
                dkx[0] = A
                dku[0] = Bc
            else:
                _base_plus_product(A, scale, A, dkx[stage - 1], dkx[stage])
                _base_plus_product(Bc, scale, A, dku[stage - 1], dku[stage])
        for i in range(12):
            out[m, i] = S[m, i] + (h / 6.0) * (k[0, i] + 2.0 * k[1, i] + 2.0 * k[2, i] + k[3, i])
            for j in range(12):
                total = 0.0
                for stage in range(4):
                    total += w[stage] * dkx[stage, i, j]
                Ax[m, i, j] = (1.0 if i == j else 0.0) + (h / 6.0) * total
            for j in range(6):
                total = 0.0
                for stage in range(4):
                    total += w[stage] * dku[stage, i, j]
                Bx[m, i, j] = (h / 6.0) * total
    return out, Ax, Bx


# The entries of the object's model vector (discrete_object.ObjectModel), in order.
MODEL_MASS, MODEL_INERTIA, MODEL_GRAVITY = 0, 1, 4
MODEL_VIRTUAL_MASS, MODEL_VIRTUAL_INERTIA, MODEL_DAMPING, MODEL_ROTATIONAL_DAMPING, MODEL_LOWPASS = 7, 8, 11, 12, 13
MODEL_COMPENSATION = 14
MODEL_SIZE = 15
# object_dynamics' bound: within ~0.5 degree of pitch = +-90 degrees the Euler rates blow up.
MIN_COS_PITCH = 1e-2
STEP_OK, STEP_SINGULAR, STEP_NOT_FINITE, STEP_BAD_MODEL = 0, 1, 2, 3


@numba.njit(cache=True)
def model_is_valid(model, n):
    """Whether the model vector describes one of the step's three objects for
    a state of n entries (discrete_object.model_problems says which is not)."""
    if model.shape[0] != MODEL_SIZE or not (n == 12 or n == 18):
        return False
    for i in range(MODEL_SIZE):
        if not np.isfinite(model[i]):
            return False
    if not model[MODEL_MASS] > 0.0:
        return False
    c = model[MODEL_COMPENSATION]
    if not (0.0 <= c <= 1.0) or model[MODEL_DAMPING] < 0.0 or model[MODEL_ROTATIONAL_DAMPING] < 0.0:
        return False
    admittance = model[MODEL_VIRTUAL_MASS] > 0.0
    for i in range(3):
        if not model[MODEL_INERTIA + i] > 0.0:
            return False
        Jv = model[MODEL_VIRTUAL_INERTIA + i]
        if (admittance and not Jv > 0.0) or (not admittance and Jv != 0.0):
            return False
    if model[MODEL_VIRTUAL_MASS] < 0.0:
        return False
    if n == 18:
        return admittance and model[MODEL_LOWPASS] > 0.0
    return model[MODEL_LOWPASS] == 0.0 and (admittance or c == 0.0)


@numba.njit(cache=True)
def _object_derivative(x, u_h, u_r, model, R, dR, f):
    """dx/dt of the object into f (discrete_object's module doc: equation (1),
    or the arm's admittance without or with the wrist's low-pass); returns
    STEP_OK, or why the Euler rates are not defined at x."""
    roll, pitch, yaw = x[3], x[4], x[5]
    if not np.isfinite(pitch):
        return STEP_NOT_FINITE
    cp = np.cos(pitch)
    if abs(cp) < MIN_COS_PITCH:
        return STEP_SINGULAR
    rotation_and_partials(roll, pitch, yaw, R, dR)
    m, Mv = model[MODEL_MASS], model[MODEL_VIRTUAL_MASS]
    c = model[MODEL_COMPENSATION]
    lowpass = x.shape[0] == 18
    Jx, Jy, Jz = model[MODEL_INERTIA], model[MODEL_INERTIA + 1], model[MODEL_INERTIA + 2]
    # The inertia the torques drive (body axes), as the mass M below.
    if Mv == 0.0:
        Ex, Ey, Ez = Jx, Jy, Jz
    elif lowpass:
        Ex, Ey, Ez = model[MODEL_VIRTUAL_INERTIA], model[MODEL_VIRTUAL_INERTIA + 1], model[MODEL_VIRTUAL_INERTIA + 2]
    else:
        Ex = model[MODEL_VIRTUAL_INERTIA] + (1.0 - c) * Jx
        Ey = model[MODEL_VIRTUAL_INERTIA + 1] + (1.0 - c) * Jy
        Ez = model[MODEL_VIRTUAL_INERTIA + 2] + (1.0 - c) * Jz
    # The mass the forces drive, and the force and torque that drive it: the
    # object's own (equation (1), with gravity), the arm's virtual mass with
    # the wrist's reading u^h - (1 - c) m a_W as it stands (no low-pass: the
    # object's uncompensated inertia moves to the left side), or with its
    # low-passed reading, the states x[12:18].
    # The object's weight m g acts on it, and under the admittance through the
    # wrist's reading (no payload setting: u^r carries the weight's support,
    # as in equation (1)).
    gx, gy, gz = model[MODEL_GRAVITY], model[MODEL_GRAVITY + 1], model[MODEL_GRAVITY + 2]
    if Mv == 0.0:
        M, g0, g1, g2 = m, gx, gy, gz
    elif lowpass:
        M, g0, g1, g2 = Mv, 0.0, 0.0, 0.0
    else:
        M = Mv + (1.0 - c) * m
        g0, g1, g2 = m * gx / M, m * gy / M, m * gz / M
    d = x[12:18] if lowpass else u_h
    a0 = (d[0] + u_r[0]) / M + g0
    a1 = (d[1] + u_r[1]) / M + g1
    a2 = (d[2] + u_r[2]) / M + g2
    v0, v1, v2 = x[6], x[7], x[8]
    wx, wy, wz = x[9], x[10], x[11]
    cr, sr = np.cos(roll), np.sin(roll)
    tp = np.sin(pitch) / cp
    for i in range(3):
        f[i] = R[i, 0] * v0 + R[i, 1] * v1 + R[i, 2] * v2
    f[3] = wx + tp * (sr * wy + cr * wz)
    f[4] = cr * wy - sr * wz
    f[5] = (sr * wy + cr * wz) / cp
    damping = model[MODEL_DAMPING] / M  # -D v_W / M in body axes: -D v_B / M
    f[6] = R[0, 0] * a0 + R[1, 0] * a1 + R[2, 0] * a2 - (wy * v2 - wz * v1) - damping * v0
    f[7] = R[0, 1] * a0 + R[1, 1] * a1 + R[2, 1] * a2 - (wz * v0 - wx * v2) - damping * v1
    f[8] = R[0, 2] * a0 + R[1, 2] * a1 + R[2, 2] * a2 - (wx * v1 - wy * v0) - damping * v2
    Dr = model[MODEL_ROTATIONAL_DAMPING]
    Ew0, Ew1, Ew2 = Ex * wx, Ey * wy, Ez * wz
    f[9] = (d[3] + u_r[3] - Dr * wx - (wy * Ew2 - wz * Ew1)) / Ex
    f[10] = (d[4] + u_r[4] - Dr * wy - (wz * Ew0 - wx * Ew2)) / Ey
    f[11] = (d[5] + u_r[5] - Dr * wz - (wx * Ew1 - wy * Ew0)) / Ez
    if lowpass:
        # The wrist reads the object's push on the flange, u^h + m g - m a_W (W) and
        # tau^h - (J w' + w x J w) (B), less the driver's share c of the
        # inertial terms; its first-order low-pass has the time constant tau.
        tau, keep = model[MODEL_LOWPASS], 1.0 - c
        for i in range(3):  # a_W = R (v' + w x v)
            a_W = R[i, 0] * (f[6] + (wy * v2 - wz * v1)) + R[i, 1] * (f[7] + (wz * v0 - wx * v2)) \
                + R[i, 2] * (f[8] + (wx * v1 - wy * v0))
            f[12 + i] = (u_h[i] + m * model[MODEL_GRAVITY + i] - keep * m * a_W - x[12 + i]) / tau
        Jw0, Jw1, Jw2 = Jx * wx, Jy * wy, Jz * wz
        f[15] = (u_h[3] - keep * (Jx * f[9] + (wy * Jw2 - wz * Jw1)) - x[15]) / tau
        f[16] = (u_h[4] - keep * (Jy * f[10] + (wz * Jw0 - wx * Jw2)) - x[16]) / tau
        f[17] = (u_h[5] - keep * (Jz * f[11] + (wx * Jw1 - wy * Jw0)) - x[17]) / tau
    return STEP_OK


@numba.njit(cache=True)
def object_step(stored, u_h, u_r, h, steps, model):
    """The object h s after its last tick, with u^h and u^r held (zero-order
    hold): RK4 in ``steps`` equal steps. ``stored`` is [x (n), t]: the state
    at the tick, then its time. Returns ([x_next, t + h], status, pitch):
    STEP_OK, or the status and the pitch of the stage where the Euler rates
    are not defined, or STEP_BAD_MODEL (x_next is then x)."""
    n = stored.shape[0] - 1
    if not model_is_valid(model, n):
        return stored.copy(), STEP_BAD_MODEL, stored[4]
    R = np.empty((3, 3))
    dR = np.empty((3, 3, 3))
    k = np.empty((4, n))
    stage = np.empty(n)
    y = stored.copy()
    dt = h / steps
    for _ in range(steps):
        for s in range(4):
            if s == 0:
                stage[:] = y[:n]
            else:
                scale = dt if s == 3 else 0.5 * dt
                for i in range(n):
                    stage[i] = y[i] + scale * k[s - 1, i]
            status = _object_derivative(stage, u_h, u_r, model, R, dR, k[s])
            if status != STEP_OK:
                return stored.copy(), status, stage[4]
        for i in range(n):
            y[i] = y[i] + (dt / 6.0) * (k[0, i] + 2.0 * k[1, i] + 2.0 * k[2, i] + k[3, i])
    y[n] = stored[n] + h
    return y, STEP_OK, y[4]
