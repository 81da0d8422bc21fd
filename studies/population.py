"""Human populations: each trial's human drawn from stated distributions.

A population file (``populations/*.yaml``) gives, per scenario field of the
human (nested form, ``human.model.max_push_N``), a distribution, the range
its source gives (draws are truncated to it) and where its numbers come from
(``source:``) or why they are a modelling choice (``choice:``)::

    name: default
    description: what these people are
    parameters:
      human.model.reaction_delay_s:
        distribution: uniform          # uniform, normal, lognormal, beta, constant, choice
        low: 0.15
        high: 0.30
        range: [0.07, 0.32]
        source: "Crago, Houk & Hasan 1976: triggered reactions 70-320 ms"
        fit: {low: [0.10, 0.20]}       # optional: what cotransport calibrate may vary, within these bounds

Distributions and their numbers: ``uniform {low, high}``, ``normal {mean,
sd}``, ``lognormal {median, sigma}`` (sigma of the log), ``beta {a, b}`` (on
the range), ``constant {value}``, ``choice {values, weights}``. A draw is
the inverse distribution function of the truncated distribution at a uniform
number drawn from ``numpy.random.default_rng([seed, crc32(field)])``: the
same seed gives the same person, each field its own stream (adding a field
changes no other), and a small change of a hyper-parameter moves each drawn
value a little (common random numbers for the calibration).

A study draws trial i's human with the trial's own ``simulation.seed``, so
``cotransport run --scenario trial_i.yaml`` (the human is written into it) and
``cotransport run --population FILE --seed S`` give the same people.
"""

from __future__ import annotations

import copy
import dataclasses as dc
import hashlib
import json
import math
import zlib
from pathlib import Path

import numpy as np
import yaml
from pydrake.common.yaml import yaml_load_file

from cotransport.diagrams.scenario import Scenario, ScenarioError, apply_overrides, validate

POPULATION_DIR = Path(__file__).resolve().parent.parent / "populations"
if not POPULATION_DIR.is_dir():  # installed (non-editable) layout
    import cotransport.populations as _shipped
    POPULATION_DIR = Path(_shipped.__file__).resolve().parent

KINDS = {"uniform": ("low", "high"), "normal": ("mean", "sd"), "lognormal": ("median", "sigma"),
         "beta": ("a", "b"), "constant": ("value",), "choice": ("values", "weights")}
_CONTINUOUS = ("uniform", "normal", "lognormal", "beta")
_KEYS = {"distribution", "range", "source", "choice", "fit"}


class PopulationError(ValueError):
    """A population file is malformed; the message names the file, the parameter and the problem."""

    def __init__(self, filename, parameter: str, problem: str):
        self.filename, self.parameter, self.problem = str(filename), parameter, problem
        where = f"parameter '{parameter}'" if parameter else "<top>"
        super().__init__(f"{filename}: {where}: {problem}")


@dc.dataclass(frozen=True)
class Parameter:
    """One field's distribution (see the module doc)."""

    field: str
    kind: str
    args: dict
    range: tuple | None = None  # (low, high) the source gives; draws are truncated to it
    source: str = ""  # a reference for the numbers, or
    choice: str = ""  # why they are a modelling choice
    fit: dict = dc.field(default_factory=dict)  # hyper-parameter -> (low, high) for cotransport calibrate

    def _frozen(self):
        # Imported here, not at the top: scipy.stats costs about a second, and
        # the worker processes that import this module (a trial's drawn fields) draw no one.
        import scipy.stats as st
        a = self.args
        if self.kind == "uniform":
            return st.uniform(loc=a["low"], scale=a["high"] - a["low"])
        if self.kind == "normal":
            return st.norm(loc=a["mean"], scale=a["sd"])
        if self.kind == "lognormal":
            return st.lognorm(s=a["sigma"], scale=a["median"])
        return st.beta(a["a"], a["b"], loc=self.range[0], scale=self.range[1] - self.range[0])

    def mass_in_range(self) -> float:
        """The share of the untruncated distribution inside the range."""
        if self.kind not in _CONTINUOUS or self.range is None:
            return 1.0
        d = self._frozen()
        return float(d.cdf(self.range[1]) - d.cdf(self.range[0]))

    def quantile(self, u: float):
        """The value at the uniform number u in [0, 1) of the truncated distribution."""
        if self.kind == "constant":
            return self.args["value"]
        if self.kind == "choice":
            weights = np.asarray(self.args["weights"], float)
            k = int(np.searchsorted(np.cumsum(weights) / weights.sum(), u, side="right"))
            return self.args["values"][min(k, len(weights) - 1)]
        d = self._frozen()
        low, high = self.range if self.range is not None else (-math.inf, math.inf)
        lo, hi = d.cdf(low), d.cdf(high)
        value = float(d.ppf(lo + u * (hi - lo)))
        return float(np.clip(value, low, high))

    def with_args(self, **args) -> "Parameter":
        return dc.replace(self, args={**self.args, **args})

    def as_yaml(self) -> dict:
        out = {"distribution": self.kind, **self.args}
        if self.range is not None:
            out["range"] = list(self.range)
        out["source" if self.source else "choice"] = self.source or self.choice
        if self.fit:
            out["fit"] = {k: list(v) for k, v in self.fit.items()}
        return out


@dc.dataclass
class Population:
    name: str
    description: str
    parameters: list  # Parameter, in file order
    calibration: dict = dc.field(default_factory=dict)  # written by cotransport calibrate
    path: Path | None = None
    model: str | None = None  # the human model its parameters are of (human.model's value), set first

    @property
    def fields(self) -> list:
        return [p.field for p in self.parameters]

    def parameter(self, field: str) -> Parameter:
        for p in self.parameters:
            if p.field == field:
                return p
        raise KeyError(field)

    def replaced(self, field: str, **args) -> "Population":
        """A copy with hyper-parameters of one field replaced (e.g. median=50)."""
        out = copy.deepcopy(self)
        out.parameters = [p.with_args(**args) if p.field == field else p for p in out.parameters]
        return out

    def digest(self) -> str:
        """A short hash of what the draws depend on (the parameters, not the metadata)."""
        rows = sorted([[p.field, p.kind, p.args, p.range] for p in self.parameters])
        text = json.dumps(rows if self.model is None else [self.model, rows], sort_keys=True, default=str)
        return hashlib.sha256(text.encode()).hexdigest()[:12]


# --------------------------------------------------------------------------
# Loading, checking, saving
# --------------------------------------------------------------------------

def population_path(name_or_path) -> Path:
    """A population file from its path or the name of a shipped one (``default``)."""
    path = Path(name_or_path)
    if path.suffix in (".yaml", ".yml") or path.exists():
        return path
    return POPULATION_DIR / f"{name_or_path}.yaml"


def _number(filename, field, key, value) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value):
        raise PopulationError(filename, field, f"{key} must be a finite number, got {value!r}")
    return float(value)


def _parameter(filename, field: str, raw) -> Parameter:
    if not isinstance(raw, dict):
        raise PopulationError(filename, field, f"expected a mapping with a distribution, got {raw!r}")
    kind = raw.get("distribution")
    if kind not in KINDS:
        raise PopulationError(filename, field, f"unknown distribution {kind!r} (known: {', '.join(KINDS)})")
    unknown = set(raw) - _KEYS - set(KINDS[kind])
    if unknown:
        raise PopulationError(filename, field, f"unknown key {sorted(unknown)[0]!r} for a {kind} distribution "
                                               f"(its keys: {', '.join(KINDS[kind])}, range, source or choice, fit)")
    for key in KINDS[kind]:
        if key not in raw:
            raise PopulationError(filename, field, f"a {kind} distribution needs {key}")
    source, choice = raw.get("source"), raw.get("choice")
    if not ((isinstance(source, str) and source.strip()) or (isinstance(choice, str) and choice.strip())):
        raise PopulationError(filename, field, "missing source: give source: (where the numbers come from) or, "
                                               "for a modelling choice, choice: (why)")
    args = {}
    if kind == "choice":
        values, weights = raw["values"], raw["weights"]
        if not isinstance(values, list) or not isinstance(weights, list) or len(values) != len(weights) or not values:
            raise PopulationError(filename, field, "values and weights must be lists of the same, nonzero length")
        w = [_number(filename, field, "weights", v) for v in weights]
        if min(w) < 0 or sum(w) <= 0:
            raise PopulationError(filename, field, f"weights must be >= 0 with a positive sum, got {weights}")
        args = {"values": values, "weights": w}
    elif kind == "constant":
        args = {"value": raw["value"]}
    else:
        args = {k: _number(filename, field, k, raw[k]) for k in KINDS[kind]}
    rng = raw.get("range")
    if rng is not None:
        if not isinstance(rng, list) or len(rng) != 2:
            raise PopulationError(filename, field, f"range must be [low, high], got {rng!r}")
        rng = (_number(filename, field, "range", rng[0]), _number(filename, field, "range", rng[1]))
        if not rng[0] < rng[1]:
            raise PopulationError(filename, field, f"range must have low < high, got {list(rng)}")
    parameter = Parameter(field=field, kind=kind, args=args, range=rng, source=(source or "").strip(),
                          choice=(choice or "").strip() if not source else "",
                          fit=_fit(filename, field, raw.get("fit"), kind))
    _check_distribution(filename, parameter)
    return parameter


def _fit(filename, field, raw, kind) -> dict:
    if raw is None:
        return {}
    if not isinstance(raw, dict) or not raw:
        raise PopulationError(filename, field, f"fit must map hyper-parameters to [low, high], got {raw!r}")
    out = {}
    for key, bounds in raw.items():
        if key not in KINDS[kind] or kind in ("constant", "choice"):
            raise PopulationError(filename, field, f"fit: {key!r} is not a number of a {kind} distribution")
        if not isinstance(bounds, list) or len(bounds) != 2:
            raise PopulationError(filename, field, f"fit.{key} must be [low, high], got {bounds!r}")
        low, high = (_number(filename, field, f"fit.{key}", v) for v in bounds)
        if not low < high:
            raise PopulationError(filename, field, f"fit.{key} must have low < high, got {bounds}")
        out[key] = (low, high)
    return out


def _check_distribution(filename, p: Parameter) -> None:
    a = p.args
    for key in ("sd", "sigma", "a", "b"):
        if key in a and not a[key] > 0:
            raise PopulationError(filename, p.field, f"{key} must be > 0, got {a[key]}")
    if p.kind == "lognormal" and not a["median"] > 0:
        raise PopulationError(filename, p.field, f"median must be > 0, got {a['median']}")
    if p.kind == "uniform":
        if not a["low"] < a["high"]:
            raise PopulationError(filename, p.field, f"low must be < high, got {a['low']}, {a['high']}")
        if p.range is not None and (a["low"] < p.range[0] or a["high"] > p.range[1]):
            raise PopulationError(filename, p.field, f"[low, high] = [{a['low']}, {a['high']}] leaves the "
                                                     f"source's range {list(p.range)}")
    if p.kind == "beta" and p.range is None:
        raise PopulationError(filename, p.field, "a beta distribution needs a range (it lives on it)")
    if p.kind in _CONTINUOUS and p.mass_in_range() < 1e-6:
        raise PopulationError(filename, p.field, f"the distribution has no mass in its range {list(p.range)}")


def _check_values(filename, p: Parameter, model: str | None = None) -> None:
    """Every value a draw can take must be a valid value of the field (of ``model``'s, if given)."""
    if p.kind == "choice":
        values = p.args["values"]
    elif p.kind == "constant":
        values = [p.args["value"]]
    else:
        values = list(p.range) if p.range is not None else [p.quantile(0.0), p.quantile(0.5)]
    for value in values:
        scenario = Scenario()
        try:
            apply_overrides(scenario, {**({} if model is None else {"human.model": model}), p.field: value})
            validate(scenario, check_reach=False)
        except ScenarioError as e:
            what = "range bound" if p.kind in _CONTINUOUS and p.range is not None else "value"
            raise PopulationError(filename, p.field, f"{what} {value!r} is not a valid value of the field: "
                                                     f"{e.problem}") from None


def check_parameter(filename, p: Parameter) -> None:
    """PopulationError if a parameter's distribution is malformed or can
    draw a value its field does not take."""
    _check_distribution(filename, p)
    _check_values(filename, p)


def load_population(filename) -> Population:
    """Load and check a population file; PopulationError names the file, the parameter and the problem."""
    path = population_path(filename)
    if not path.is_file():
        raise PopulationError(filename, "", "no such file")
    try:
        raw = yaml_load_file(str(path))
    except Exception as e:
        raise PopulationError(filename, "", f"not valid YAML: {e}") from None
    if not isinstance(raw, dict):
        raise PopulationError(filename, "", f"expected a mapping with name and parameters, got {raw!r}")
    unknown = set(raw) - {"name", "description", "model", "parameters", "calibration"}
    if unknown:
        raise PopulationError(filename, "", f"unknown key {sorted(unknown)[0]!r} "
                                            f"(known: name, description, model, parameters, calibration)")
    model = raw.get("model")
    if model is not None and not isinstance(model, str):
        raise PopulationError(filename, "", f"model: must be a human model's name (e.g. impedance; its fields "
                                            f"go under parameters:), got {model!r}")
    if model is not None:
        try:
            apply_overrides(Scenario(), {"human.model": str(model)})
        except ScenarioError as e:
            raise PopulationError(filename, "", f"model: {e.problem}") from None
    parameters = raw.get("parameters")
    if not isinstance(parameters, dict) or not parameters:
        raise PopulationError(filename, "", "parameters must map scenario fields to distributions")
    population = Population(name=str(raw.get("name", path.stem)), description=str(raw.get("description", "")),
                            parameters=[_parameter(filename, str(f), v) for f, v in parameters.items()],
                            calibration=raw.get("calibration") or {}, path=path,
                            model=None if model is None else str(model))
    for p in population.parameters:
        _check_values(filename, p, population.model)
    return population


def save_population(population: Population, filename) -> None:
    """Write a population file that load_population reads back (in the
    population's order)."""
    data = {"name": population.name, "description": population.description,
            **({} if population.model is None else {"model": population.model}),
            "parameters": {p.field: p.as_yaml() for p in population.parameters}}
    if population.calibration:
        data["calibration"] = population.calibration
    header = ("# Written by cotransport calibrate (studies/calibrate.py): the population it started from, with\n"
              "# the fitted hyper-parameters; calibration: says to what, on which seeds, and what it reached.\n"
              if population.calibration else "")
    Path(filename).write_text(header + yaml.safe_dump(json.loads(json.dumps(data, default=float)), sort_keys=False,
                                                      allow_unicode=True, width=100, default_flow_style=None))


# --------------------------------------------------------------------------
# Drawing people
# --------------------------------------------------------------------------

def draw_human(population: Population, seed: int) -> dict:
    """One person: scenario field -> value (see the module doc); the
    population's human model first, where it names one."""
    human = {} if population.model is None else {"human.model": population.model}
    for p in population.parameters:
        u = float(np.random.default_rng([int(seed), zlib.crc32(p.field.encode())]).random())
        value = p.quantile(u)
        human[p.field] = value.item() if isinstance(value, np.generic) else value
    return human


def _model_kind(model) -> type:
    scenario = Scenario()
    apply_overrides(scenario, {"human.model": model})
    return type(scenario.human.model)


def apply_human(scenario, human: dict) -> None:
    """Set the drawn fields on a scenario (through the same checks as ``--set``).
    The population's model (``human.model``) replaces the scenario's only if
    that is of another kind: a scenario already of the model's kind keeps the
    fields the population does not draw (``human.model.hand_period_s``, say)."""
    human = dict(human)
    if "human.model" in human and isinstance(scenario.human.model, _model_kind(human["human.model"])):
        del human["human.model"]
    apply_overrides(scenario, human)


def split_for_draws(overrides: dict, population: Population | None, where: str = "--set") -> tuple:
    """(before the draws, after them): ``overrides`` a study sets on every
    trial, split so that none replaces what the population draws. One at or
    above a drawn field (``human.model`` while ``human.model.leadership`` is
    drawn) would put a fresh default person in every trial; it is set on the
    scene before the person is drawn instead. The others (a drawn field
    itself included: it then fixes that field for every trial) go after.
    ValueError (naming ``where`` and the field) for a ``human.model`` of
    another kind than the population's, which the draws would replace."""
    overrides = dict(overrides or {})
    if population is None:
        return {}, overrides
    drawn = list(population.fields) + ([] if population.model is None else ["human.model"])
    before = {k: v for k, v in overrides.items()
              if any(f.startswith(k + ".") or (f == k == "human.model") for f in drawn)}
    if population.model is not None and "human.model" in before:
        kind = _model_kind(before["human.model"])
        if not issubclass(kind, _model_kind(population.model)):
            raise ValueError(f"{where} human.model: the population {population.name} draws its people as the "
                             f"{population.model} model, and this sets another ({kind.__name__}); set that "
                             f"model's fields (human.model.FIELD) or use another population")
    if before:  # the people must be drawable on the scene these make
        scene = Scenario()
        apply_overrides(scene, before)
        try:
            apply_human(scene, draw_human(population, 0))
        except ScenarioError as e:
            raise ValueError(f"{where} {', '.join(before)}: the population {population.name}'s people do not fit "
                             f"the human these set ({e.field}: {e.problem})") from None
    return before, {k: v for k, v in overrides.items() if k not in before}


def field_value(scenario, field: str):
    """The value of a dotted scenario field."""
    target = scenario
    for part in field.split("."):
        target = getattr(target, part)
    return target
