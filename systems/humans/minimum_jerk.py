"""Minimum-jerk point-to-point motion (Flash & Hogan 1985), the leader's plan."""

from __future__ import annotations

import numpy as np


class MinimumJerkPath:
    """Minimum-jerk motion through waypoints, each segment at rest at its ends
    (Flash & Hogan 1985), segment durations from an average speed."""

    def __init__(self, waypoints: np.ndarray, speed: float, min_duration_s: float = 1.0):
        self.waypoints = np.asarray(waypoints, float)
        lengths = np.linalg.norm(np.diff(self.waypoints, axis=0), axis=1)
        self.durations = np.maximum(lengths / speed, min_duration_s)
        self.starts = np.concatenate([[0.0], np.cumsum(self.durations)])

    def __call__(self, t: float):
        """(position, velocity) at time t (held at the last waypoint after the end)."""
        k = int(np.searchsorted(self.starts, t, side="right") - 1)
        if k >= len(self.durations):
            return self.waypoints[-1].copy(), np.zeros(3)
        T = self.durations[k]
        s = (t - self.starts[k]) / T
        p0, p1 = self.waypoints[k], self.waypoints[k + 1]
        shape = 10 * s**3 - 15 * s**4 + 6 * s**5
        rate = (30 * s**2 - 60 * s**3 + 30 * s**4) / T
        return p0 + (p1 - p0) * shape, (p1 - p0) * rate

