"""The safety layer's one-axis problem (systems/safety/corridor.py) against an
independent oracle: the exact motion of a double integrator under a held
acceleration and a disturbance chosen by a search (random bang-bang profiles,
and a local optimiser over switching times), on states drawn at random and
on the edges of the certified set (barriers at zero, the narrowest corridor,
the speed bound)."""

import numpy as np
import pytest
from scipy.optimize import minimize

from cotransport.systems.safety.corridor import (barriers, corridor_interval, corridor_min_width, max_approach_acceleration,
                                          min_speed_bound)

# (a_lo, a_hi, delta, T, c): the default translation axis at 2 and 12.5 ms,
# gravity on z, the roll axis against U^h's torque, a nearly matched human.
CASES = [(-10.0, 10.0, 7.0, 0.002, 0.577), (-10.0, 10.0, 7.0, 0.0125, 0.577),
         (-10.0 - 9.81, 10.0 - 9.81 + 12.0, 5.0, 0.002, 0.577), (-180.0, 180.0, 123.0, 0.002, 1.0),
         (-10.0, 10.0, 9.5, 0.002, 0.577)]


def _motion(v, a, durations, disturbances):
    """Exact end position, end speed, and the extremes of the position over
    the period, for piecewise-constant disturbances (starting at x = 0)."""
    x, speed, high, low = 0.0, v, 0.0, 0.0
    for dt, d in zip(durations, disturbances):
        acc = a + d
        if acc != 0.0:
            t_vertex = -speed / acc
            if 0.0 < t_vertex < dt:
                vertex = x + speed * t_vertex + 0.5 * acc * t_vertex ** 2
                high, low = max(high, vertex), min(low, vertex)
        x += speed * dt + 0.5 * acc * dt * dt
        speed += acc * dt
        high, low = max(high, x), min(low, x)
    return x, speed, high, low


def _violation(G_U, G_L, v, a, case, durations, disturbances):
    """How far the run leaves the certified set (> 0: it does): a barrier
    below zero at the next tick, the corridor left between ticks, the speed
    bound broken."""
    a_lo, a_hi, delta, T, c = case
    x, speed, high, low = _motion(v, a, durations, disturbances)
    h_U, h_L = barriers(G_U - x, G_L + x, speed, -a_lo - delta, a_hi - delta)
    return max(-float(h_U), -float(h_L), high - G_U, -G_L - low, abs(speed) - c)


def _states(case, rng, n):
    """States of the certified set: barriers >= 0, |v| <= c, corridors from
    the minimum width up; a third on the set's edges."""
    a_lo, a_hi, delta, T, c = case
    W_min = corridor_min_width(a_lo, a_hi, delta, T, c)
    b_U, b_L = -a_lo - delta, a_hi - delta
    out = []
    while len(out) < n:
        W = W_min if rng.random() < 0.3 else W_min * (1.0 + rng.exponential(1.0))
        v = c * (rng.choice([-1.0, 1.0]) if rng.random() < 0.1 else rng.uniform(-1, 1))
        stop_U, stop_L = max(v, 0) ** 2 / (2 * b_U), max(-v, 0) ** 2 / (2 * b_L)
        if stop_U + stop_L > W:
            continue
        G_U = rng.choice([stop_U, W - stop_L]) if rng.random() < 0.3 else rng.uniform(stop_U, W - stop_L)
        out.append((G_U, W - G_U, v))
    return out


@pytest.mark.parametrize("case", CASES)
def test_the_interval_is_never_empty_in_a_corridor_at_least_the_minimum_width(case):
    rng = np.random.default_rng(0)
    assert case[4] >= min_speed_bound(*case[:4])
    for G_U, G_L, v in _states(case, rng, 3000):
        lo, hi = corridor_interval(G_U, G_L, v, *case)
        assert lo <= hi + 1e-9 * max(1.0, abs(lo))


@pytest.mark.parametrize("case", CASES)
def test_no_disturbance_within_its_bound_breaks_the_rows(case):
    """Any action of the interval keeps the state certified for one period
    against disturbances found by search: random bang-bang profiles with up
    to eight switches, and a local optimiser over the switching times."""
    a_lo, a_hi, delta, T, c = case
    rng = np.random.default_rng(1)
    worst = -np.inf
    for G_U, G_L, v in _states(case, rng, 80):
        lo, hi = corridor_interval(G_U, G_L, v, *case)
        hi = max(hi, lo)
        for a in (lo, hi, lo + rng.random() * (hi - lo)):
            for _ in range(6):
                m = int(rng.integers(1, 9))
                cuts = np.sort(rng.uniform(0, T, m - 1))
                durations = np.diff(np.concatenate([[0.0], cuts, [T]]))
                disturbances = np.where(rng.random(m) < 0.85, rng.choice([-delta, delta], m),
                                        rng.uniform(-delta, delta, m))
                worst = max(worst, _violation(G_U, G_L, v, a, case, durations, disturbances))
            # A search over two switching times of a +delta / -delta / +delta profile (and its mirror).
            for sign in (1.0, -1.0):
                def objective(t):
                    t1, t2 = np.sort(np.clip(t, 0, T))
                    return -_violation(G_U, G_L, v, a, case, [t1, t2 - t1, T - t2],
                                       [sign * delta, -sign * delta, sign * delta])
                result = minimize(objective, rng.uniform(0, T, 2), method="Nelder-Mead",
                                  options={"xatol": 1e-7, "fatol": 1e-12, "maxiter": 80})
                worst = max(worst, -result.fun)
    assert worst <= 1e-12


@pytest.mark.parametrize("case", CASES[:2])
def test_the_minimum_width_is_tight(case):
    """5 % narrower than corridor_min_width (less its 2 % factor), some
    certified state has no action: the width is needed, not a parameter
    that makes the cases pass."""
    a_lo, a_hi, delta, T, c = case
    W = 0.95 * corridor_min_width(*case) / 1.02
    b_U = -a_lo - delta
    emptiest = np.inf
    for v in np.linspace(0, c, 400):
        stop = v * v / (2 * b_U)
        if stop > W:
            break
        lo, hi = corridor_interval(stop, W - stop, v, *case)
        emptiest = min(emptiest, float(hi - lo))
    assert emptiest < 0


@pytest.mark.parametrize("case", CASES)
def test_the_minimum_width_holds_between_its_grid_points(case):
    """corridor_min_width checks speeds on a 2001-point grid and adds 2 %;
    on a grid ten times finer, at exactly that width, the two end cases of
    Theorem 1 (iv) have an action: the face approached at its boundary, and
    the other face touching while the object moves away from it."""
    a_lo, a_hi, delta, T, c = case
    W = corridor_min_width(*case)
    b_U, b_L = -a_lo - delta, a_hi - delta
    for s in np.linspace(0.0, c, 20001):
        for G_U, G_L, v in ((s * s / (2 * b_U), W - s * s / (2 * b_U), s), (W, 0.0, s),
                            (W - s * s / (2 * b_L), s * s / (2 * b_L), -s), (0.0, W, -s)):
            if min(G_U, G_L) < 0 or s * s / (2 * (b_U if v > 0 else b_L)) > (G_U if v > 0 else G_L):
                continue  # a barrier below zero: not a certified state
            lo, hi = corridor_interval(G_U, G_L, v, *case)
            assert lo <= hi + 1e-9 * max(1.0, abs(lo)), (s, G_U, G_L)


def test_the_closed_form_approach_limit_is_the_largest_that_keeps_the_barrier():
    """max_approach_acceleration against a bisection on the exact motion."""
    rng = np.random.default_rng(2)
    b, T = 3.0, 0.002
    for _ in range(300):
        s = rng.uniform(-0.6, 0.6)
        G = max(s, 0) ** 2 / (2 * b) + rng.exponential(0.002)

        def keeps(alpha):
            x, speed, high, _ = _motion(s, alpha, [T], [0.0])
            return G - x - max(speed, 0) ** 2 / (2 * b) >= -1e-15 and high <= G + 1e-15
        low, high = -1e6, 1e6
        for _ in range(200):
            middle = 0.5 * (low + high)
            low, high = (middle, high) if keeps(middle) else (low, middle)
        assert float(max_approach_acceleration(G, s, b, T)) == pytest.approx(low, rel=1e-6, abs=1e-6)


def test_a_human_stronger_than_the_robot_has_no_corridor():
    assert corridor_min_width(-10.0, 10.0, 10.0, 0.002, 0.577) == np.inf


def test_the_compiled_minimum_width_is_the_numpy_one():
    """corridor_min_width's compiled bisection gives the numpy test's widths
    bit for bit: the default box's six axes, and drawn ones."""
    from safety_reference import corridor_min_width as numpy_min_width
    from cotransport.systems.safety.certificate import make_axes
    axes = make_axes(10.0, (0.083, 0.308, 0.375), (0.0, 0.0, 0.0), np.array([100.0] * 3 + [15.0] * 3),
                     np.array([70.0] * 3 + [10.0] * 3), 0.002, 1.0, 1.0, 0.015)
    cases = [(float(axes.lo[i]), float(axes.hi[i]), float(axes.delta[i]), 0.002, float(axes.speed[i])) for i in range(6)]
    rng = np.random.default_rng(5)
    for _ in range(12):
        a, delta = rng.uniform(5, 200), rng.uniform(1, 150)
        cases.append((-a, a * rng.uniform(0.8, 1.2), delta, float(rng.choice([0.002, 0.005])), rng.uniform(0.2, 2)))
    for case in cases:
        assert corridor_min_width.__wrapped__(*case) == numpy_min_width(*case), case
