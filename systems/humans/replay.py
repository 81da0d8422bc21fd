"""A recorded human: a force profile from a CSV file, played back.

The file has a header row and the columns ``t`` (or ``time``), ``Fx``, ``Fy``,
``Fz`` (N, world axes), ``tx``, ``ty``, ``tz`` (N·m, object axes), time in
seconds and strictly increasing. Two ways to play it (``hold``):

* ``linear`` (the default): a Drake ``TrajectorySource`` over a
  first-order-hold ``PiecewisePolynomial`` (linear between samples, the first
  sample before it starts and the last held after it ends), sampled by a
  ``ZeroOrderHold`` every period;
* ``zero_order``: a step profile, each row's wrench from its time until the
  next row's, sampled every period: a piecewise-constant profile, or a
  recorded human's wrench at its own period, replayed exactly.

The period is ``period_s`` (0: Ts); it may be shorter than Ts. A profile
beyond U^h is clipped to it, with one warning line: U^h means the same
whoever pushes.
"""

import csv
import dataclasses as dc
import logging
import math
import typing
from pathlib import Path

import numpy as np
from pydrake.systems.framework import Diagram, DiagramBuilder, LeafSystem
from pydrake.systems.primitives import TrajectorySource, ZeroOrderHold
from pydrake.trajectories import PiecewisePolynomial

from cotransport.systems.humans.base import HumanTask

WRENCH_COLUMNS = ("Fx", "Fy", "Fz", "tx", "ty", "tz")
TIME_COLUMNS = ("t", "time")
HOLDS = ("linear", "zero_order")
# A row counts from this long before its time on: the simulator's tick times
# are sums of periods, a few ulps off the times a file holds.
_TIME_TOLERANCE_S = 1e-9


class ReplayError(ValueError):
    """A replay CSV is malformed; the message names the file, the row and the problem."""


@dc.dataclass
class ReplayHumanConfig:
    """``human.model: !ReplayHumanConfig {csv: push.csv}`` (shorthand
    ``replay``): :class:`ReplayHuman`."""

    # The CSV file (see the module doc); a relative path is relative to the
    # scenario file.
    csv: str = dc.field(default="", metadata={"path": True})
    # How the rows are played: "linear" (interpolated between rows) or
    # "zero_order" (each row held until the next: a step profile).
    hold: str = "linear"
    # The period at which the profile is sampled and held, s; 0: Ts.
    period_s: float = 0.0

    name: typing.ClassVar[str] = "replay"
    bracing_distance_m: typing.ClassVar[float] = 0.0

    def problems(self):
        if not self.csv:
            yield "csv", "model 'replay' needs a CSV file"
        if self.hold not in HOLDS:
            yield "hold", f"must be one of {', '.join(HOLDS)}, got {self.hold!r}"
        if not self.period_s >= 0:
            yield "period_s", f"must be >= 0 (0: Ts), got {self.period_s}"

    def make(self, task: HumanTask) -> "ReplayHuman":
        profile = clip_to_box(load_force_profile(self.csv), task.u_max, self.csv)
        return ReplayHuman(profile, self.period_s or task.time_step_s, hold=self.hold)


def clip_to_box(profile: np.ndarray, u_max: np.ndarray, source="the profile") -> np.ndarray:
    """The profile (rows of time and wrench) with every wrench clipped to the
    box |u_i| <= u_max_i (U^h), and one warning line if that changed any."""
    wrench = profile[:, 1:]
    beyond = np.abs(wrench) > u_max
    if not beyond.any():
        return profile
    excess = float(np.max(np.abs(wrench) - u_max))
    logging.getLogger("cotransport").warning(
        "%s: %d of %d rows exceed U^h (|F| <= %g N, |tau| <= %g N·m), by up to %.3g; clipped to U^h",
        source, int(beyond.any(axis=1).sum()), len(profile), u_max[0], u_max[3], excess)
    return np.column_stack([profile[:, 0], np.clip(wrench, -u_max, u_max)])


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


class StepProfile(LeafSystem):
    """A step profile (rows of time and wrench, (n, 7)) sampled every
    ``period``: at a tick t the wrench of the last row at or before t (the
    first row's before it), held until the next tick.

    Output ports: human_wrench (6). State: the wrench held.
    """

    def __init__(self, profile: np.ndarray, period: float):
        super().__init__()
        self._times, self._wrenches = profile[:, 0].copy(), profile[:, 1:].copy()
        self._wrench_index = self.DeclareDiscreteState(self._wrenches[0])
        self.DeclarePeriodicDiscreteUpdateEvent(period, 0.0, self._update)
        self.DeclareStateOutputPort("human_wrench", self._wrench_index)

    def wrench_at(self, t: float) -> np.ndarray:
        row = max(0, int(np.searchsorted(self._times, t + _TIME_TOLERANCE_S, side="right")) - 1)
        return self._wrenches[row]

    def _update(self, context, discrete_state):
        discrete_state.set_value(self._wrench_index, self.wrench_at(context.get_time()))


class ReplayHuman(Diagram):
    """Plays a recorded wrench profile (see the module doc), ``hold``
    "linear" or "zero_order", sampled every ``time_step`` s (its own period).

    Output ports: human_wrench (6), the profile sampled at every period and held.
    """

    def __init__(self, profile: np.ndarray, time_step: float, hold: str = "linear"):
        super().__init__()
        profile = np.asarray(profile, float)
        builder = DiagramBuilder()
        if hold == "zero_order":
            self._step = builder.AddNamedSystem("profile", StepProfile(profile, time_step))
            builder.ExportOutput(self._step.GetOutputPort("human_wrench"), "human_wrench")
        else:
            self._step = None
            self._trajectory = profile_trajectory(profile)
            source = builder.AddNamedSystem("profile", TrajectorySource(self._trajectory))
            zoh = builder.AddNamedSystem("hold", ZeroOrderHold(time_step, 6))
            builder.Connect(source.get_output_port(), zoh.get_input_port())
            builder.ExportOutput(zoh.get_output_port(), "human_wrench")
        builder.BuildInto(self)

    def wrench_at(self, t: float) -> np.ndarray:
        """The profile's wrench at time t, (6,)."""
        return self._step.wrench_at(t) if self._step is not None else self._trajectory.value(t).ravel()
