"""Named controller configurations for studies and campaigns.

``POLICY`` is the paper's literal controller with that policy
(``controller.safety_filter: none``, the arbiter's ``paper`` preset and the
planner's: problem (2) with no terminal cost, speed or rate limit),
``POLICY+FILTER`` the policy with a safety layer and the arbiter's changes
that go with it (``trust_safe_stop+barrier`` is the default configuration).
"""

from __future__ import annotations

from cotransport.diagrams.scenario import POLICY_NAMES, SAFETY_FILTER_NAMES, ArbiterConfig
from cotransport.systems.mpc import MpcConfig

# The arbiter's fields that differ between the paper's policy and the one
# with the safety layer (the ``paper`` preset), and their values with the layer.
_PAPER = ArbiterConfig.shorthands["paper"]
_WITH_SAFETY_LAYER = {key: getattr(ArbiterConfig(), key) for key in _PAPER}

# The planner's likewise (its ``paper`` preset: problem (2) without additions).
_PAPER_PLANNER = MpcConfig.shorthands["paper"]
_PLANNER_WITH_SAFETY_LAYER = {key: getattr(MpcConfig(), key) for key in _PAPER_PLANNER}

DEFAULT_CONFIGURATION = "trust_safe_stop+barrier"


def configuration_overrides(name: str) -> dict:
    """The scenario overrides a configuration name stands for; ValueError if bad."""
    policy, _, safety = name.partition("+")
    safety = safety or "none"
    if policy not in POLICY_NAMES or safety not in SAFETY_FILTER_NAMES:
        raise ValueError(f"configuration {name!r}: expected POLICY or POLICY+FILTER with POLICY one of "
                         f"{', '.join(POLICY_NAMES)} and FILTER one of {', '.join(SAFETY_FILTER_NAMES)}")
    arbiter = _PAPER if safety == "none" else _WITH_SAFETY_LAYER
    planner = _PAPER_PLANNER if safety == "none" else _PLANNER_WITH_SAFETY_LAYER
    return {"controller.policy": policy, "controller.safety_filter": safety,
            **{f"controller.arbiter.{key}": value for key, value in arbiter.items()},
            **{f"controller.mpc.{key}": value for key, value in planner.items()}}


def parse_configurations(text: str, option: str = "--policies") -> list:
    """A comma-separated list of configuration names, each checked."""
    names = [p.strip() for p in text.split(",") if p.strip()]
    if not names:
        raise ValueError(f"{option}: give at least one configuration")
    for name in names:
        try:
            configuration_overrides(name)
        except ValueError as e:
            raise ValueError(f"{option}: {e}") from None
    return names
