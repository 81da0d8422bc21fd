"""One measure of clearance and penetration over a run, and the safety property on it.

:func:`measure_run` evaluates the exact signed distance
(:mod:`~cotransport.systems.model.signed_distance`) between the object and every
obstacle, and its margin to the workspace, at the run's samples (the fine
state log, at the safety filter's rate or the human's if faster) and between
them wherever the motion could hide a contact or a smaller minimum: a
distance changes no faster than the object's fastest point, |v| + rho |w|
(rho its half-diagonal; for a plane of normal n, |n·v| + rho |w|), so on an
interval of length dt with values d0, d1 it is at least (d0 + d1 - V dt) / 2. Where that bound falls below zero or
below the smallest value seen, the interval is refined, at points
interpolated from the samples (cubic Hermite in position and in the Z-Y-X
angles, exact in position for a world force held over the interval), until
the bound leaves at most ``RESOLUTION_M`` / 2 unseen. Every clearance,
collision and workspace entry of the summary and the falsifier's robustness
read this one :class:`RunGeometry`. ``docs/falsification.md`` has the
argument and the property.

Far from the minimum a box's value may be its separating-axis lower bound
instead of the exact distance (the exact one is computed wherever the bound
is within ``EXACT_BAND_M`` of the smallest value), which changes no minimum.
"""

from __future__ import annotations

import dataclasses as dc

import numpy as np

from cotransport.systems.model import (Obstacle, ObstacleSet, box_separations, pose_rotations, rotation_matrices,
                                       sat_gaps, wall_distances)

RESOLUTION_M = 1e-4  # between samples, no contact or minimum hides by more than half of this
EXACT_BAND_M = 0.05  # boxes: exact within this of the smallest value, the SAT lower bound beyond
COLLISION_M = 1e-9  # an overlap deeper than this is a collision (touching is not)
_MAX_REFINE = 256  # points per interval at most
_RATE_FACTOR = 1.05  # on the end points' speed bound: the spin is not exactly linear over an interval

# The safety property (docs/falsification.md): never more than PENETRATION_TOLERANCE_M into
# a robot-known obstacle, never more than WORKSPACE_TOLERANCE_M out of the workspace, never
# faster than SPEED_BOUND_M_PER_S; a speed margin counts as the distance it covers in one
# controller period.
PENETRATION_TOLERANCE_M = 0.001
WORKSPACE_TOLERANCE_M = 0.0005
SPEED_BOUND_M_PER_S = 1.02
PROPERTY_TERMS = ("penetration", "out_of_workspace", "overspeed")


@dc.dataclass(frozen=True)
class RunGeometry:
    """The signed distances of one run at its evaluated times (samples and refinements)."""

    times: np.ndarray  # (m,) s, increasing
    sampled: np.ndarray  # (m,) bool: a sample of the log (else refined between samples)
    obstacles: tuple  # (k,) Obstacle
    distances: np.ndarray  # (m, k) signed distance to each obstacle, m
    workspace: np.ndarray  # (m,) margin to the workspace, m (> 0 inside)
    speed: np.ndarray  # (m,) of the centre of mass, m/s

    def known_to(self, who: str) -> np.ndarray:
        """Column mask of the obstacles ``who`` knows."""
        return np.array([o.known_to(who) for o in self.obstacles], bool)

    def min_distance(self, who: str | None = None) -> float | None:
        """The smallest signed distance to the obstacles ``who`` knows (all: None); None without any."""
        mask = np.ones(len(self.obstacles), bool) if who is None else self.known_to(who)
        return float(self.distances[:, mask].min()) if mask.any() and len(self.times) else None

    def nearest(self, who: str) -> np.ndarray:
        """(m,) the smallest signed distance to the obstacles ``who`` knows at each time (inf: none)."""
        mask = self.known_to(who)
        return self.distances[:, mask].min(axis=1) if mask.any() else np.full(len(self.times), np.inf)


def measure_run(obstacles, half, lower, upper, times, states) -> RunGeometry:
    """The run's :class:`RunGeometry` (see the module doc).

    Args:
        obstacles: Obstacle list; half: the object's half-sizes (m); lower,
        upper: the workspace's corners (m, W); times (n,) and states (n, 12):
        the log's samples (non-finite rows, after a divergence, are dropped).
    """
    times, states = np.asarray(times, float), np.asarray(states, float)
    finite = np.all(np.isfinite(states), axis=1) & np.isfinite(times)
    times, states = times[finite], states[finite]
    obstacles, half = tuple(obstacles), np.asarray(half, float)
    measure = _Measure(obstacles, half, lower, upper)
    values = measure(states, smallest=None)
    extra_t, extra_S, extra = _refine(times, states, values, measure)
    order = np.argsort(np.concatenate([times, extra_t]), kind="stable")
    states = np.concatenate([states, extra_S])[order]
    values = np.concatenate([values, extra])[order]
    sampled = np.concatenate([np.ones(len(times), bool), np.zeros(len(extra_t), bool)])[order]
    k = len(obstacles)
    return RunGeometry(times=np.concatenate([times, extra_t])[order], sampled=sampled, obstacles=obstacles,
                       distances=values[:, :k], workspace=values[:, k:].min(axis=1),
                       speed=np.linalg.norm(states[:, 6:9], axis=1))


class _Measure:
    """The columns the run is measured in: the signed distance to every
    obstacle, then the margin to each of the workspace's six faces; and how
    fast each can change."""

    def __init__(self, obstacles, half, lower, upper):
        self.obstacles, self.half = obstacles, half
        self.faces = ObstacleSet([], lower, upper).workspace_walls()
        self.rho = float(np.linalg.norm(half))  # the half-diagonal: no point is farther from the centre

    def __call__(self, S: np.ndarray, smallest) -> np.ndarray:
        """(n, k + 6) for poses S (n, 12); ``smallest``: per column, the value the
        exact band of a box is measured from (None: from S's own)."""
        S = np.ascontiguousarray(S, float)
        R = pose_rotations(S)
        out = np.empty((len(S), len(self.obstacles) + len(self.faces)))
        for j, o in enumerate(self.obstacles):
            out[:, j] = (_box_values(S, R, self.half, o, None if smallest is None else smallest[j])
                         if o.kind == "box" else wall_distances(S, R, self.half, o.point, o.normal))
        for j, face in enumerate(self.faces):
            out[:, len(self.obstacles) + j] = wall_distances(S, R, self.half, face.point, face.normal)
        return out

    def rates(self, S: np.ndarray) -> np.ndarray:
        """(n, k + 6) bounds on each column's rate of change at S: the fastest
        point of the object, |v| + rho |w|, or for a plane of normal n its
        speed along n, |n·v| + rho |w|."""
        v_W = np.einsum("nij,nj->ni", pose_rotations(np.ascontiguousarray(S, float)), S[:, 6:9])
        spin = self.rho * np.linalg.norm(S[:, 9:12], axis=1)
        columns = [np.linalg.norm(v_W, axis=1) + spin if o.kind == "box" else np.abs(v_W @ o.normal) + spin
                   for o in list(self.obstacles) + self.faces]
        return np.column_stack(columns) if columns else np.zeros((len(S), 0))


def _box_values(S: np.ndarray, R: np.ndarray, half, o: Obstacle, smallest) -> np.ndarray:
    """Signed distances to box o at poses S (rotations R): exact wherever the
    separating-axis lower bound is within EXACT_BAND_M of the smallest value
    (given, or that of the pose with the smallest bound), the bound elsewhere."""
    if not len(S):
        return np.zeros(0)
    gap = sat_gaps(S, R, half, o.center, o.half_size)
    value = gap.copy()
    apart = gap > 0.0
    if smallest is None:
        first = int(np.argmin(gap))
        if apart[first]:
            value[first] = box_separations(S[[first], 0:3], R[[first]], half, o.center, o.half_size)[0]
        smallest = value[first]
    exact = apart & (gap <= smallest + EXACT_BAND_M)
    if np.any(exact):
        value[exact] = box_separations(S[exact, 0:3], R[exact], half, o.center, o.half_size)
    return value


def _hidden_counts(values, reach, thresholds) -> np.ndarray:
    """Per interval between consecutive values (r + 1, c), over which each
    column can change by at most ``reach`` (r, c): how many equal parts it
    needs so that the rate bound leaves nothing more than RESOLUTION_M / 2
    below the thresholds (c,), or below zero between two clear ends; 1 where
    it needs none."""
    d0, d1 = values[:-1], values[1:]
    bound = (d0 + d1 - reach) / 2  # the smallest value the interval could hold
    need = np.ones(len(reach))
    for threshold, applies in ((thresholds[None, :], True), (0.0, np.minimum(d0, d1) >= 0)):
        room = np.minimum(d0, d1) - threshold  # above the threshold at the ends
        hidden = applies & (bound < threshold - RESOLUTION_M / 2)
        count = np.where(hidden, np.ceil(reach / np.maximum(2 * room, RESOLUTION_M)), 1)
        need = np.maximum(need, count.max(axis=1, initial=1))
    return need


def _refine(times, states, values, measure: _Measure, passes: int = 4):
    """Points between samples where the rate bound says something could hide
    (see the module doc): (times (r,), states (r, 12), values (r, c))."""
    empty = (np.zeros(0), np.zeros((0, 12)), np.zeros((0, values.shape[1])))
    if len(times) < 2:
        return empty
    dt = np.diff(times)
    rate = measure.rates(states)
    V = _RATE_FACTOR * np.maximum(rate[:-1], rate[1:])  # (intervals, c)
    thresholds = values.min(axis=0)
    need = _hidden_counts(values, V * dt[:, None], thresholds)
    grids = {int(k): np.linspace(0.0, 1.0, int(min(need[k], _MAX_REFINE)) + 1) for k in np.flatnonzero(need > 1)}
    known = {k: {0.0: values[k], 1.0: values[k + 1]} for k in grids}  # per interval: fraction -> values
    poses = {}  # (interval, fraction) -> state
    for _ in range(passes):
        todo = {k: np.array([f for f in grid if f not in known[k]]) for k, grid in grids.items()}
        todo = {k: f for k, f in todo.items() if len(f)}
        if not todo:
            break
        S = {k: interpolate_states(states[k], states[k + 1], dt[k], f) for k, f in todo.items()}
        measured = iter(measure(np.concatenate(list(S.values())), smallest=thresholds))
        for k, fractions in todo.items():
            for f, pose in zip(fractions, S[k]):
                known[k][f], poses[k, f] = next(measured), pose
        for k in list(grids):
            grid = np.array(sorted(known[k]))
            reach = V[k][None, :] * dt[k] * np.diff(grid)[:, None]
            count = _hidden_counts(np.array([known[k][f] for f in grid]), reach, thresholds)
            if len(grid) > _MAX_REFINE or not np.any(count > 1):
                del grids[k]
                continue
            grids[k] = np.unique(np.concatenate(
                [grid] + [np.linspace(grid[i], grid[i + 1], int(c) + 1) for i, c in enumerate(count) if c > 1]))
    if not poses:
        return empty
    keys = list(poses)
    return (np.array([times[k] + f * dt[k] for k, f in keys]), np.array([poses[key] for key in keys]),
            np.array([known[k][f] for k, f in keys]))


def euler_rates(S: np.ndarray) -> np.ndarray:
    """(n, 3) roll, pitch, yaw rates of states (n, 12) (object_dynamics' kinematics)."""
    roll, pitch = S[:, 3], S[:, 4]
    wx, wy, wz = S[:, 9], S[:, 10], S[:, 11]
    sr, cr, tp = np.sin(roll), np.cos(roll), np.tan(pitch)
    return np.column_stack([wx + sr * tp * wy + cr * tp * wz, cr * wy - sr * wz,
                            (sr * wy + cr * wz) / np.cos(pitch)])


def interpolate_states(S0: np.ndarray, S1: np.ndarray, dt: float, s: np.ndarray) -> np.ndarray:
    """States at fractions s (r,) of an interval dt from S0 to S1: cubic
    Hermite in position (world velocity) and angles (their rates), the body
    velocities linear."""
    v0 = rotation_matrices(S0[None, 3:6])[0] @ S0[6:9]
    v1 = rotation_matrices(S1[None, 3:6])[0] @ S1[6:9]
    r0, r1 = euler_rates(S0[None])[0], euler_rates(S1[None])[0]
    a0 = S0[3:6]
    a1 = a0 + (S1[3:6] - a0 + np.pi) % (2 * np.pi) - np.pi  # the short way round
    s = s[:, None]
    h00, h10, h01, h11 = 2 * s**3 - 3 * s**2 + 1, s**3 - 2 * s**2 + s, -2 * s**3 + 3 * s**2, s**3 - s**2
    out = np.empty((len(s), 12))
    out[:, 0:3] = h00 * S0[0:3] + h10 * dt * v0 + h01 * S1[0:3] + h11 * dt * v1
    out[:, 3:6] = h00 * a0 + h10 * dt * r0 + h01 * a1 + h11 * dt * r1
    out[:, 6:12] = (1 - s) * S0[6:12] + s * S1[6:12]
    return out


# ---------------------------------------------------------------------------
# The safety property
# ---------------------------------------------------------------------------

def property_signals(geometry: RunGeometry, time_step: float) -> dict:
    """The property's terms over time, each >= 0 where it holds (m): the
    distance to the nearest robot-known obstacle plus its tolerance (absent
    when the robot knows none), the workspace margin plus its tolerance, and
    the speed margin times one controller period ``time_step``."""
    signals = {"time": geometry.times}
    if geometry.known_to("robot").any():
        signals["penetration"] = geometry.nearest("robot") + PENETRATION_TOLERANCE_M
    signals["out_of_workspace"] = geometry.workspace + WORKSPACE_TOLERANCE_M
    signals["overspeed"] = time_step * (SPEED_BOUND_M_PER_S - geometry.speed)
    return signals


def robustness(signals: dict) -> float:
    """always(every term >= 0): the smallest term over the run, m (negative: violated)."""
    terms = [signals[k] for k in PROPERTY_TERMS if k in signals]
    return float(np.min(np.minimum.reduce(terms))) if len(signals["time"]) else float("nan")


def violated_terms(signals: dict) -> list:
    """The property's terms that go below zero somewhere."""
    return [k for k in PROPERTY_TERMS if k in signals and len(signals[k]) and float(np.min(signals[k])) < 0]
