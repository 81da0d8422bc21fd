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

from cotransport.systems.safety.certificate import make_axes
from cotransport.systems.safety.filter import (PHI_MAX_RAD, SAFETY_STATUS_NAMES, BrakingBarrierConfig,
                                               NoSafetyFilterConfig, SafetyFilter, SafetyStatus, axes_feasible, decide,
                                               pack, unpack)
from cotransport.systems.safety.single_constraints import Constraint, barrier_constraints

__all__ = ["PHI_MAX_RAD", "SAFETY_STATUS_NAMES", "BrakingBarrierConfig", "Constraint", "NoSafetyFilterConfig",
           "SafetyFilter", "SafetyStatus", "axes_feasible", "barrier_constraints", "decide", "make_axes", "pack",
           "unpack"]
