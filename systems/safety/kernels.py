"""Compiled kernel of the safety filter's period (numba, ``cache=True``).

:func:`decide` is one period of the certified filter: the fresh certificate
around the object's reach, the previous one, each checked (free, holding the
object), the action box of the one that changes the policy's wrench least,
and the status. The same arithmetic as the numpy reference in
``tests/safety_reference.py`` (tested to 1e-9 on random states,
``tests/test_safety.py``); the formulas are those of
:mod:`cotransport.systems.safety.corridor` and ``docs/safety.md``.

Array layout: axes (6,) in the order x, y, z of the centre (W) then the
three body axes of the attitude; a certificate is ``box`` (2, 3) (lower and
upper corner of the centre's corridor Π), ``R_ref`` (3, 3), ``phi`` (2, 3)
(the rotation vector's corridor Φ about R_ref) and ``separations`` (k, 3).
"""

from __future__ import annotations

import math

import numba
import numpy as np

from cotransport.systems.model import rotation_matrix
from cotransport.systems.safety.certificate_kernels import (TOLERANCE, axis_interval, axis_state, constraint_rows,
                                                            holds, slacks, stop_distance, tilt_reach, yaw_within)

# The fresh certificate is padded to this factor of the minimum corridor width.
WIDTH_PAD = 1.05
# Room a fresh certificate takes beyond the policy's motion where nothing bounds it, m.
FREE_ROOM_M = 0.5
# Status entries (SafetyStatus in systems/safety/filter.py).
ACTIVE, MARGIN, BINDING, CERTIFIED, SPEED_CAPPED, CORRECTION, PREVENTABLE, FRESH = range(8)
STATUS_SIZE = 8


@numba.njit(cache=True)
def _reach(x, v, lo, hi, delta, min_width):
    b_U, b_L = -lo - delta, hi - delta
    up = x + stop_distance(v, b_U)
    down = x - stop_distance(-v, b_L)
    pad = max(0.0, 0.5 * (WIDTH_PAD * min_width - (up - down)))
    return down - pad, up + pad


@numba.njit(cache=True)
def _candidates(R):
    """The 15 separating axes (world, body, crosses) of the object at R, unit."""
    out = np.zeros((15, 3))
    n = 0
    for i in range(3):
        out[n, i] = 1.0
        n += 1
    for j in range(3):
        for i in range(3):
            out[n, i] = R[i, j]
        n += 1
    for j in range(3):
        a = R[:, j]
        for i in range(3):
            e = np.zeros(3)
            e[i] = 1.0
            c = np.array([a[1] * e[2] - a[2] * e[1], a[2] * e[0] - a[0] * e[2], a[0] * e[1] - a[1] * e[0]])
            norm = math.sqrt(c[0] ** 2 + c[1] ** 2 + c[2] ** 2)
            if norm > 1e-6:
                out[n] = c / norm
                n += 1
    return out[:n]


@numba.njit(cache=True)
def _extend(L, slack, want_up, want_down):
    up, down = want_up.copy(), want_down.copy()
    order = np.argsort(slack)
    for c in order:
        used = 0.0
        for i in range(3):
            used += max(L[c, i], 0.0) * up[i] + max(-L[c, i], 0.0) * down[i]
        if used > slack[c]:
            scale = max(0.0, slack[c]) / used
            for i in range(3):
                if L[c, i] > 0:
                    up[i] *= scale
                elif L[c, i] < 0:
                    down[i] *= scale
    return up, down


@numba.njit(cache=True)
def fresh(S, R, motion, lo, hi, delta, min_width, phi_max, ws_lower, ws_upper, guard_workspace, wall_points,
          wall_normals, box_centres, box_halves, margin, half, radii, previous_separations, has_previous, max_tilt,
          yaw_centre, yaw_half):
    """A fresh certificate (box, phi, separations) and whether one is free."""
    box = np.empty((2, 3))
    phi = np.empty((2, 3))
    v_W = R @ S[6:9]
    for i in range(3):
        box[0, i], box[1, i] = _reach(S[i], v_W[i], lo[i], hi[i], delta[i], min_width[i])
        phi[0, i], phi[1, i] = _reach(0.0, S[9 + i], lo[3 + i], hi[3 + i], delta[3 + i], min_width[3 + i])
        if not max(-phi[0, i], phi[1, i]) <= phi_max:
            return box, phi, np.zeros((box_centres.shape[0], 3)), False
    if not (tilt_reach(R, phi) <= max_tilt and yaw_within(R, phi, max_tilt, yaw_centre, yaw_half)):
        return box, phi, np.zeros((box_centres.shape[0], 3)), False
    allowance = 0.0
    for j in range(3):
        allowance += radii[j] * max(abs(phi[0, j]), abs(phi[1, j]))
    k = box_centres.shape[0]
    separations = np.zeros((k, 3))
    if k > 0:
        candidates = _candidates(R)
        m = candidates.shape[0]
        ahead = np.empty((2, 3))
        middle = 0.5 * (box[0] + box[1])
        for i in range(3):
            ahead[0, i] = min(box[0, i], box[0, i] + motion[i])
            ahead[1, i] = max(box[1, i], box[1, i] + motion[i])
        for b in range(k):
            best, best_score = -1, -np.inf
            for c in range(m):
                L = candidates[c].copy()
                if L @ (box_centres[b] - middle) < 0:
                    L = -L
                bound = L @ box_centres[b] - np.abs(L) @ box_halves[b] - margin
                extent = 0.0
                for j in range(3):
                    extent += half[j] * abs(L[0] * R[0, j] + L[1] * R[1, j] + L[2] * R[2, j])
                now, later = 0.0, 0.0
                for i in range(3):
                    now += L[i] * (box[1, i] if L[i] > 0 else box[0, i])
                    later += L[i] * (ahead[1, i] if L[i] > 0 else ahead[0, i])
                room_now = bound - now - extent - allowance
                if not room_now >= 0:
                    continue
                room_ahead = bound - later - extent - allowance
                score = min(room_ahead, 0.0) * 1e3 + min(room_ahead, 0.2)
                if has_previous:
                    same = True
                    for i in range(3):
                        if abs(L[i] - previous_separations[b, i]) >= 1e-9:
                            same = False
                    if same:
                        score += 1e-6
                if score > best_score:
                    best, best_score = c, score
                    separations[b] = L
            if best < 0:
                return box, phi, separations, False
    L, bound = constraint_rows(ws_lower, ws_upper, guard_workspace, wall_points, wall_normals, box_centres,
                               box_halves, separations, margin)
    slack = slacks(L, bound, box, R, phi, half, radii)
    for c in range(slack.shape[0]):
        if not slack[c] >= 0:
            return box, phi, separations, False
    need_up, need_down = _extend(L, slack, np.maximum(motion, 0.0), np.maximum(-motion, 0.0))
    left = slack.copy()
    for c in range(L.shape[0]):
        for i in range(3):
            left[c] -= max(L[c, i], 0.0) * need_up[i] + max(-L[c, i], 0.0) * need_down[i]
    more_up, more_down = _extend(L, left, np.maximum(motion, 0.0) + FREE_ROOM_M - need_up,
                                 np.maximum(-motion, 0.0) + FREE_ROOM_M - need_down)
    for i in range(3):
        box[0, i] -= need_down[i] + more_down[i]
        box[1, i] += need_up[i] + more_up[i]
    return box, phi, separations, True


@numba.njit(cache=True)
def evaluate(box, R_ref, phi, separations, S, R, a_nominal, lo, hi, delta, speed, min_width, T, phi_max,
             ws_lower, ws_upper, guard_workspace, wall_points, wall_normals, box_centres, box_halves, margin,
             half, radii, max_tilt, yaw_centre, yaw_half, check=True):
    """Under one certificate: (held, action (6,), cost, physical margin, speed
    capped). With ``check`` false, the action of its rows whether or not it
    holds the object (the fallback: back toward its corridors at full)."""
    position, rates = axis_state(S, R, R_ref)
    action = np.zeros(6)
    if check and not holds(box, phi, R_ref, position, rates, lo, hi, delta, speed, min_width, phi_max, max_tilt,
                           yaw_centre, yaw_half):
        return False, action, np.inf, -np.inf, False
    L, bound = constraint_rows(ws_lower, ws_upper, guard_workspace, wall_points, wall_normals, box_centres,
                               box_halves, separations, margin)
    slack = slacks(L, bound, box, R_ref, phi, half, radii)
    for c in range(slack.shape[0]):
        if check and not slack[c] >= -TOLERANCE:
            return False, action, np.inf, -np.inf, False
    cost = 0.0
    capped = False
    reach = np.empty((2, 3))
    for i in range(6):
        low = box[0, i] if i < 3 else phi[0, i - 3]
        high = box[1, i] if i < 3 else phi[1, i - 3]
        a_lo, a_hi, speed_hi, speed_lo = axis_interval(high - position[i], position[i] - low, rates[i], lo[i], hi[i],
                                                   delta[i], T, speed[i])
        action[i] = min(max(a_nominal[i], a_lo), a_hi)
        if i < 3 and ((a_nominal[i] > a_hi and a_hi == speed_hi) or (a_nominal[i] < a_lo and a_lo == speed_lo)):
            capped = True
        cost += ((action[i] - a_nominal[i]) / (hi[i] - lo[i])) ** 2
        if i < 3:
            v = rates[i]
            b_U, b_L = -lo[i] - delta[i], hi[i] - delta[i]
            reach[1, i] = position[i] + stop_distance(v, b_U)
            reach[0, i] = position[i] - stop_distance(-v, b_L)
    physical = slacks(L, bound, reach, R_ref, phi, half, radii)
    margin_left = np.inf
    for c in range(physical.shape[0]):
        margin_left = min(margin_left, physical[c])
    return True, action, cost, margin_left, capped


@numba.njit(cache=True)
def preventable(S, R, lo, hi, delta, mass, gravity, u_r_max, u_h_max, ws_lower, ws_upper, guard_workspace,
                wall_points, wall_normals, half):
    """False only where provably no robot within U^r could keep the object out
    of a half-space the robot knows (a workspace face or a wall) against the
    human pushing toward it at the worst corner of U^h: it is through it
    already, the human out-pushes the robot along the normal of an
    axis-aligned one, or even at the smallest extent any attitude gives the
    object (its smallest half side) the full brake along the normal cannot
    stop in the gap."""
    L, bound = constraint_rows(ws_lower, ws_upper, guard_workspace, wall_points, wall_normals,
                               np.zeros((0, 3)), np.zeros((0, 3)), np.zeros((0, 3)), 0.0)
    v = R @ S[6:9]
    smallest = min(half[0], min(half[1], half[2]))
    for c in range(L.shape[0]):
        centre = L[c] @ S[0:3]
        extent = 0.0
        for j in range(3):
            extent += half[j] * abs(L[c, 0] * R[0, j] + L[c, 1] * R[1, j] + L[c, 2] * R[2, j])
        if bound[c] - centre - extent < 0:
            return False  # already through it
        brake = 0.0
        aligned = False
        for i in range(3):
            brake += abs(L[c, i]) * (u_r_max[i] - u_h_max[i])
            if abs(L[c, i]) > 1.0 - 1e-12:
                aligned = True
        brake = (brake - mass * (L[c] @ gravity)) / mass
        if brake <= 0:
            if aligned:
                return False  # the human pushes it there whatever the robot does
            continue
        approach = L[c] @ v
        if approach > 0 and bound[c] - centre - smallest < approach * approach / (2.0 * brake):
            return False
    return True


@numba.njit(cache=True)
def decide(S, nominal, prev_box, prev_R, prev_phi, prev_sep, has_previous, lo, hi, delta, speed, min_width, T,
           phi_max, mass, inertia, gravity, u_r_max, u_h_max, ws_lower, ws_upper, guard_workspace, wall_points,
           wall_normals, box_centres, box_halves, margin, half, radii, lookahead, max_tilt, axes_certified, yaw_centre,
           yaw_half):
    """One period of the filter: (wrench (6,), status (8,), box, R_ref, phi, separations, has_certificate)."""
    u_nom = np.empty(6)
    for i in range(6):
        u = nominal[i] if math.isfinite(nominal[i]) else 0.0
        u_nom[i] = min(max(u, -u_r_max[i]), u_r_max[i])
    R = rotation_matrix(S[3], S[4], S[5])
    a_nominal = np.empty(6)
    for i in range(3):
        a_nominal[i] = u_nom[i] / mass + gravity[i]
        a_nominal[3 + i] = u_nom[3 + i] / inertia[i]
    v_W = R @ S[6:9]
    motion = v_W * lookahead + 0.5 * a_nominal[0:3] * lookahead * lookahead
    if axes_certified:
        f_box, f_phi, f_sep, f_ok = fresh(S, R, motion, lo, hi, delta, min_width, phi_max, ws_lower, ws_upper,
                                          guard_workspace, wall_points, wall_normals, box_centres, box_halves,
                                          margin, half, radii, prev_sep, has_previous, max_tilt, yaw_centre,
                                          yaw_half)
    else:
        f_box, f_phi, f_sep, f_ok = prev_box, prev_phi, prev_sep, False
    best_cost = np.inf
    chosen = -1
    action = np.zeros(6)
    margin_left, capped = -np.inf, False
    if f_ok:
        ok, a, cost, m_left, cap = evaluate(f_box, R, f_phi, f_sep, S, R, a_nominal, lo, hi, delta, speed,
                                            min_width, T, phi_max, ws_lower, ws_upper, guard_workspace,
                                            wall_points, wall_normals, box_centres, box_halves, margin, half, radii,
                                            max_tilt, yaw_centre, yaw_half)
        if ok:
            best_cost, chosen, action, margin_left, capped = cost, 1, a, m_left, cap
    if has_previous and axes_certified:
        ok, a, cost, m_left, cap = evaluate(prev_box, prev_R, prev_phi, prev_sep, S, R, a_nominal, lo, hi, delta,
                                            speed, min_width, T, phi_max, ws_lower, ws_upper, guard_workspace,
                                            wall_points, wall_normals, box_centres, box_halves, margin, half, radii,
                                            max_tilt, yaw_centre, yaw_half)
        if ok and cost < best_cost - 1e-12:
            best_cost, chosen, action, margin_left, capped = cost, 0, a, m_left, cap
    status = np.zeros(STATUS_SIZE)
    if chosen < 0:
        # Outside every certificate: back toward the last one's corridors as
        # hard as U^r allows (each axis at full away from a face it broke),
        # or without one, a full brake of every axis against its motion.
        if has_previous:
            ok, action, cost, m_left, cap = evaluate(prev_box, prev_R, prev_phi, prev_sep, S, R, a_nominal, lo, hi,
                                                     delta, speed, min_width, T, phi_max, ws_lower, ws_upper,
                                                     guard_workspace, wall_points, wall_normals, box_centres,
                                                     box_halves, margin, half, radii, max_tilt, yaw_centre, yaw_half,
                                                     False)
        else:
            for i in range(6):
                rate = v_W[i] if i < 3 else S[6 + i]
                action[i] = lo[i] if rate > 0 else (hi[i] if rate < 0 else 0.5 * (lo[i] + hi[i]))
    wrench = np.empty(6)
    for i in range(3):
        wrench[i] = min(max(mass * (action[i] - gravity[i]), -u_r_max[i]), u_r_max[i])
        wrench[3 + i] = min(max(inertia[i] * action[3 + i], -u_r_max[3 + i]), u_r_max[3 + i])
    largest, binding = 0.0, -1
    for i in range(6):
        change = abs(action[i] - a_nominal[i])
        if change > 1e-9 and change > largest:
            largest, binding = change, i
    correction = math.sqrt((wrench[0] - u_nom[0]) ** 2 + (wrench[1] - u_nom[1]) ** 2 + (wrench[2] - u_nom[2]) ** 2)
    status[ACTIVE] = 1.0 if binding >= 0 or chosen < 0 else 0.0
    status[MARGIN] = margin_left
    status[BINDING] = binding
    status[CERTIFIED] = 1.0 if chosen >= 0 else 0.0
    status[SPEED_CAPPED] = 1.0 if capped else 0.0
    status[CORRECTION] = correction
    status[PREVENTABLE] = 1.0 if chosen >= 0 or preventable(
        S, R, lo, hi, delta, mass, gravity, u_r_max, u_h_max, ws_lower, ws_upper, guard_workspace, wall_points,
        wall_normals, half) else 0.0
    status[FRESH] = 1.0 if chosen == 1 else 0.0
    if chosen == 1:
        return wrench, status, f_box, R, f_phi, f_sep, True
    return wrench, status, prev_box, prev_R, prev_phi, prev_sep, has_previous


# The memory of a period (filter.pack): held, lower (3), upper (3), R_ref (9, row-major),
# phi_lower (3), phi_upper (3), separations (3 k).
MEMORY_HEAD = 22


@numba.njit(cache=True)
def decide_packed(S, nominal, memory, known, net_wrench, lo, hi, delta, speed, min_width, T, phi_max, mass, inertia,
                  gravity, u_r_max, u_h_max, ws_lower, ws_upper, guard_workspace, wall_points, wall_normals,
                  box_centres, box_halves, margin, half, radii, lookahead, max_tilt, axes_certified, yaw_centre,
                  yaw_half):
    """:func:`decide` with the certificate kept as the vector of
    ``filter.pack`` (what a period stores): (wrench (6,), status (8,), memory).
    With ``net_wrench`` the rows decide the net wrench w = u^r + d for the
    human's wrench d (``known``) the arm's loop holds over the period (the
    policy's net: ``nominal + known``), and it returns u^r = w - d, the
    status's ``active`` and ``correction_N`` comparing u^r with the policy's
    (the box's clip included); without, ``known`` is not read."""
    k = box_centres.shape[0]
    policy = np.empty(6)
    driving = np.empty(6)
    for i in range(6):
        if net_wrench:
            policy[i] = nominal[i] if math.isfinite(nominal[i]) else 0.0
            driving[i] = policy[i] + known[i]
        else:
            policy[i] = nominal[i]
            driving[i] = nominal[i]
    box = np.empty((2, 3))
    phi = np.empty((2, 3))
    R_ref = np.empty((3, 3))
    sep = np.empty((k, 3))
    for i in range(3):
        box[0, i], box[1, i] = memory[1 + i], memory[4 + i]
        phi[0, i], phi[1, i] = memory[16 + i], memory[19 + i]
        for j in range(3):
            R_ref[i, j] = memory[7 + 3 * i + j]
    for b in range(k):
        for i in range(3):
            sep[b, i] = memory[MEMORY_HEAD + 3 * b + i]
    wrench, status, box, R_ref, phi, sep, held = decide(
        S, driving, box, R_ref, phi, sep, memory[0] > 0.5, lo, hi, delta, speed, min_width, T, phi_max, mass,
        inertia, gravity, u_r_max, u_h_max, ws_lower, ws_upper, guard_workspace, wall_points, wall_normals,
        box_centres, box_halves, margin, half, radii, lookahead, max_tilt, axes_certified, yaw_centre, yaw_half)
    if net_wrench:
        changed = status[ACTIVE] > 0.5
        correction = 0.0
        for i in range(6):
            wrench[i] -= known[i]
            if abs(wrench[i] - policy[i]) > 1e-9:
                changed = True
            if i < 3:
                correction += (wrench[i] - policy[i]) ** 2
        status[CORRECTION] = math.sqrt(correction)
        status[ACTIVE] = 1.0 if changed else 0.0
    out = np.zeros(MEMORY_HEAD + 3 * k)
    if not held:
        out[7], out[11], out[15] = 1.0, 1.0, 1.0  # R_ref = I, as pack(None)
        return wrench, status, out
    out[0] = 1.0
    for i in range(3):
        out[1 + i], out[4 + i] = box[0, i], box[1, i]
        out[16 + i], out[19 + i] = phi[0, i], phi[1, i]
        for j in range(3):
            out[7 + 3 * i + j] = R_ref[i, j]
    for b in range(k):
        for i in range(3):
            out[MEMORY_HEAD + 3 * b + i] = sep[b, i]
    return wrench, status, out
