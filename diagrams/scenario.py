"""Typed scenarios: what a run simulates, loaded from YAML.

A scenario file overrides the defaults of :class:`Scenario` (Drake's
``yaml_load_typed`` convention, as in its ``hardware_sim`` example); the
schema, every field documented where it is declared, is
:mod:`cotransport.diagrams.schema` (its names are offered here too). Units
are SI; angles in files are in degrees where the field name ends in ``_deg``
and in radians elsewhere.

A variant field takes a YAML tag (``policy: !MpcOnlyConfig {}``) or a
shorthand name (``policy: mpc_only``), see :mod:`cotransport.diagrams.variants`;
a section whose config names presets takes their names too
(``controller.arbiter: paper``). Files and ``--set`` read every value the
same way (:func:`apply_overrides`).

Loading checks everything and raises :class:`ScenarioError`, whose message
names the file, the field and what is wrong: every section's own
``problems()`` (a walk of the tree), then what depends on several sections
(:func:`validate`).
"""

import dataclasses as dc
import math
import re
import types
import typing
from pathlib import Path

from pydrake.common.yaml import yaml_dump, yaml_load_data, yaml_load_file, yaml_load_typed

from cotransport.diagrams.schema import (KNOWERS, SCENARIO_DIR, ArbiterConfig, ControllerConfig, HumanConfig, MpcConfig,
                                         ObjectConfig, ObstacleConfig, PoseConfig, RobotConfig, Scenario, ScenarioError,
                                         SensorConfig, SensorFaultConfig, SimulationConfig, WorkspaceConfig)
from cotransport.diagrams.variants import (HUMAN_MODELS, PLANNERS, POLICIES, SAFETY_FILTERS, VariantError,
                                           VariantKind, require_registered, shorthand_names, variant_classes)

POLICY_NAMES = tuple(POLICIES.shorthands())
PLANNER_NAMES = tuple(PLANNERS.shorthands())
HUMAN_MODEL_NAMES = tuple(HUMAN_MODELS.shorthands())
SAFETY_FILTER_NAMES = tuple(SAFETY_FILTERS.shorthands())

__all__ = ["HUMAN_MODEL_NAMES", "KNOWERS", "PLANNER_NAMES", "POLICY_NAMES", "SAFETY_FILTER_NAMES", "SCENARIO_DIR",
           "ArbiterConfig", "ControllerConfig", "HumanConfig", "MpcConfig", "ObjectConfig", "ObstacleConfig",
           "PoseConfig", "RobotConfig", "Scenario", "ScenarioError", "SensorConfig", "SensorFaultConfig",
           "SimulationConfig", "WorkspaceConfig", "apply_overrides", "load_scenario", "problems", "save_scenario",
           "shipped_scenario", "validate"]


def _fields(schema) -> dict:
    """The YAML fields of a config dataclass and their types (not its ClassVars)."""
    return {f.name: f.type for f in dc.fields(schema)}


def _join(path: str, key) -> str:
    return f"{path}.{key}" if path else str(key)


# --------------------------------------------------------------------------
# Raw YAML against the schema: the one path of files and --set
# --------------------------------------------------------------------------

def _tagged_member(raw: dict, members: tuple, path: str, filename):
    """The variant class a raw mapping's YAML tag names (the kind's first, untagged)."""
    tag = raw.get("_tag")
    if tag is None:
        return members[0]
    for cls in members:
        if "!" + cls.__name__ == tag:
            return cls
    known = ", ".join("!" + c.__name__ for c in members)
    raise ScenarioError(filename, path, f"unknown tag {tag} (known: {known})")


def _presets(schema) -> dict:
    """Name -> raw mapping, for a variant field (its classes' shorthands, as
    tagged mappings) or a config class that names presets (``shorthands``)."""
    members = variant_classes(schema)
    if members:
        return {name: {"_tag": "!" + cls.__name__, **fields}
                for cls in members for name, fields in shorthand_names(cls).items()}
    if dc.is_dataclass(schema):
        return dict(getattr(schema, "shorthands", {}))
    return {}


def _preset(raw: str, schema, path: str, filename) -> dict:
    table = _presets(schema)
    if raw not in table:
        raise ScenarioError(filename, path, f"must be one of {', '.join(table)}, got {raw!r}")
    return dict(table[raw])


# YAML 1.1 reads an exponent without a dot (1e-3) as text; for a float field it is a number.
_EXPONENT_NUMBER = re.compile(r"[-+]?(\d+\.?\d*|\.\d+)[eE][-+]?\d+")


def _checked_number(raw, schema, path: str, filename):
    if schema is float:
        if isinstance(raw, str) and _EXPONENT_NUMBER.fullmatch(raw.strip()):
            raw = float(raw)
        if isinstance(raw, bool) or not isinstance(raw, (int, float)):
            raise ScenarioError(filename, path, f"expected a number, got {raw!r}")
        if not math.isfinite(raw):
            raise ScenarioError(filename, path, f"must be finite, got {raw!r}")
    elif schema is int and (isinstance(raw, bool) or not isinstance(raw, int)):
        raise ScenarioError(filename, path, f"expected an integer, got {raw!r}")
    elif schema is bool and not isinstance(raw, bool):
        raise ScenarioError(filename, path, f"expected true or false, got {raw!r}")
    elif schema is str and not isinstance(raw, str):
        raise ScenarioError(filename, path, f"expected a string, got {raw!r}")
    return raw


def _optional_of(schema):
    """X for a field typed ``X | None`` (``typing.Optional[X]``), else None."""
    args = typing.get_args(schema)
    if typing.get_origin(schema) in (typing.Union, types.UnionType) and len(args) == 2 and type(None) in args:
        return next(a for a in args if a is not type(None))
    return None


def typed_raw(raw, schema, path: str, filename):
    """The raw YAML value ``raw`` checked against ``schema`` (naming the bad
    field), with every shorthand or preset name replaced by the mapping it
    stands for: what ``yaml_load_typed`` then reads."""
    members = variant_classes(schema)
    if isinstance(raw, str) and _presets(schema):
        raw = _preset(raw, schema, path, filename)
    if members:
        if not isinstance(raw, dict):
            names = ", ".join("!" + c.__name__ for c in members)
            raise ScenarioError(filename, path, f"expected one of {names}, got {raw!r}")
        cls = _tagged_member(raw, members, path, filename)
        body = typed_raw({k: v for k, v in raw.items() if k != "_tag"}, cls, path, filename)
        return {"_tag": raw["_tag"], **body} if "_tag" in raw else body
    if dc.is_dataclass(schema):
        if not isinstance(raw, dict):
            raise ScenarioError(filename, path or "<top>", f"expected a mapping of {schema.__name__} fields, got {raw!r}")
        fields = _fields(schema)
        out = {}
        for key, value in raw.items():
            if key == "_tag":
                raise ScenarioError(filename, path or "<top>", f"a tag ({value}) is not allowed here")
            if key not in fields:
                raise ScenarioError(filename, _join(path, key), f"unknown field (known: {', '.join(fields)})")
            out[key] = typed_raw(value, fields[key], _join(path, key), filename)
        return out
    optional = _optional_of(schema)
    if optional is not None:
        return None if raw is None else typed_raw(raw, optional, path, filename)
    if typing.get_origin(schema) in (list, typing.List):
        if not isinstance(raw, list):
            raise ScenarioError(filename, path, f"expected a list, got {raw!r}")
        (item,) = typing.get_args(schema)
        return [typed_raw(value, item, f"{path}[{i}]", filename) for i, value in enumerate(raw)]
    return _checked_number(raw, schema, path, filename)


def _holds_variants(schema) -> bool:
    """Whether a field of this type is, or holds, a variant."""
    return isinstance(schema, VariantKind) or (dc.is_dataclass(schema) and
                                               any(_holds_variants(f.type) for f in dc.fields(schema)))


def _load(schema, raw: dict, defaults=None, path: str = "", filename="<scenario>"):
    """A config of ``schema`` (a dataclass; ``defaults`` or a fresh one) from a
    checked raw mapping: Drake's ``yaml_load_typed`` for its fields, and for
    a field that holds a variant, the class its tag names, loaded the same way."""
    fields = _fields(schema)
    plain = {key: value for key, value in raw.items() if not _holds_variants(fields[key])}
    config = yaml_load_typed(schema=schema, data=yaml_dump(plain) if plain else "{}", defaults=defaults)
    for key, value in raw.items():
        if key in plain:
            continue
        members, dotted = variant_classes(fields[key]), _join(path, key)
        if members:
            cls = _tagged_member(value, members, dotted, filename)
            setattr(config, key, _load(cls, {k: v for k, v in value.items() if k != "_tag"}, None, dotted, filename))
        else:
            setattr(config, key, _load(fields[key], value, getattr(config, key), dotted, filename))
    return config


def _plain(value, schema):
    """A config tree as plain YAML data, each variant under its class's tag
    (what :func:`typed_raw` reads back)."""
    if variant_classes(schema):
        return {"_tag": "!" + type(value).__name__, **_plain(value, type(value))}
    if dc.is_dataclass(schema):
        return {f.name: _plain(getattr(value, f.name), f.type) for f in dc.fields(schema)}
    optional = _optional_of(schema)
    if optional is not None:
        return None if value is None else _plain(value, optional)
    if typing.get_origin(schema) in (list, typing.List):
        (item,) = typing.get_args(schema)
        return [_plain(v, item) for v in value]
    return schema(value)


def _resolve_paths(config, folder: Path) -> None:
    """Make every relative file path of the tree (a field with ``metadata={"path":
    True}``, e.g. a replay's CSV) relative to ``folder``."""
    for f in dc.fields(config):
        value = getattr(config, f.name)
        if f.metadata.get("path") and value and not Path(value).is_absolute():
            setattr(config, f.name, str((folder / value).resolve()))
        elif dc.is_dataclass(value):
            _resolve_paths(value, folder)
        elif isinstance(value, list):
            for item in value:
                if dc.is_dataclass(item):
                    _resolve_paths(item, folder)


# --------------------------------------------------------------------------
# Validation: each section's own problems, then the checks across sections
# --------------------------------------------------------------------------

def problems(config, path: str = ""):
    """(dotted field, problem) for every bad value of ``config`` and of every
    config inside it (each config dataclass's own ``problems()``), depth first."""
    for key, problem in config.problems():
        yield _join(path, key), problem
    for f in dc.fields(config):
        value = getattr(config, f.name)
        if dc.is_dataclass(value):
            yield from problems(value, _join(path, f.name))
        elif isinstance(value, list):
            for i, item in enumerate(value):
                if dc.is_dataclass(item):
                    yield from problems(item, f"{_join(path, f.name)}[{i}]")


def _require(cond: bool, filename, field: str, problem: str) -> None:
    if not cond:
        raise ScenarioError(filename, field, problem)


def _check_registered(scenario: Scenario, filename) -> None:
    """Every variant of the scenario is of a registered class of its kind."""
    try:
        require_registered(scenario)
    except VariantError as e:
        field, _, problem = str(e).partition(": ")
        raise ScenarioError(filename, field, problem) from None


def _check_poses(scenario: Scenario, filename) -> None:
    for name in ("start", "target"):
        _require(abs(getattr(scenario, name).rpy_deg[1]) < 80, filename, f"{name}.rpy_deg",
                 "pitch must be within ±80 deg (Z-Y-X Euler angles are singular at ±90)")


def _check_filter_period(scenario: Scenario, filename) -> None:
    """The safety filter acts a whole number of times per controller tick."""
    Ts = scenario.controller.time_step
    period = scenario.controller.safety_filter.period_s(Ts)
    ratio = Ts / period
    _require(abs(ratio - round(ratio)) < 1e-9 and round(ratio) >= 1, filename, "controller.safety_filter",
             f"its period ({period} s) must divide controller.time_step ({Ts} s) into whole periods")


def _check_task_problems(scenario: Scenario, filename) -> None:
    """The variants' checks that need the task (U^r, U^h, the object): the
    safety filter's, and the arm's where it has them."""
    from cotransport.diagrams.settings import transport_task
    sections = (("controller.safety_filter", scenario.controller.safety_filter), ("robot.arm", scenario.robot.arm))
    checks = [(path, getattr(variant, "task_problems", None)) for path, variant in sections]
    if not any(check for _, check in checks):
        return
    task = transport_task(scenario)
    for path, check in checks:
        for field, problem in (check(task) if check else ()):
            raise ScenarioError(filename, f"{path}.{field}", problem)


def _check_clearances(scenario: Scenario, filename) -> None:
    """The object at the start and the target: outside every obstacle, at least
    the planner's margin away (the planner could not reach it), in the workspace."""
    from cotransport.diagrams.settings import half_size, obstacle_set
    from cotransport.systems.model import object_box_penetration
    obstacles, half = obstacle_set(scenario), half_size(scenario)
    margin = scenario.controller.mpc.safety_margin_m
    for name in ("start", "target"):
        S = getattr(scenario, f"{name}_state")
        for i, ob in enumerate(obstacles.all):
            depth = object_box_penetration(S, half, ob)
            _require(depth <= 0, filename, f"{name}.xyz",
                     f"the object at the {name} is inside obstacle '{ob.name}' "
                     f"(obstacles[{i}]) by {1000 * depth:.0f} mm")
            _require(-depth >= margin, filename, f"{name}.xyz",
                     f"the object at the {name} is {-1000 * depth:.0f} mm from obstacle '{ob.name}' "
                     f"(obstacles[{i}]), closer than controller.mpc.safety_margin_m ({1000 * margin:.0f} mm)")
        depth = obstacles.workspace_violation(S, half)
        _require(depth <= 0, filename, f"{name}.xyz",
                 f"the object at the {name} sticks out of the workspace by {1000 * depth:.0f} mm")


def _check_reach(scenario: Scenario, filename) -> None:
    from cotransport.diagrams.settings import ur5e_mount
    from cotransport.systems.arm import check_reachable
    for name in ("start", "target"):
        reason = check_reachable(ur5e_mount(scenario), getattr(scenario, f"{name}_state"))
        _require(reason is None, filename, f"{name}.xyz", f"the UR5e cannot hold the object there: {reason}")


def validate(scenario: Scenario, filename="<scenario>", check_reach: bool = True) -> None:
    """Check a loaded scenario; raises ScenarioError naming the first bad field."""
    _check_registered(scenario, filename)
    for field, problem in problems(scenario):
        raise ScenarioError(filename, field, problem)
    _check_poses(scenario, filename)
    _check_filter_period(scenario, filename)
    _check_clearances(scenario, filename)
    _check_task_problems(scenario, filename)
    if check_reach and scenario.robot.simulate_arm:
        _check_reach(scenario, filename)


# --------------------------------------------------------------------------
# Files and overrides
# --------------------------------------------------------------------------

def load_scenario(filename, check_reach: bool = True, **overrides) -> Scenario:
    """Load and validate a scenario file; ``overrides`` as :func:`apply_overrides`.

    Raises:
        ScenarioError: naming the file, the field and what is wrong.
    """
    path = Path(filename)
    if not path.is_file():
        raise ScenarioError(filename, "<file>", "no such file")
    try:
        raw = yaml_load_file(str(path))
    except Exception as e:  # malformed YAML syntax
        raise ScenarioError(filename, "<file>", f"not valid YAML: {e}") from None
    raw = typed_raw({} if raw is None else raw, Scenario, "", filename)
    try:
        scenario = _load(Scenario, raw, Scenario(), "", filename)
    except ScenarioError:
        raise
    except Exception as e:
        raise ScenarioError(filename, "<file>", str(e)) from None
    _resolve_paths(scenario, path.parent)
    apply_overrides(scenario, overrides)
    try:
        validate(scenario, filename, check_reach=check_reach)
    except ScenarioError as e:
        # A bad value an override set is the override's, not the file's.
        key = next((k for k in overrides if e.field == k or e.field.startswith(k + ".")), None)
        if key is None:
            raise
        raise ScenarioError(f"--set {key} (on {filename})", e.field, e.problem) from None
    return scenario


def _parse_value(dotted: str, value, schema):
    """A --set value given as text, read as YAML (tags allowed)."""
    if not isinstance(value, str) or schema is str:
        return value
    try:
        return yaml_load_data(value, private=True) if value.lstrip().startswith("!") else \
            yaml_load_data(f"value: {value}")["value"]
    except Exception:
        raise ScenarioError("--set", dotted, f"not a YAML value: {value!r}") from None


def _field_at(scenario: Scenario, dotted: str):
    """(the config holding the field, the field's name, its type)."""
    target = scenario
    *parents, leaf = dotted.split(".")
    for i, part in enumerate(parents):
        if not dc.is_dataclass(target) or part not in _fields(type(target)):
            raise ScenarioError("--set", dotted, "unknown field")
        section = _fields(type(target))[part]
        target = getattr(target, part)
        if target is None and dc.is_dataclass(_optional_of(section)):
            where = ".".join(parents[:i + 1])
            raise ScenarioError("--set", dotted, f"{where} is not set (null): set the section first "
                                                 f"(--set {where}={{}}, its defaults), then its fields")
    fields = _fields(type(target)) if dc.is_dataclass(target) else {}
    if leaf not in fields:
        raise ScenarioError("--set", dotted, f"unknown field (known: {', '.join(fields)})")
    return target, leaf, fields[leaf]


def apply_overrides(scenario: Scenario, overrides: dict) -> None:
    """Set dotted fields, e.g. {"controller.policy": "mpc_only"}, in order.

    A value given as text (the command line's ``--set KEY=VALUE``) is read as
    YAML and goes through the same check and the same shorthand names as a
    file's (:func:`typed_raw`); an integer is taken for a float field. A
    variant, or a whole section (``controller.arbiter=paper``), is replaced
    by a fresh config of the values given (a tag, a shorthand or a mapping);
    the fields inside one are reached through it (``human.model.leadership``)."""
    for dotted, value in overrides.items():
        target, leaf, schema = _field_at(scenario, dotted)
        raw = typed_raw(_parse_value(dotted, value, schema), schema, dotted, "--set")
        members = variant_classes(schema)
        if members:
            cls = _tagged_member(raw, members, dotted, "--set")
            value = _load(cls, {k: v for k, v in raw.items() if k != "_tag"})
        elif dc.is_dataclass(schema):
            value = _load(schema, raw)
        elif dc.is_dataclass(_optional_of(schema)):  # a section that may be absent (None)
            value = None if raw is None else _load(_optional_of(schema), raw)
        elif typing.get_origin(schema) in (list, typing.List):
            holder = yaml_load_typed(schema=type(target), data=yaml_dump({leaf: raw}), defaults=target)
            value = getattr(holder, leaf)
        else:
            number = _optional_of(schema) or schema
            value = float(raw) if number is float and raw is not None else raw
        setattr(target, leaf, value)


def save_scenario(scenario: Scenario, filename) -> None:
    """Write a scenario as YAML that load_scenario reads back identically."""
    Path(filename).write_text(yaml_dump(_plain(scenario, Scenario)))


def shipped_scenario(name: str) -> Path:
    """The path of a shipped scenario, e.g. shipped_scenario("default")."""
    return SCENARIO_DIR / (name if name.endswith(".yaml") else f"{name}.yaml")
