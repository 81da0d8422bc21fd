"""The safety layer (``controller.safety_filter``): the smallest change of the
robot's wrench that keeps the object, for ever, out of everything the robot
knows and inside the workspace, whatever the human does within U^h.

:class:`BrakingBarrierConfig` (``barrier``, the default) is the certified
filter (``filter.py``; its period is one compiled kernel, ``kernels.py``, on
the certificate's pieces, ``certificate.py`` and ``certificate_kernels.py``,
and the one-axis problem of ``corridor.py``); :class:`NoSafetyFilterConfig`
(``none``) passes the policy's wrench through. Each robot-known constraint
alone, for the campaign's judge: ``single_constraints.py``. The argument and
its assumptions: ``docs/safety.md``.
"""

from cotransport.systems.safety.filter import (SAFETY_STATUS_NAMES, BrakingBarrierConfig, NoSafetyFilterConfig,
                                               SafetyFilter, SafetyStatus)
from cotransport.systems.safety.single_constraints import Constraint, barrier_constraints

__all__ = ["SAFETY_STATUS_NAMES", "BrakingBarrierConfig", "Constraint", "NoSafetyFilterConfig", "SafetyFilter",
           "SafetyStatus", "barrier_constraints"]
