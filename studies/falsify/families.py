"""The falsifier's search spaces (:mod:`cotransport.studies.falsify`): each
family decodes genes in [0, 1] into a human within U^h, either a closed-loop
adversary (:class:`~cotransport.systems.humans.AdversaryHumanConfig`: a push,
the same with a flipped torque, a push released at speed) or a
piecewise-constant force and torque profile replayed at the humans' own
period. ``docs/falsification.md``, *The search spaces*.
"""

from __future__ import annotations

import csv
import dataclasses as dc
import math
from pathlib import Path

import numpy as np

from cotransport.systems.humans import AdversaryHumanConfig, ReplayHumanConfig
from cotransport.systems.humans.adversary import TARGETS


@dc.dataclass(frozen=True)
class Space:
    """What a family's genes (each in [0, 1]) decode against: the scene's U^h,
    the run's length and the periods."""

    u_max: tuple  # U^h, (6,)
    duration_s: float
    segment_s: float  # a profile's segment length
    period_s: float  # the humans' own period: the safety filter's (Ts / 4 without one)


def _push_fields(x, space: Space) -> dict:
    """The adversary's push from genes (start, target, corner, force, diagonal, lateral x3)."""
    return {"start_s": float(x[0]) * min(2.0, space.duration_s / 2),
            "target": TARGETS[min(int(3 * x[1]), 2)], "corner": min(int(9 * x[2]), 8) - 1,
            "force_fraction": float(x[3]), "diagonal": bool(x[4] >= 0.5),
            "lateral": [float(2 * v - 1) for v in x[5:8]], "period_s": space.period_s}


class PushFamily:
    """A full push toward the nearest robot-known obstacle or face, or a workspace corner."""

    name = "push"
    extra = 0

    def dimension(self, space: Space) -> int:
        return 8 + self.extra

    def fields(self, x, space: Space) -> dict:
        return _push_fields(x, space)

    def human(self, x, space: Space):
        return AdversaryHumanConfig(**self.fields(x, space))

    def start_s(self, x, space: Space) -> float:
        return self.fields(x, space)["start_s"]

    def params(self, x, space: Space) -> dict:
        return self.fields(x, space)


class TorqueFlipFamily(PushFamily):
    """The push, with a torque at up to U^h flipped in sign at every tick
    (between the wrist sensor's samples)."""

    name = "torque_flip"
    extra = 3

    def fields(self, x, space: Space) -> dict:
        return {**_push_fields(x, space), "torque_fraction": [float(2 * v - 1) for v in x[8:11]],
                "flip_torque": True}


class PushReleaseFamily(PushFamily):
    """The push, then letting go at full speed (or after a time)."""

    name = "push_release"
    extra = 2

    def fields(self, x, space: Space) -> dict:
        return {**_push_fields(x, space), "push_s": 0.2 + float(x[8]) * space.duration_s / 2,
                "release_speed_m_per_s": 0.3 + 0.7 * float(x[9])}


def write_profile(rows: np.ndarray, path: Path) -> Path:
    """Rows of time and wrench as a replay CSV, every bit kept."""
    with Path(path).open("w", newline="") as f:
        writer = csv.writer(f)
        writer.writerow(["time", "Fx", "Fy", "Fz", "tx", "ty", "tz"])
        writer.writerows([[repr(float(v)) for v in r] for r in rows])
    return Path(path)


@dc.dataclass(frozen=True)
class StepProfile:
    """A step profile (rows of time and wrench) replayed at ``period_s``: the
    falsifier's open-loop human, run as the registered replay model."""

    rows: np.ndarray
    period_s: float

    def config(self, folder: Path):
        csv_file = write_profile(self.rows, Path(folder) / "profile.csv")
        return ReplayHumanConfig(csv=str(csv_file), hold="zero_order", period_s=self.period_s)


class ProfileFamily:
    """Piecewise-constant force and torque, every value within U^h, one
    segment every ``segment_s`` (a whole number of the filter's periods)."""

    name = "profile"

    def segments(self, space: Space) -> int:
        return max(1, math.ceil(space.duration_s / space.segment_s - 1e-9))

    def dimension(self, space: Space) -> int:
        return 6 * self.segments(space)

    def rows(self, x, space: Space) -> np.ndarray:
        K = self.segments(space)
        values = (2 * np.asarray(x, float).reshape(K, 6) - 1) * np.asarray(space.u_max)
        return np.column_stack([space.segment_s * np.arange(K), values])

    def human(self, x, space: Space):
        return StepProfile(self.rows(x, space), space.period_s)

    def start_s(self, x, space: Space) -> float:
        return 0.0

    def params(self, x, space: Space) -> dict:
        rows = self.rows(x, space)
        return {"segment_s": space.segment_s, "max_force_N": float(np.abs(rows[:, 1:4]).max()),
                "max_torque_Nm": float(np.abs(rows[:, 4:7]).max())}


FAMILIES = {f.name: f for f in (PushFamily(), TorqueFlipFamily(), PushReleaseFamily(), ProfileFamily())}
