"""A sample-and-hold of a vector signal with a chosen initial value."""

from __future__ import annotations

import numpy as np
from pydrake.systems.framework import LeafSystem


class SampleAndHold(LeafSystem):
    """Holds its input as sampled at every multiple of ``period``.

    Unlike a bare ZeroOrderHold its initial output is ``initial_value``, so a
    default Context already holds a meaningful sample (the object's start).
    Input ports: input (n). Output ports: output (n), the held sample.
    """

    def __init__(self, period: float, initial_value):
        super().__init__()
        initial_value = np.asarray(initial_value, float)
        self._input_port = self.DeclareVectorInputPort("input", len(initial_value))
        index = self.DeclareDiscreteState(initial_value)
        self.DeclarePeriodicDiscreteUpdateEvent(period, 0.0, self._sample)
        self.DeclareStateOutputPort("output", index)

    def _sample(self, context, discrete_state):
        discrete_state.get_mutable_vector(0).SetFromVector(self._input_port.Eval(context))
