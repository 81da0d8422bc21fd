"""The wrist force/torque sensor between the human's true wrench and the robot.

The robot never sees u^h itself, only this sensor's output, which at the tick
t is the wrench the human applied over the previous period, u^h_{t-Ts} (the
paper's one-sample delay), plus a constant bias and white Gaussian noise; a
lost sample (probability ``dropout_probability``) repeats the previous
measurement.

Faults (for adversarial campaigns), each over [start, start + duration):
``dropout`` loses every sample (the last measurement stands), ``freeze``
likewise (a stuck reading), ``bias`` adds a constant wrench, ``nan`` reads
NaN on every axis.
"""


import dataclasses as dc
import typing

import numpy as np
from pydrake.systems.framework import LeafSystem

FAULT_KINDS = ("dropout", "freeze", "bias", "nan")


@dc.dataclass(frozen=True)
class SensorFault:
    kind: str  # one of FAULT_KINDS
    start_s: float
    duration_s: float  # inf: to the end of the run
    bias: np.ndarray = dc.field(default_factory=lambda: np.zeros(6))  # (6,) for "bias", N and N·m

    def active(self, t: float) -> bool:
        return self.start_s - 1e-9 <= t < self.start_s + self.duration_s - 1e-9


@dc.dataclass
class SensorFaultConfig:
    """A fault over an interval (``sensor.faults``, adversarial campaigns)."""

    # One of FAULT_KINDS: "dropout" (every sample lost), "freeze" (a stuck
    # reading), "bias" (a constant wrench added) or "nan" (NaN on every axis).
    kind: str = "dropout"
    # When it begins and how long it lasts, s (0: to the end of the run).
    start_s: float = 0.0
    duration_s: float = 0.0
    # For "bias": the wrench added, N and N·m (force in W, torque in O).
    bias: typing.List[float] = dc.field(default_factory=lambda: [0.0] * 6)

    def problems(self):
        if self.kind not in FAULT_KINDS:
            yield "kind", f"must be one of {FAULT_KINDS}, got {self.kind!r}"
        for key in ("start_s", "duration_s"):
            if not getattr(self, key) >= 0:
                yield key, f"must be >= 0, got {getattr(self, key)}"
        if len(self.bias) != 6:
            yield "bias", f"expected 6 numbers, got {len(self.bias)}"

    def fault(self) -> "SensorFault":
        return SensorFault(self.kind, self.start_s, self.duration_s if self.duration_s > 0 else np.inf,
                           np.asarray(self.bias, float))


@dc.dataclass
class SensorConfig:
    """``sensor``: the wrist force/torque sensor between the human's true wrench and the robot."""

    # White noise, standard deviation per axis, N and N·m.
    force_noise_N: float = 0.2
    torque_noise_Nm: float = 0.02
    # A constant bias, N (W) and N·m (O).
    force_bias_N: typing.List[float] = dc.field(default_factory=lambda: [0.0, 0.0, 0.0])
    torque_bias_Nm: typing.List[float] = dc.field(default_factory=lambda: [0.0, 0.0, 0.0])
    # Probability that a sample is lost (the sensor then repeats its last one).
    dropout_probability: float = 0.0
    # Faults over given intervals (adversarial campaigns).
    faults: typing.List[SensorFaultConfig] = dc.field(default_factory=list)

    def problems(self):
        for key in ("force_noise_N", "torque_noise_Nm"):
            if not getattr(self, key) >= 0:
                yield key, f"must be >= 0, got {getattr(self, key)}"
        for key in ("force_bias_N", "torque_bias_Nm"):
            if len(getattr(self, key)) != 3:
                yield key, f"expected 3 numbers, got {len(getattr(self, key))}"
        if not 0 <= self.dropout_probability < 1:
            yield "dropout_probability", f"must be in [0, 1), got {self.dropout_probability}"

    def make(self, time_step: float) -> "ForceTorqueSensor":
        """The sensor, sampling every ``time_step``."""
        return ForceTorqueSensor(time_step, self.force_noise_N, self.torque_noise_Nm,
                                 np.concatenate([self.force_bias_N, self.torque_bias_Nm]), self.dropout_probability,
                                 tuple(f.fault() for f in self.faults))


class ForceTorqueSensor(LeafSystem):
    """Input ports:
        true_wrench (6): u^h (force W N, torque O N·m), the human's output.
        noise (6): standard normal samples (a RandomSource).
        dropout (1): uniform samples in [0, 1) (a RandomSource).
    Output ports:
        measured_wrench (6): u^h_{t-Ts} + bias + noise, held every Ts.
    """

    def __init__(self, time_step: float, force_noise: float = 0.0, torque_noise: float = 0.0,
                 bias=np.zeros(6), dropout_probability: float = 0.0, faults: tuple = ()):
        super().__init__()
        self._sigma = np.array([force_noise] * 3 + [torque_noise] * 3)
        self._bias = np.asarray(bias, float)
        self._dropout = dropout_probability
        self._faults = tuple(faults)
        self._true_port = self.DeclareVectorInputPort("true_wrench", 6)
        self._noise_port = self.DeclareVectorInputPort("noise", 6)
        self._dropout_port = self.DeclareVectorInputPort("dropout", 1)
        self._measured_index = self.DeclareDiscreteState(6)
        self.DeclarePeriodicDiscreteUpdateEvent(time_step, 0.0, self._sample)
        self.DeclareStateOutputPort("measured_wrench", self._measured_index)

    def _sample(self, context, discrete_state):
        active = [f for f in self._faults if f.active(context.get_time())]
        if any(f.kind in ("dropout", "freeze") for f in active):
            return
        if self._dropout > 0 and self._dropout_port.Eval(context)[0] < self._dropout:
            return  # a lost sample: the last measurement stands
        measured = (self._true_port.Eval(context) + self._bias
                    + self._sigma * self._noise_port.Eval(context))
        for f in active:
            if f.kind == "bias":
                measured = measured + f.bias
            elif f.kind == "nan":
                measured = np.full(6, np.nan)
        discrete_state.set_value(self._measured_index, measured)
