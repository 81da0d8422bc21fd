"""Typed scenarios: what a run simulates, loaded from YAML.

A scenario file overrides the defaults of :class:`Scenario` (Drake's
``yaml_load_typed`` convention, as in its ``hardware_sim`` example); the
schema, every field documented where it is declared, is
:mod:`cotransport.diagrams.schema` (its names are offered here too). Units
are SI; angles in files are in degrees where the field name ends in ``_deg``
and in radians elsewhere.

Variants (the human model, the policy, the planner) are config dataclasses
chosen by a YAML tag (``policy: !MpcOnlyConfig {}``), see
:mod:`cotransport.diagrams.variants`. Files of the earlier schema, whose
variants were names (``policy: mpc_only``, ``human: {model: replay,
replay_csv: ...}``), load as the variants they name, with one
:class:`ScenarioDeprecationWarning` line per key.

Frames: W is the world (z up), O the object's body frame at its centre of mass,
with its axes along the box's edges. The robot holds the object at the point
``robot.grasp_offset_O`` of O, the human at ``human.grasp_offset_O``.

Loading validates everything and raises :class:`ScenarioError`, whose message
names the file, the field and what is wrong.
"""

import dataclasses as dc
import math
import os
import typing
import warnings
from pathlib import Path

import numpy as np
from pydrake.common.yaml import yaml_dump, yaml_load_data, yaml_load_file, yaml_load_typed

from cotransport.diagrams.schema import (HUMAN_MODEL_NAMES, KNOWERS, PLANNER_NAMES, POLICY_NAMES,
                                         SAFETY_FILTER_NAMES,
                                         SCENARIO_DIR, ControllerConfig, HumanConfig, ObjectConfig,
                                         ObstacleConfig, PoseConfig, RobotConfig, Scenario,
                                         ScenarioDeprecationWarning, ScenarioError, SensorConfig, SensorFaultConfig,
                                         SimulationConfig, WorkspaceConfig)
from cotransport.diagrams.variants import (ARMS, HUMAN_MODELS, PLANNERS, POLICIES, SAFETY_FILTERS, from_shorthand,
                                           shorthands, union_members)
from cotransport.systems.humans import ReplayHumanConfig
from cotransport.systems.safety import BrakingBarrierConfig

__all__ = ["HUMAN_MODEL_NAMES", "KNOWERS", "PLANNER_NAMES", "POLICY_NAMES", "SAFETY_FILTER_NAMES", "SCENARIO_DIR", "ControllerConfig",
           "HumanConfig", "ObjectConfig", "ObstacleConfig", "PoseConfig", "RobotConfig", "Scenario",
           "ScenarioDeprecationWarning", "ScenarioError", "SensorConfig", "SensorFaultConfig", "SimulationConfig", "WorkspaceConfig",
           "apply_overrides", "load_scenario", "save_scenario", "shipped_scenario", "validate"]

def _type_name(t) -> str:
    return getattr(t, "__name__", str(t))


def _fields(schema) -> dict:
    """The YAML fields of a config dataclass and their types (not its ClassVars)."""
    hints = typing.get_type_hints(schema)
    return {f.name: hints[f.name] for f in dc.fields(schema)}


def _tagged_member(raw, members: tuple, path: str, filename):
    """The Union member a raw mapping's YAML tag names (the first, untagged)."""
    tag = raw.get("_tag") if isinstance(raw, dict) else None
    if tag is None:
        return members[0]
    for cls in members:
        if "!" + cls.__name__ == tag:
            return cls
    known = ", ".join("!" + c.__name__ for c in members)
    raise ScenarioError(filename, path, f"unknown tag {tag} (known: {known})")


def _check_schema(raw, schema, path: str, filename) -> None:
    """Walk the raw YAML against the dataclass schema, naming the bad field."""
    origin = typing.get_origin(schema)
    members = union_members(schema)
    if members:
        if not isinstance(raw, dict):
            names = ", ".join("!" + c.__name__ for c in members)
            raise ScenarioError(filename, path, f"expected one of {names}, got {raw!r}")
        cls = _tagged_member(raw, members, path, filename)
        _check_schema({k: v for k, v in raw.items() if k != "_tag"}, cls, path, filename)
    elif dc.is_dataclass(schema):
        if not isinstance(raw, dict):
            raise ScenarioError(filename, path or "<top>",
                                f"expected a mapping of {_type_name(schema)} fields, got {raw!r}")
        fields = _fields(schema)
        for key, value in raw.items():
            sub = f"{path}.{key}" if path else str(key)
            if key == "_tag":
                raise ScenarioError(filename, path or "<top>", f"a tag ({value}) is not allowed here")
            if key not in fields:
                known = ", ".join(fields)
                raise ScenarioError(filename, sub, f"unknown field (known: {known})")
            _check_schema(value, fields[key], sub, filename)
    elif origin in (list, typing.List):
        if not isinstance(raw, list):
            raise ScenarioError(filename, path, f"expected a list, got {raw!r}")
        (item,) = typing.get_args(schema)
        for i, value in enumerate(raw):
            _check_schema(value, item, f"{path}[{i}]", filename)
    elif schema is float:
        if isinstance(raw, bool) or not isinstance(raw, (int, float)):
            raise ScenarioError(filename, path, f"expected a number, got {raw!r}")
        if not math.isfinite(raw):
            raise ScenarioError(filename, path, f"must be finite, got {raw!r}")
    elif schema is int:
        if isinstance(raw, bool) or not isinstance(raw, int):
            raise ScenarioError(filename, path, f"expected an integer, got {raw!r}")
    elif schema is bool:
        if not isinstance(raw, bool):
            raise ScenarioError(filename, path, f"expected true or false, got {raw!r}")
    elif schema is str:
        if not isinstance(raw, str):
            raise ScenarioError(filename, path, f"expected a string, got {raw!r}")


# --------------------------------------------------------------------------
# The earlier schema: string-valued variants and a flat human
# --------------------------------------------------------------------------

def _deprecated(filename, field: str, message: str) -> None:
    warnings.warn(f"{filename}: field '{field}': {message}", ScenarioDeprecationWarning, stacklevel=4)


def _tagged(kinds: tuple, name, filename, field: str) -> dict:
    """A shorthand name as the raw tagged mapping it stands for."""
    table = shorthands(kinds)
    if name not in table:
        raise ScenarioError(filename, field, f"must be one of {', '.join(table)}, got {name!r}")
    cls, fields = table[name]
    return {"_tag": "!" + cls.__name__, **fields}


def _translate_legacy(raw: dict, filename) -> dict:
    """Map the keys of the earlier schema onto the variants (see module doc),
    with one deprecation warning per key."""
    controller = raw.get("controller")
    if isinstance(controller, dict):
        for key, kinds in (("policy", POLICIES), ("planner", PLANNERS)):
            if isinstance(controller.get(key), str):
                name = controller[key]
                controller[key] = _tagged(kinds, name, filename, f"controller.{key}")
                _deprecated(filename, f"controller.{key}",
                            f"a name is the earlier schema; read as {controller[key]['_tag']} "
                            f"(write `{key}: {controller[key]['_tag']} {{}}`)")
        if isinstance(controller.get("safety_filter"), str):  # a shorthand, not the earlier schema
            controller["safety_filter"] = _tagged(SAFETY_FILTERS, controller["safety_filter"], filename,
                                                  "controller.safety_filter")
    robot = raw.get("robot")
    if isinstance(robot, dict) and isinstance(robot.get("arm"), str):  # a shorthand
        robot["arm"] = _tagged(ARMS, robot["arm"], filename, "robot.arm")
    human = raw.get("human")
    if isinstance(human, dict):
        common = set(_fields(HumanConfig)) - {"model"}
        flat = {k: v for k, v in human.items() if k not in common and k != "model"}
        model = human.get("model")
        if isinstance(model, str) or flat:
            if isinstance(model, dict):
                tagged = dict(model)
            else:
                tagged = _tagged(HUMAN_MODELS, model or "blended", filename, "human.model")
            moved = ", ".join(sorted(flat)) or "model"
            if "replay_csv" in flat:
                flat["csv"] = flat.pop("replay_csv")
            member = _tagged_member(tagged, HUMAN_MODELS, "human.model", filename)
            tagged.update({k: v for k, v in flat.items() if k in _fields(member)})
            leftover = [k for k in flat if k not in _fields(member)]
            if leftover:
                known = ", ".join(sorted(common | {"model"} | set(_fields(member))))
                raise ScenarioError(filename, f"human.{leftover[0]}", f"unknown field (known: {known})")
            raw["human"] = {**{k: v for k, v in human.items() if k in common}, "model": tagged}
            _deprecated(filename, "human.model",
                        f"the flat human schema is the earlier one; read as human.model: {tagged['_tag']} "
                        f"with {moved} inside it")
    return raw


def _validate_variant(variant, filename, field: str) -> None:
    for key, problem in getattr(variant, "problems", lambda: ())():
        raise ScenarioError(filename, f"{field}.{key}", problem)


def _require(cond: bool, filename, field: str, problem: str) -> None:
    if not cond:
        raise ScenarioError(filename, field, problem)


def _vector(values, n: int, filename, field: str) -> np.ndarray:
    _require(len(values) == n, filename, field,
             f"expected {n} numbers, got {len(values)}")
    return np.asarray(values, dtype=float)


def validate(scenario: Scenario, filename="<scenario>", check_reach: bool = True) -> None:
    """Check a loaded scenario; raises ScenarioError naming the bad field."""
    from cotransport.diagrams.settings import half_size, obstacle_set, ur5e_mount
    from cotransport.systems.obstacles import object_box_penetration
    f = filename
    o = scenario.object
    _vector(o.size, 3, f, "object.size")
    _require(all(s > 0 for s in o.size), f, "object.size", f"every side must be > 0, got {o.size}")
    _require(o.mass > 0, f, "object.mass", f"must be > 0 kg, got {o.mass}")
    if o.inertia:
        J = _vector(o.inertia, 3, f, "object.inertia")
        _require(bool(np.all(J > 0)), f, "object.inertia", f"every moment must be > 0, got {o.inertia}")
        _require(J[0] + J[1] >= J[2] and J[1] + J[2] >= J[0] and J[0] + J[2] >= J[1],
                 f, "object.inertia", "violates the triangle inequality of principal moments")
    for name in ("start", "target"):
        pose = getattr(scenario, name)
        _vector(pose.xyz, 3, f, f"{name}.xyz")
        rpy = _vector(pose.rpy_deg, 3, f, f"{name}.rpy_deg")
        _require(abs(rpy[1]) < 80, f, f"{name}.rpy_deg",
                 "pitch must be within ±80 deg (Z-Y-X Euler angles are singular at ±90)")
    r = scenario.robot
    _vector(r.base.xyz, 3, f, "robot.base.xyz")
    _vector(r.base.rpy_deg, 3, f, "robot.base.rpy_deg")
    _vector(r.grasp_offset_O, 3, f, "robot.grasp_offset_O")
    _vector(r.grasp_rpy_deg, 3, f, "robot.grasp_rpy_deg")
    _require(r.force_limit_N > 0, f, "robot.force_limit_N", f"must be > 0, got {r.force_limit_N}")
    _require(r.torque_limit_Nm > 0, f, "robot.torque_limit_Nm", f"must be > 0, got {r.torque_limit_Nm}")
    h = scenario.human
    _vector(h.grasp_offset_O, 3, f, "human.grasp_offset_O")
    if h.goal_xyz:
        _vector(h.goal_xyz, 3, f, "human.goal_xyz")
    for key in ("force_limit_N", "torque_limit_Nm"):
        _require(getattr(h, key) > 0, f, f"human.{key}", f"must be > 0, got {getattr(h, key)}")
    _validate_variant(h.model, f, "human.model")
    s = scenario.sensor
    for key in ("force_noise_N", "torque_noise_Nm"):
        _require(getattr(s, key) >= 0, f, f"sensor.{key}", f"must be >= 0, got {getattr(s, key)}")
    _vector(s.force_bias_N, 3, f, "sensor.force_bias_N")
    _vector(s.torque_bias_Nm, 3, f, "sensor.torque_bias_Nm")
    _require(0 <= s.dropout_probability < 1, f, "sensor.dropout_probability",
             f"must be in [0, 1), got {s.dropout_probability}")
    from cotransport.systems.force_sensor import FAULT_KINDS
    for i, fault in enumerate(s.faults):
        field = f"sensor.faults[{i}]"
        _require(fault.kind in FAULT_KINDS, f, f"{field}.kind", f"must be one of {FAULT_KINDS}, got {fault.kind!r}")
        _require(fault.start_s >= 0, f, f"{field}.start_s", f"must be >= 0, got {fault.start_s}")
        _require(fault.duration_s >= 0, f, f"{field}.duration_s", f"must be >= 0, got {fault.duration_s}")
        _vector(fault.bias, 6, f, f"{field}.bias")
    w = scenario.workspace
    lo, hi = _vector(w.lower, 3, f, "workspace.lower"), _vector(w.upper, 3, f, "workspace.upper")
    _require(bool(np.all(hi > lo)), f, "workspace.upper", "must exceed workspace.lower on every axis")
    c = scenario.controller
    _validate_variant(c.policy, f, "controller.policy")
    _validate_variant(c.planner, f, "controller.planner")
    _validate_variant(c.safety_filter, f, "controller.safety_filter")
    _validate_variant(scenario.robot.arm, f, "robot.arm")
    _require(c.terminal_cost in ("lqr", "none"), f, "controller.terminal_cost",
             f"must be 'lqr' or 'none', got {c.terminal_cost!r}")
    _require(c.time_step > 0, f, "controller.time_step", f"must be > 0, got {c.time_step}")
    filter_step = getattr(c.safety_filter, "time_step_s", None)
    if filter_step is not None:
        ratio = c.time_step / filter_step
        _require(abs(ratio - round(ratio)) < 1e-9 and round(ratio) >= 1, f, "controller.safety_filter.time_step_s",
                 f"must divide controller.time_step ({c.time_step} s) into whole periods, got {filter_step}")
    _require(c.horizon >= 1, f, "controller.horizon", f"must be >= 1, got {c.horizon}")
    _require(0 < c.p < 1, f, "controller.p", f"must be in (0, 1) (Assumption 1), got {c.p}")
    for key in ("d_thr", "v_thr", "K1", "K2", "K3", "nu_thr", "delta_thr",
                "solve_time_budget_s", "Q_s_position_unit_m", "Q_s_angle_unit_deg",
                "speed_limit_m_per_s", "angular_speed_limit_rad_per_s",
                "force_rate_limit_N_per_s", "torque_rate_limit_Nm_per_s", "max_tilt_rad"):
        _require(getattr(c, key) > 0, f, f"controller.{key}", f"must be > 0, got {getattr(c, key)}")
    for key in ("safety_margin_m", "io_weight", "inferred_offset_m"):
        _require(getattr(c, key) >= 0, f, f"controller.{key}", f"must be >= 0, got {getattr(c, key)}")
    _require(c.inferred_points >= 0, f, "controller.inferred_points", "must be >= 0")
    Qs, Qi = _vector(c.Q_s, 6, f, "controller.Q_s"), _vector(c.Q_i, 6, f, "controller.Q_i")
    _require(bool(np.all(Qs >= 0)), f, "controller.Q_s", "must be >= 0 (Q_s is positive semidefinite)")
    _require(bool(np.all(Qi > 0)), f, "controller.Q_i", "must be > 0 (Q_i is positive definite)")
    sim = scenario.simulation
    _require(sim.duration_s > 0, f, "simulation.duration_s", f"must be > 0, got {sim.duration_s}")
    _require(sim.stall_timeout_s >= 0, f, "simulation.stall_timeout_s", f"must be >= 0, got {sim.stall_timeout_s}")
    _require(sim.target_tolerance_m > 0, f, "simulation.target_tolerance_m", "must be > 0")
    _require(sim.target_speed_tolerance_m_per_s > 0, f, "simulation.target_speed_tolerance_m_per_s", "must be > 0")
    _vector(sim.gravity, 3, f, "simulation.gravity")
    _require(sim.integration_substeps >= 1, f, "simulation.integration_substeps", "must be >= 1")
    _require(sim.seed >= 0, f, "simulation.seed", f"must be >= 0, got {sim.seed}")

    for i, ob in enumerate(scenario.obstacles):
        field = f"obstacles[{i}]"
        _require(ob.kind in ("box", "wall"), f, f"{field}.kind", f"must be 'box' or 'wall', got {ob.kind!r}")
        _require(ob.known_by in KNOWERS, f, f"{field}.known_by",
                 f"must be one of {KNOWERS}, got {ob.known_by!r}")
        if ob.kind == "box":
            _vector(ob.center, 3, f, f"{field}.center")
            size = _vector(ob.size, 3, f, f"{field}.size")
            _require(bool(np.all(size > 0)), f, f"{field}.size",
                     f"a box needs every side > 0, got {ob.size}")
        else:
            _vector(ob.point, 3, f, f"{field}.point")
            n = _vector(ob.normal, 3, f, f"{field}.normal")
            _require(np.linalg.norm(n) > 1e-9, f, f"{field}.normal", "must be a nonzero vector")
    obstacles = obstacle_set(scenario)
    half = half_size(scenario)
    for name in ("start", "target"):
        S = getattr(scenario, f"{name}_state")
        for i, ob in enumerate(obstacles.all):
            depth = object_box_penetration(S, half, ob)
            _require(depth <= 0, f, f"{name}.xyz",
                     f"the object at the {name} is inside obstacle '{ob.name}' "
                     f"(obstacles[{i}]) by {1000 * depth:.0f} mm")
            # The planner keeps this clearance; a goal closer than it cannot be reached.
            _require(-depth >= c.safety_margin_m, f, f"{name}.xyz",
                     f"the object at the {name} is {-1000 * depth:.0f} mm from obstacle '{ob.name}' "
                     f"(obstacles[{i}]), closer than controller.safety_margin_m "
                     f"({1000 * c.safety_margin_m:.0f} mm)")
        depth = obstacles.workspace_violation(S, half)
        _require(depth <= 0, f, f"{name}.xyz",
                 f"the object at the {name} sticks out of the workspace by {1000 * depth:.0f} mm")
    if isinstance(c.safety_filter, BrakingBarrierConfig):
        from cotransport.diagrams.settings import barrier_settings
        from cotransport.systems.safety import filter_settings, settings_problems
        for key, problem in settings_problems(filter_settings(barrier_settings(scenario))):
            raise ScenarioError(f, f"controller.safety_filter.{key}", problem)
    if check_reach and r.simulate_arm:
        from cotransport.systems.ur5e import check_reachable
        for name in ("start", "target"):
            reason = check_reachable(ur5e_mount(scenario), getattr(scenario, f"{name}_state"))
            _require(reason is None, f, f"{name}.xyz", f"the UR5e cannot hold the object there: {reason}")


def load_scenario(filename, check_reach: bool = True, **overrides) -> Scenario:
    """Load and validate a scenario file; ``overrides`` as :func:`apply_overrides`.

    Keys of the earlier, string-valued schema (``controller.policy:
    mpc_only``, a flat ``human`` with ``model: blended``) are read as the
    variants they name, with a :class:`ScenarioDeprecationWarning`.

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
    if raw is None:
        raw = {}
    if not isinstance(raw, dict):
        raise ScenarioError(filename, "<top>", f"expected a mapping of Scenario fields, got {raw!r}")
    raw = _translate_legacy(raw, filename)
    _check_schema(raw, Scenario, "", filename)
    try:
        scenario = yaml_load_typed(schema=Scenario, data=yaml_dump(raw), defaults=Scenario())
    except Exception as e:
        raise ScenarioError(filename, "<file>", str(e)) from None
    model = scenario.human.model
    if isinstance(model, ReplayHumanConfig) and model.csv and not os.path.isabs(model.csv):
        model.csv = str((path.parent / model.csv).resolve())
    apply_overrides(scenario, overrides)
    validate(scenario, filename, check_reach=check_reach)
    return scenario


_VARIANT_KINDS = {"controller.policy": POLICIES, "controller.planner": PLANNERS,
                  "controller.safety_filter": SAFETY_FILTERS, "human.model": HUMAN_MODELS, "robot.arm": ARMS}


def _parse_value(dotted: str, value, schema):
    """A --set value given as text, read as YAML (tags allowed for variants)."""
    if not isinstance(value, str) or schema is str:
        return value
    try:
        return yaml_load_data(value, private=True) if value.lstrip().startswith("!") else \
            yaml_load_data(f"value: {value}")["value"]
    except Exception:
        raise ScenarioError("--set", dotted, f"not a YAML value: {value!r}") from None


def _variant_value(dotted: str, value, kinds: tuple):
    """A variant from a shorthand name or a tagged mapping."""
    if isinstance(value, str):
        table = shorthands(kinds)
        if value not in table:
            raise ScenarioError("--set", dotted, f"must be one of {', '.join(table)}, got {value!r}")
        return from_shorthand(kinds, value)
    if dc.is_dataclass(value):
        return value
    _check_schema(value, typing.Union[kinds], dotted, "--set")
    cls = _tagged_member(value, kinds, dotted, "--set")
    body = {k: v for k, v in value.items() if k != "_tag"}
    return yaml_load_typed(schema=cls, data=yaml_dump(body) if body else "{}")


def apply_overrides(scenario: Scenario, overrides: dict) -> None:
    """Set dotted fields, e.g. {"controller.policy": "mpc_only"}.

    A value given as text (from the command line's ``--set KEY=VALUE``) is
    read as YAML; every value goes through the same schema check as a file's
    (an integer is taken for a float field). A variant field takes a
    shorthand name or a tagged mapping (``'!TrustSafeStopConfig {inferred_zone:
    true}'``); the fields inside a variant are reached through it
    (``human.model.leadership``) or, as in the earlier schema, directly
    (``human.leadership``, ``human.replay_csv``)."""
    for dotted, value in overrides.items():
        if dotted in _VARIANT_KINDS:
            *parents, leaf = dotted.split(".")
            setattr(getattr(scenario, parents[0]), leaf,
                    _variant_value(dotted, _parse_value(dotted, value, None), _VARIANT_KINDS[dotted]))
            continue
        target = scenario
        *parents, leaf = dotted.split(".")
        for p in parents:
            if not dc.is_dataclass(target) or not hasattr(target, p):
                raise ScenarioError("--set", dotted, "unknown field")
            target = getattr(target, p)
        fields = _fields(type(target)) if dc.is_dataclass(target) else {}
        if isinstance(target, HumanConfig) and leaf not in fields:
            # The earlier schema's flat human: its model's fields under human.
            leaf = "csv" if leaf == "replay_csv" else leaf
            target = target.model
            fields = _fields(type(target))
        if leaf not in fields or dc.is_dataclass(fields[leaf]) or union_members(fields[leaf]):
            raise ScenarioError("--set", dotted, "unknown field")
        value = _parse_value(dotted, value, fields[leaf])
        _check_schema(value, fields[leaf], dotted, "--set")
        setattr(target, leaf, float(value) if fields[leaf] is float else value)


def save_scenario(scenario: Scenario, filename) -> None:
    """Write a scenario as YAML that load_scenario reads back identically."""
    from pydrake.common.yaml import yaml_dump_typed
    Path(filename).write_text(yaml_dump_typed(scenario))


def shipped_scenario(name: str) -> Path:
    """The path of a shipped scenario, e.g. shipped_scenario("default")."""
    return SCENARIO_DIR / (name if name.endswith(".yaml") else f"{name}.yaml")
