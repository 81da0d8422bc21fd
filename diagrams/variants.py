"""The registry of variants: every kind of piece a scenario can choose, by type.

A variant is a config dataclass in ``systems/`` (hardware_sim style): YAML
picks one with a tag (``human.model: !ReplayHumanConfig {csv: push.csv}``)
or a shorthand name (``human.model: replay``, ``--set human.model=replay``),
and the config builds its part of the diagram. Each kind names the interface
its configs implement (``docs/architecture.md``); the wiring calls that
interface and nothing else.

Adding a variant: write its module in ``systems/`` and add its class to the
list of its kind below: that is the one registration line. A config written
elsewhere (a test, a user's package) is registered with
``SAFETY_FILTERS.register(MyFilterConfig)``, which makes its tag loadable
from files and ``--set``. A config of no registered class is an error
naming it (:class:`VariantError`), wherever it appears.

A scenario field that holds a kind is typed by the kind itself
(``arm: ARMS`` in ``diagrams/schema.py``): the loader asks the kind for its
registered classes when it reads a value (:func:`variant_classes`,
:func:`variant_fields`), so registering a class rewrites no annotation.
"""

from __future__ import annotations

import dataclasses as dc

from cotransport.systems.arbiter import FollowerConfig, MpcOnlyConfig, TrustConfig, TrustSafeStopConfig
from cotransport.systems.arm import DynamicArmConfig, KinematicArmConfig
from cotransport.systems.humans import (AdversaryHumanConfig, BlendedHumanConfig, ImpedanceHumanConfig,
                                        LiveHumanConfig, OracleFollowerConfig, ReplayHumanConfig)
from cotransport.systems.mpc import FastMpcConfig, ReferencePlannerConfig, SparseMpcConfig
from cotransport.systems.safety import BrakingBarrierConfig, NoSafetyFilterConfig


class VariantError(ValueError):
    """A config that is not of a registered class of its kind, or a class
    that does not implement its kind's interface."""


class VariantKind:
    """One kind of variant: its registered config classes (the first is the
    default, and what an untagged mapping loads as) and the members every
    class of the kind must have (its interface)."""

    def __init__(self, name: str, interface: tuple, classes: list):
        self.name, self.interface = name, tuple(interface)
        self._classes: list = []
        for cls in classes:
            self.register(cls)

    @property
    def classes(self) -> tuple:
        return tuple(self._classes)

    @property
    def default(self) -> type:
        return self._classes[0]

    def __repr__(self) -> str:
        return f"VariantKind({self.name!r})"

    def __iter__(self):
        return iter(self._classes)

    def register(self, cls: type) -> type:
        """Add a config class (its tag, its shorthands); returns it, so that it
        may decorate the class."""
        missing = [member for member in self.interface if not hasattr(cls, member)]
        if not dc.is_dataclass(cls) or missing:
            raise VariantError(f"{cls.__name__} cannot be {_article(self.name)} {self.name}: "
                               + (f"it lacks {', '.join(missing)}" if missing else "it is not a dataclass"))
        if cls in self._classes:
            return cls
        taken = {c.__name__ for c in self._classes}
        clash = set(shorthand_names(cls)) & set(self.shorthands())
        if cls.__name__ in taken or clash:
            raise VariantError(f"{cls.__name__}: the tag or shorthand {sorted(clash) or cls.__name__} "
                               f"is already a registered {self.name}")
        self._classes.append(cls)
        return cls

    def unregister(self, cls: type) -> None:
        """Remove a class registered with :meth:`register` (a test's cleanup)."""
        self._classes.remove(cls)

    def shorthands(self) -> dict:
        """Shorthand name -> (config class, its field values)."""
        table = {}
        for cls in self._classes:
            for name, fields in shorthand_names(cls).items():
                table[name] = (cls, fields)
        return table

    def from_shorthand(self, name: str):
        """The config instance a shorthand name stands for; KeyError if none."""
        cls, fields = self.shorthands()[name]
        return cls(**fields)

    def require(self, config, path: str) -> None:
        """Raise VariantError unless ``config`` is of a registered class."""
        if type(config) not in self._classes:
            known = ", ".join(c.__name__ for c in self._classes)
            raise VariantError(f"{path}: {type(config).__name__} is not a registered {self.name} "
                               f"(registered: {known}; register it with diagrams.variants)")


def _article(noun: str) -> str:
    return "an" if noun[0] in "aeiou" else "a"


def shorthand_names(cls) -> dict:
    """A config class's shorthands (its ``shorthands``, else its ``name``)."""
    return getattr(cls, "shorthands", None) or {cls.name: {}}


# The kinds and their registered classes: one line per variant.
HUMAN_MODELS = VariantKind("human model", ("name", "problems", "make", "bracing_distance_m"), [
    BlendedHumanConfig,
    ImpedanceHumanConfig,
    ReplayHumanConfig,
    LiveHumanConfig,
    OracleFollowerConfig,
    AdversaryHumanConfig,
])
POLICIES = VariantKind("policy", ("name", "problems", "safe_stop", "inferred_zone", "uses_trust", "alpha"), [
    TrustSafeStopConfig,
    TrustConfig,
    MpcOnlyConfig,
    FollowerConfig,
])
PLANNERS = VariantKind("planner", ("name", "problems", "make"), [
    FastMpcConfig,
    SparseMpcConfig,
    ReferencePlannerConfig,
])
SAFETY_FILTERS = VariantKind("safety filter", ("name", "problems", "task_problems", "period_s", "certified_scale",
                                               "make"), [
    BrakingBarrierConfig,
    NoSafetyFilterConfig,
])
ARMS = VariantKind("arm", ("name", "problems", "limits", "add_to"), [
    KinematicArmConfig,
    DynamicArmConfig,
])
KINDS = (HUMAN_MODELS, POLICIES, PLANNERS, SAFETY_FILTERS, ARMS)


def variant_classes(schema) -> tuple:
    """The registered classes of a field typed by a kind (empty for any
    other type), as they stand when asked."""
    return schema.classes if isinstance(schema, VariantKind) else ()


def variant_fields(schema: type, path: str = ""):
    """(dotted path, kind) for every field of a config dataclass, and of the
    configs inside it, that holds a kind of variant."""
    for f in dc.fields(schema):
        dotted = f"{path}.{f.name}" if path else f.name
        if isinstance(f.type, VariantKind):
            yield dotted, f.type
        elif dc.is_dataclass(f.type):
            yield from variant_fields(f.type, dotted)


def require_registered(scenario) -> None:
    """Raise VariantError unless every variant of the scenario is of a
    registered class of its kind."""
    for path, kind in variant_fields(type(scenario)):
        value = scenario
        for part in path.split("."):
            value = getattr(value, part)
        kind.require(value, path)
