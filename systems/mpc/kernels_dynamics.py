"""Compiled kernels of the MPC's condensed problem (numba, ``cache=True``):
the linearised steps' offsets (:func:`affine_offsets`), the condensing
S_{k+1} = G_k U + h_k (:func:`condense`) of the RK4 steps'
Jacobians (:func:`cotransport.systems.model.rk4_with_jacobians`) and the
condensed cost's Hessian by a backward recursion (:func:`condensed_cost`).
Imported through :mod:`cotransport.systems.mpc.kernels`; ``docs/mpc.md``.
"""

from __future__ import annotations

import numba
import numpy as np


@numba.njit(cache=True)
def affine_offsets(f, A, B, x, u):
    """c_k = f_k - A_k x_k - B_k u_k, the constants of the linearised steps."""
    n = f.shape[0]
    c = np.empty((n, 12))
    for m in range(n):
        for i in range(12):
            value = f[m, i]
            for j in range(12):
                value -= A[m, i, j] * x[m, j]
            for j in range(6):
                value -= B[m, i, j] * u[m, j]
            c[m, i] = value
    return c


@numba.njit(cache=True)
def condense(S, A, B, c):
    """S_{k+1} = G[k] U + h[k] from S_{k+1} = A_k S_k + B_k u_k + c_k, S_0 = S.
    G[k] is zero beyond its first 6 (k + 1) columns; explicit loops."""
    N = A.shape[0]
    G = np.zeros((N, 12, 6 * N))
    hk = np.empty((N, 12))
    for k in range(N):
        width = 6 * k
        for i in range(12):
            value = c[k, i]
            for l in range(12):
                a = A[k, i, l]
                if a != 0.0:
                    value += a * (S[l] if k == 0 else hk[k - 1, l])
                    for j in range(width):
                        G[k, i, j] += a * G[k - 1, l, j]
            hk[k, i] = value
            for j in range(6):
                G[k, i, width + j] = B[k, i, j]
    return G, hk


@numba.njit(cache=True)
def condensed_cost(A, B, h, Q, b, input_weight):
    """The condensed stage costs: sum_k 0.5 S_k+1' Q_k S_k+1 + b_k' S_k+1 with
    S_k+1 = G[k] U + h[k] (the states of :func:`condense`) is
    0.5 U' H U + gradient' U + const; ``input_weight`` (nu,) is added to H's
    diagonal. Q[k] must be symmetric.

    By the backward recursion, in O(N^2) rather than the O(N^3) of forming
    sum_k G[k]' Q_k G[k]: with P_k = Q_k + A_k+1' P_k+1 A_k+1 and
    Lambda_i = sum_k>=i Phi(k, i)' Q_k G[k] (Phi the state transition), the
    block row i of H is B_i' Lambda_i, where Lambda_i = A_i+1' Lambda_i+1 on
    the columns of u_j, j > i, and P_i B_i on those of u_i. Tested against
    the direct sum (tests/test_mpc.py)."""
    N = A.shape[0]
    nu = 6 * N
    H = np.zeros((nu, nu))
    gradient = np.zeros(nu)
    Lam = np.zeros((12, nu))
    P = np.empty((12, 12))
    lam = np.empty(12)
    for i in range(N - 1, -1, -1):
        if i == N - 1:
            P[:] = Q[i]
            lam[:] = Q[i] @ h[i] + b[i]
        else:
            At = np.ascontiguousarray(A[i + 1].T)
            P[:] = Q[i] + At @ P @ A[i + 1]
            lam[:] = Q[i] @ h[i] + b[i] + At @ lam
            Lam[:, 6 * (i + 1):] = At @ np.ascontiguousarray(Lam[:, 6 * (i + 1):])
        Lam[:, 6 * i:6 * i + 6] = P @ B[i]
        Bt = np.ascontiguousarray(B[i].T)
        H[6 * i:6 * i + 6, 6 * i:] = Bt @ np.ascontiguousarray(Lam[:, 6 * i:])
        gradient[6 * i:6 * i + 6] = Bt @ lam
    for r in range(nu):
        H[r, r] += input_weight[r]
        for c in range(6 * (r // 6), r):
            mean = 0.5 * (H[r, c] + H[c, r])
            H[r, c] = mean
            H[c, r] = mean
        for c in range(6 * (r // 6)):
            H[r, c] = H[c, r]
    return H, gradient
