"""A recorded human: a force profile from a CSV file, played back.

The file has a header row and the columns ``t`` (or ``time``), ``Fx``, ``Fy``,
``Fz`` (N, world axes), ``tx``, ``ty``, ``tz`` (N·m, object axes), time in
seconds and strictly increasing. The profile is a Drake ``TrajectorySource``
over a first-order-hold ``PiecewisePolynomial`` (linear between samples, the
first sample before it starts and the last held after it ends), sampled by a
``ZeroOrderHold`` every Ts like every other human.
"""

import csv
import dataclasses as dc
import math
import typing
from pathlib import Path

import numpy as np
from pydrake.systems.framework import Diagram, DiagramBuilder
from pydrake.systems.primitives import TrajectorySource, ZeroOrderHold
from pydrake.trajectories import PiecewisePolynomial

from cotransport.systems.humans.base import HumanTask

WRENCH_COLUMNS = ("Fx", "Fy", "Fz", "tx", "ty", "tz")
TIME_COLUMNS = ("t", "time")


class ReplayError(ValueError):
    """A replay CSV is malformed; the message names the file, the row and the problem."""


@dc.dataclass
class ReplayHumanConfig:
    """``human.model: !ReplayHumanConfig {csv: push.csv}`` (shorthand
    ``replay``): :class:`ReplayHuman`."""

    # The CSV file (see the module doc); a relative path is relative to the
    # scenario file.
    csv: str = dc.field(default="", metadata={"path": True})

    name: typing.ClassVar[str] = "replay"
    bracing_distance_m: typing.ClassVar[float] = 0.0

    def problems(self):
        if not self.csv:
            yield "csv", "model 'replay' needs a CSV file"

    def make(self, task: HumanTask) -> "ReplayHuman":
        return ReplayHuman(load_force_profile(self.csv), task.time_step)


def load_force_profile(filename) -> np.ndarray:
    """Read a force profile CSV (see the module doc). Returns a (rows, 7)
    array: time, then the six wrench components."""
    path = Path(filename)
    if not path.is_file():
        raise ReplayError(f"{filename}: no such file")
    with path.open(newline="") as f:
        reader = csv.DictReader(f)
        header = [h.strip() for h in (reader.fieldnames or [])]
        time_column = next((c for c in TIME_COLUMNS if c in header), None)
        missing = [c for c in WRENCH_COLUMNS if c not in header]
        if time_column is None:
            missing.insert(0, "t (or time)")
        if missing:
            raise ReplayError(f"{filename}: missing column(s) {', '.join(missing)} "
                              f"(needs t or time, {', '.join(WRENCH_COLUMNS)})")
        columns = (time_column,) + WRENCH_COLUMNS
        rows = []
        for line, row in enumerate(reader, start=2):
            row = {k.strip(): v for k, v in row.items() if k is not None}
            try:
                values = [float(row[c]) for c in columns]
            except (TypeError, ValueError):
                raise ReplayError(f"{filename}: line {line}: every column must be a number") from None
            if not all(math.isfinite(v) for v in values):
                bad = [c for c, v in zip(columns, values) if not math.isfinite(v)]
                raise ReplayError(f"{filename}: line {line}: column {bad[0]} is not finite ({row[bad[0]]})")
            rows.append(values)
    if not rows:
        raise ReplayError(f"{filename}: no data rows")
    data = np.array(rows)
    steps = np.diff(data[:, 0])
    if np.any(steps <= 0):
        line = int(np.argmax(steps <= 0)) + 3
        raise ReplayError(f"{filename}: line {line}: time must increase strictly "
                          f"({data[line - 3, 0]} then {data[line - 2, 0]})")
    return data


def profile_trajectory(profile: np.ndarray) -> PiecewisePolynomial:
    """The profile as a first-order hold (a single sample: held constant)."""
    times, values = profile[:, 0], profile[:, 1:].T
    if len(times) == 1:
        times, values = np.array([times[0], times[0] + 1.0]), np.repeat(values, 2, axis=1)
    return PiecewisePolynomial.FirstOrderHold(times, values)


class ReplayHuman(Diagram):
    """Plays a recorded wrench profile (see the module doc).

    Output ports: human_wrench (6), the profile sampled at every Ts and held.
    """

    def __init__(self, profile: np.ndarray, time_step: float):
        super().__init__()
        self._trajectory = profile_trajectory(np.asarray(profile, float))
        builder = DiagramBuilder()
        source = builder.AddNamedSystem("profile", TrajectorySource(self._trajectory))
        hold = builder.AddNamedSystem("hold", ZeroOrderHold(time_step, 6))
        builder.Connect(source.get_output_port(), hold.get_input_port())
        builder.ExportOutput(hold.get_output_port(), "human_wrench")
        builder.BuildInto(self)

    def wrench_at(self, t: float) -> np.ndarray:
        """The profile's wrench at time t, (6,)."""
        return self._trajectory.value(t).ravel()
