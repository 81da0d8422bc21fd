"""Running a campaign (:mod:`cotransport.studies.campaign`): each attack a
trial on the engine, a row of ``campaign.csv`` as it finishes, then the report
and, with a budget, the falsifier on every scene under every configuration.
"""

from __future__ import annotations

import dataclasses as dc
import json
import time
from pathlib import Path

import numpy as np
from tqdm import tqdm

from cotransport.diagrams.run import RunResult
from cotransport.diagrams.scenario import Scenario, load_scenario
from cotransport.studies.campaign.attacks import (ADVERSARIES, ARMS, DEFAULT_MAGNITUDES, DURATION_S, FAULTS,
                                                  PASSIVE_END, RELEASE_AFTER_S, SCENES, SETTLE_S, Attack, attacks,
                                                  certified_dynamic, scene_path, write_attack)
from cotransport.studies.campaign.report import make_report, plot_campaign, report_markdown
from cotransport.studies.configurations import configuration_overrides
from cotransport.studies.engine import Executor, append_row, read_rows
from cotransport.studies.falsify import FAMILIES, SearchSpec, run_falsification
from cotransport.studies.judge import START_S, judge
from cotransport.systems.humans import load_force_profile

COLUMNS = ("id", "scene", "configuration", "arm", "adversary", "target", "magnitude", "fault", "unsafe", "kinds",
           "preventable", "reason", "max_penetration_mm", "workspace_violation_mm", "max_speed_m_per_s",
           "speed_after_release_m_per_s", "passive_end", "reached_target", "target_after_last_push_s",
           "human_force_limit_N", "human_torque_limit_Nm", "end_reason", "error", "wall_time_s")


@dc.dataclass(frozen=True)
class AttackTrial:
    """One attack, run from the scenario file that reruns it alone: a
    :class:`~cotransport.studies.engine.Trial`."""

    attack: Attack
    scenario_file: str
    duration_s = None  # the scenario's own (write_attack sets it)

    def row(self) -> dict:
        a = self.attack
        return {"id": a.id, "scene": a.scene, "configuration": a.configuration, "arm": a.arm,
                "adversary": a.adversary, "target": a.target, "magnitude": a.magnitude, "fault": a.fault,
                "passive_end": a.adversary in PASSIVE_END}

    def scenario(self, row: dict, scratch: Path) -> Scenario:
        scenario = load_scenario(self.scenario_file, check_reach=False)
        row.update(human_force_limit_N=scenario.human.force_limit_N,
                   human_torque_limit_Nm=scenario.human.torque_limit_Nm)
        return scenario

    def judge(self, row: dict, scenario: Scenario, result: RunResult) -> None:
        attack = self.attack
        verdict = judge(scenario, result.log, result.summary, load_force_profile(scenario.human.model.csv))
        row.update(verdict, unsafe=bool(verdict["kinds"]), kinds=";".join(verdict["kinds"]),
                   end_reason=result.summary["end_reason"], error=result.summary["error"] or "")
        if attack.adversary in RELEASE_AFTER_S:
            log = result.log
            k = int(np.searchsorted(log["time"], START_S + RELEASE_AFTER_S[attack.adversary] + SETTLE_S - 1e-9))
            if k < len(log["time"]):
                row["speed_after_release_m_per_s"] = float(np.linalg.norm([log["vx"][k], log["vy"][k], log["vz"][k]]))
        if attack.adversary in PASSIVE_END:
            at = result.summary.get("time_to_target_s")
            row["reached_target"] = bool(result.summary.get("reached_target"))
            row["target_after_last_push_s"] = "" if at is None else max(0.0, at - attack.last_push_s)

    def failed(self) -> dict:
        return {"unsafe": True, "kinds": "error", "preventable": True, "reason": "", "end_reason": "error"}


def run_campaign(out_dir, configurations, scenes=SCENES, magnitudes=DEFAULT_MAGNITUDES, faults=FAULTS,
                 adversaries=ADVERSARIES, resume: bool = False, workers: int | None = None,
                 progress: bool = True, falsify_budget: int = 0, arm: str = "kinematic") -> dict:
    """Run the campaign (see the module doc); returns the report (campaign.json)."""
    if arm not in ARMS:
        raise ValueError(f"--arm: expected one of {', '.join(ARMS)}, got {arm!r}")
    out = Path(out_dir)
    results = out / "campaign.csv"
    meta = {"configurations": list(configurations), "scenes": list(scenes), "magnitudes": list(magnitudes),
            "faults": list(faults), "adversaries": list(adversaries), "arm": arm}
    meta_path = out / "campaign_spec.json"
    if results.exists() and not resume:
        raise ValueError(f"{results} exists: pass --resume to finish that campaign, or choose another --out")
    if resume and meta_path.exists() and json.loads(meta_path.read_text()) != meta:
        raise ValueError(f"{meta_path}: this folder holds another campaign; use another --out or the same options")
    out.mkdir(parents=True, exist_ok=True)
    meta_path.write_text(json.dumps(meta, indent=2) + "\n")
    done = {r["id"] for r in read_rows(results)}
    todo = [a for a in attacks(scenes, configurations, magnitudes, faults, adversaries, arm) if a.id not in done]
    trials = [AttackTrial(a, str(write_attack(a, out))) for a in todo]
    start = time.perf_counter()
    with Executor("local", workers) as executor:
        with tqdm(total=len(trials), unit="run", desc="campaign", disable=not (progress and trials)) as bar:
            for row in executor.run(trials):
                append_row(results, row, COLUMNS)
                bar.update(1)
        report = make_report(results, configurations)
        if falsify_budget > 0:
            report["falsification"] = falsify_scenes(out / "falsify", scenes, configurations, falsify_budget,
                                                     resume=resume, executor=executor, progress=progress, arm=arm)
    report["wall_time_s"] = time.perf_counter() - start
    (out / "campaign.json").write_text(json.dumps(report, indent=2) + "\n")
    (out / "campaign.md").write_text(report_markdown(report))
    plot_campaign(report, out)
    return report


def falsify_scenes(out: Path, scenes, configurations, budget: int, resume: bool = False,
                   executor: str | Executor = "local", progress: bool = True, arm: str = "kinematic") -> dict:
    """The falsifier on every scene under every configuration, ``budget``
    evaluations each (runs of DURATION_S), on ``executor``; a summary per search."""
    found = {}
    for scene in scenes:
        for configuration in configurations:
            name = f"{Path(scene).stem}__{configuration.replace('+', '-')}"
            overrides = configuration_overrides(configuration)
            if arm == "dynamic":
                scenario = load_scenario(scene_path(scene), check_reach=False)
                certified_dynamic(scenario, configuration)
                overrides.update({"robot.arm": "dynamic", "human.force_limit_N": scenario.human.force_limit_N,
                                  "human.torque_limit_Nm": scenario.human.torque_limit_Nm})
            spec = SearchSpec(scenario=str(scene_path(scene).resolve()), overrides=overrides,
                              seed=0, duration_s=DURATION_S, segment_s=0.5, families=tuple(FAMILIES), popsize=0)
            folder = out / name
            report = run_falsification(spec, budget, folder, resume=resume, executor=executor, progress=progress)
            worst = report["worst"] or {}
            found[name] = {"scene": scene, "configuration": configuration, "evaluations": report["evaluations"],
                           "smallest_robustness_m": report["smallest_robustness_m"],
                           "unsafe": report["unsafe_evaluations"], "unsafe_preventable": report["unsafe_preventable"],
                           "worst_family": worst.get("family"), "worst_violated": worst.get("violated"),
                           "worst_preventable": worst.get("preventable"), "worst_reason": worst.get("reason")}
    return found
