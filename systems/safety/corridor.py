"""The safety layer's one-axis problem: keep a coordinate inside an interval
against any bounded disturbance, with a force held over each period.

Per axis (each world axis of the object's centre, each body axis of its
attitude), in acceleration units::

    x'' = a + d(t),   a in [a_lo, a_hi] held over [t_k, t_k + T),   |d(t)| <= delta

The corridor is [x_L, x_U]; the gaps are G_U = x_U - x and G_L = x - x_L.
The barriers are the gaps left after a full brake against the worst
disturbance,

    h_U = G_U - max(v, 0)² / (2 b_U),   b_U = -a_lo - delta  (> 0)
    h_L = G_L - max(-v, 0)² / (2 b_L),  b_L =  a_hi - delta  (> 0)

and the rows keep both >= 0 at the next tick and the coordinate inside the
corridor between ticks, for every disturbance: ``corridor_interval``. The
interval is never empty while h_U, h_L >= 0, |v| <= c, the corridor is at
least ``corridor_min_width`` wide and c >= ``min_speed_bound``: the proof is
in ``docs/safety.md`` (*The corridor*); ``tests/test_corridor.py`` checks it
against a brute-force search over disturbances.

Everything here is vectorised over axes: arrays of equal shape (or scalars).
"""

from __future__ import annotations

import functools

import numpy as np

from cotransport.systems.safety.certificate_kernels import min_width_bracket

# Relative safety factor on the computed minimum width (the bisection's
# resolution and the grid over speeds are far finer: see corridor_min_width).
_WIDTH_FACTOR = 1.02


def max_approach_acceleration(G, s, b, T):
    """The largest constant acceleration toward a face (net of the
    disturbance) over one period T after which the barrier G' - max(s',
    0)² / (2 b) is still >= 0 and the coordinate never crossed the face.

    G: the gap to the face (>= 0), s: the approach speed toward it, b: the
    braking deceleration assumed after the period. -inf where no
    acceleration can (G = 0 while approaching). Vectorised.
    """
    G, s, b = np.broadcast_arrays(np.asarray(G, float), np.asarray(s, float), np.asarray(b, float))
    out = np.empty(G.shape)
    rest = G - 0.5 * s * T  # the barrier if the period ends at zero approach speed
    ends_moving = rest >= 0
    # The period ends approaching at u >= 0: G - (s + u) T / 2 - u² / (2 b) >= 0.
    g, sb, bb = rest[ends_moving], s[ends_moving], b[ends_moving]
    u = bb * (-0.5 * T + np.sqrt(0.25 * T * T + 2.0 * g / bb))
    out[ends_moving] = (u - sb) / T
    # Otherwise the motion turns within the period: its peak s² / (2 |a|) must stay within G.
    turns = ~ends_moving
    with np.errstate(divide="ignore"):
        out[turns] = np.where(G[turns] > 0, -s[turns] ** 2 / (2.0 * G[turns]), -np.inf)
    return out


def barriers(G_U, G_L, v, b_U, b_L):
    """(h_U, h_L): each gap less the full-brake stopping distance toward it."""
    v = np.asarray(v, float)
    return (np.asarray(G_U, float) - np.maximum(v, 0.0) ** 2 / (2.0 * b_U),
            np.asarray(G_L, float) - np.maximum(-v, 0.0) ** 2 / (2.0 * b_L))


def corridor_interval(G_U, G_L, v, a_lo, a_hi, delta, T, c=np.inf):
    """The robot accelerations that keep every row for one period: the
    corridor's two faces, |v| <= c at the next tick, and the robot's box.

    Returns (lo, hi); empty where lo > hi (outside the certified set)."""
    b_U, b_L = -np.asarray(a_lo, float) - delta, np.asarray(a_hi, float) - delta
    v = np.asarray(v, float)
    upper = max_approach_acceleration(G_U, v, b_U, T) - delta
    lower = delta - max_approach_acceleration(G_L, -v, b_L, T)
    hi = np.minimum(np.minimum(a_hi, upper), (c - v) / T - delta)
    lo = np.maximum(np.maximum(a_lo, lower), (-c - v) / T + delta)
    return lo, hi


def min_speed_bound(a_lo, a_hi, delta, T) -> float:
    """The smallest speed bound c the rows can keep together with the faces:
    (delta + max(-a_lo, a_hi)) T (docs/safety.md)."""
    return float((delta + max(-a_lo, a_hi)) * T)


@functools.lru_cache(maxsize=4096)
def corridor_min_width(a_lo: float, a_hi: float, delta: float, T: float, c: float) -> float:
    """The narrowest corridor in which the faces' rows are never in conflict
    while both barriers are >= 0 and |v| <= c (``docs/safety.md``), with a
    2 % safety factor; inf when the robot cannot out-brake the disturbance."""
    if not (-a_lo - delta > 0 and a_hi - delta > 0):
        return np.inf
    # The states checked: both faces' extreme gap splits at each speed of the
    # grid, approaching either face (which suffice: the interval's width is
    # concave in the split), by bisection (compiled: certificate_kernels).
    speeds = np.linspace(0.0, c if np.isfinite(c) else 10.0, 2001)
    return _WIDTH_FACTOR * min_width_bracket(float(a_lo), float(a_hi), float(delta), float(T), speeds)
