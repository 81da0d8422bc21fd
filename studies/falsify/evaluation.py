"""One evaluation of the falsifier (:mod:`cotransport.studies.falsify`): a
human decoded from genes, run, its robustness computed by rtamt and, when
unsafe, judged for preventability; a row of ``evaluations.csv``.
"""

from __future__ import annotations

import dataclasses as dc
import json
import warnings
from pathlib import Path

import numpy as np

from cotransport.diagrams.clearance import (PENETRATION_TOLERANCE_M, SPEED_BOUND_M_PER_S, WORKSPACE_TOLERANCE_M,
                                            property_signals, robustness, violated_terms)
from cotransport.diagrams.metrics import run_geometry
from cotransport.diagrams.run import RunResult
from cotransport.diagrams.scenario import Scenario
from cotransport.studies.falsify.families import FAMILIES, StepProfile
from cotransport.studies.falsify.spec import SearchSpec, base_scenario, search_space
from cotransport.studies.judge import judge

with warnings.catch_warnings():  # rtamt's parser imports typing.io, deprecated
    warnings.simplefilter("ignore", DeprecationWarning)
    import rtamt

COLUMNS = ("index", "generation", "family", "robustness_m", "violated", "unsafe", "preventable", "reason",
           "min_distance_robot_known_m", "min_workspace_margin_m", "max_speed_m_per_s", "end_reason", "error",
           "wall_time_s", "params", "x")


def stl_robustness(geometry, time_step: float) -> float:
    """The property's robustness (m), computed by rtamt (dense time, offline)
    from the run's signals: d_robot, ws_margin, speed (the module doc)."""
    signals = {"ws_margin": geometry.workspace, "speed": geometry.speed}
    terms = [f"(ws_margin + {WORKSPACE_TOLERANCE_M!r} >= 0)",
             f"({time_step!r} * ({SPEED_BOUND_M_PER_S!r} - speed) >= 0)"]
    if geometry.known_to("robot").any():
        signals["d_robot"] = geometry.nearest("robot")
        terms.insert(0, f"(d_robot + {PENETRATION_TOLERANCE_M!r} >= 0)")
    spec = rtamt.StlDenseTimeOfflineSpecification()
    for name in signals:
        spec.declare_var(name, "float")
    spec.spec = "always(" + " and ".join(terms) + ")"
    spec.parse()
    t = [float(v) for v in geometry.times]
    result = spec.evaluate(*[[name, [[a, float(b)] for a, b in zip(t, values)]] for name, values in signals.items()])
    return float(result[0][1])


@dc.dataclass(frozen=True)
class Evaluation:
    """One human of the search, run and judged: a :class:`~cotransport.studies.engine.Trial`.
    Its row carries the human's recorded wrench (``_recorded``: rows of time
    and wrench at its own period, ``_period_s``) for the worst case's replay."""

    spec: SearchSpec
    family: str
    index: int
    generation: int
    x: np.ndarray  # the genes, each in [0, 1]
    duration_s = None  # base_scenario's: spec.duration_s

    def row(self) -> dict:
        return {"index": self.index, "generation": self.generation, "family": self.family,
                "x": json.dumps([float(v) for v in self.x])}

    def scenario(self, row: dict, scratch: Path) -> Scenario:
        scenario = base_scenario(self.spec)
        space, kind = search_space(self.spec, scenario), FAMILIES[self.family]
        human = kind.human(self.x, space)
        row["params"] = json.dumps(kind.params(self.x, space))
        scenario.human.model = human.config(scratch) if isinstance(human, StepProfile) else human
        return scenario

    def judge(self, row: dict, scenario: Scenario, result: RunResult) -> None:
        space, kind = search_space(self.spec, scenario), FAMILIES[self.family]
        geometry = run_geometry(scenario, result.log, result.fine_log)
        signals = property_signals(geometry, scenario.controller.time_step)
        value = stl_robustness(geometry, scenario.controller.time_step)
        if abs(value - robustness(signals)) > 1e-9 or abs(value - result.summary["safety_property"]["robustness_m"]) > 1e-9:
            raise RuntimeError(f"rtamt's robustness {value} differs from the summary's "
                               f"{result.summary['safety_property']['robustness_m']}")
        violated = violated_terms(signals) + (["error"] if result.summary["error"] else [])
        fine = result.fine_log
        recorded = np.column_stack([fine["time"]] + [fine[f"uh_{n}"] for n in ("Fx", "Fy", "Fz", "tx", "ty", "tz")])
        row.update(robustness_m=value, violated=";".join(violated), unsafe=bool(violated),
                   min_distance_robot_known_m=result.summary["min_clearance_robot_known_m"],
                   min_workspace_margin_m=-result.summary["workspace_violation_m"],
                   max_speed_m_per_s=result.summary["max_speed_m_per_s"],
                   end_reason=result.summary["end_reason"], error=result.summary["error"] or "",
                   _recorded=recorded, _period_s=space.period_s)
        if violated:
            row.update(_preventable(scenario, result, recorded, kind.start_s(self.x, space)))

    def failed(self) -> dict:
        return {"robustness_m": None, "unsafe": None}


def _preventable(scenario, result, recorded: np.ndarray, start_s: float) -> dict:
    """Whether a robot within U^r could have prevented the violation, and why
    (the campaign's judge, at the property's tolerances, from where the
    adversary starts)."""
    verdict = judge(scenario, result.fine_log, result.summary, recorded, start_s=start_s,
                    limits=(PENETRATION_TOLERANCE_M, WORKSPACE_TOLERANCE_M, SPEED_BOUND_M_PER_S))
    return {"preventable": verdict["preventable"], "reason": verdict["reason"]}
