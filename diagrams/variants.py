"""The registry of variants: every kind of piece a scenario can choose, by type.

A variant is a config dataclass in ``systems/`` (hardware_sim style): YAML
picks one with a tag (``human.model: !ReplayHumanConfig {csv: push.csv}``),
the diagram dispatches on its type, and its ``make(...)`` builds the system.
Each also answers to shorthand names (``shorthands``, or its ``name``), the
names of the command line (``--policy mpc_only``), of ``--set`` and of
scenario files written for the earlier, string-valued schema.

Adding a variant: write its module in ``systems/`` and add its class to the
tuple of its kind below: that is the one registration line
(``docs/architecture.md``).
"""

from __future__ import annotations

import typing

from cotransport.systems.humans import (AdversaryHumanConfig, BlendedHumanConfig, LiveHumanConfig,
                                        OracleFollowerConfig, ReplayHumanConfig)
from cotransport.systems.mpc import FastMpcConfig, ReferencePlannerConfig, SparseMpcConfig
from cotransport.systems.policies import FollowerConfig, MpcOnlyConfig, TrustConfig, TrustSafeStopConfig
from cotransport.systems.safety import BrakingBarrierConfig, NoSafetyFilterConfig
from cotransport.systems.ur5e import KinematicArmConfig
from cotransport.systems.ur5e_dynamic import DynamicArmConfig

# The first of each tuple is the default (and what an untagged mapping loads as).
HUMAN_MODELS = (BlendedHumanConfig, ReplayHumanConfig, LiveHumanConfig, OracleFollowerConfig, AdversaryHumanConfig)
POLICIES = (TrustSafeStopConfig, TrustConfig, MpcOnlyConfig, FollowerConfig)
PLANNERS = (FastMpcConfig, SparseMpcConfig, ReferencePlannerConfig)
SAFETY_FILTERS = (BrakingBarrierConfig, NoSafetyFilterConfig)
ARMS = (KinematicArmConfig, DynamicArmConfig)

HumanModel = typing.Union[HUMAN_MODELS]
PolicyVariant = typing.Union[POLICIES]
PlannerVariant = typing.Union[PLANNERS]
SafetyFilterVariant = typing.Union[SAFETY_FILTERS]
ArmVariant = typing.Union[ARMS]


def shorthands(kinds: tuple) -> dict:
    """Shorthand name -> (config class, its field values), for one kind."""
    table = {}
    for cls in kinds:
        for name, fields in (getattr(cls, "shorthands", None) or {cls.name: {}}).items():
            table[name] = (cls, fields)
    return table


def from_shorthand(kinds: tuple, name: str):
    """The config instance a shorthand name stands for; KeyError if none."""
    cls, fields = shorthands(kinds)[name]
    return cls(**fields)


def union_members(schema) -> tuple:
    """The classes of a Union type (empty if it is none)."""
    if typing.get_origin(schema) is typing.Union:
        return typing.get_args(schema)
    return ()
