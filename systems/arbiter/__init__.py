"""The robot's policy between the planner and the safety layer: trust (5),
policy (7), safe stop (8) and the inferred obstacle zone (6) of the paper
(:class:`TrustArbiter`, ``arbitration.py``), configured by
``controller.arbiter`` (:class:`ArbiterConfig`, ``config.py``) and
``controller.policy`` (the :class:`Policy` variants, ``policies.py``).
What each equation becomes here: ``docs/arbiter.md``.
"""

from cotransport.systems.arbiter.arbitration import (MODE_NOMINAL, MODE_RELEASED, MODE_SAFE_STOP, STATUS_NAMES,
                                                     ArbiterStatus, TrustArbiter)
from cotransport.systems.arbiter.config import ArbiterConfig, ArbiterSettings, OppositionMemory, ReleaseDetection
from cotransport.systems.arbiter.policies import (FollowerConfig, MpcOnlyConfig, Policy, TrustConfig,
                                                  TrustSafeStopConfig, trust)

__all__ = ["MODE_NOMINAL", "MODE_RELEASED", "MODE_SAFE_STOP", "STATUS_NAMES", "ArbiterConfig", "ArbiterSettings",
           "ArbiterStatus", "FollowerConfig", "MpcOnlyConfig", "OppositionMemory", "Policy", "ReleaseDetection",
           "TrustArbiter", "TrustConfig", "TrustSafeStopConfig", "trust"]
