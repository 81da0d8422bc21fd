"""The falsifier's outputs (:mod:`cotransport.studies.falsify`): the
evaluations read back, the worst run written as a scenario that reruns it,
``falsify.json`` and the convergence figure. ``docs/falsification.md``,
*Reading the outputs*.
"""

from __future__ import annotations

import copy
import csv
import json
import math
from pathlib import Path

import numpy as np

from cotransport.diagrams.clearance import SPEED_BOUND_M_PER_S
from cotransport.diagrams.run import simulate
from cotransport.diagrams.scenario import load_scenario, save_scenario
from cotransport.studies.falsify.families import write_profile
from cotransport.studies.falsify.spec import SearchSpec, base_scenario
from cotransport.studies.plots import pyplot
from cotransport.systems.humans import ReplayHumanConfig

SPEC_FILE, EVALUATIONS_FILE, REPORT_FILE = "falsify_spec.json", "evaluations.csv", "falsify.json"


def read_evaluations(path: Path) -> dict:
    if not path.exists():
        return {}
    with path.open(newline="") as f:
        return {int(r["index"]): r for r in csv.DictReader(f)}


def parse_bool(value):
    return {"True": True, "False": False}.get(value)


def parse_float(value):
    try:
        v = float(value)
    except (TypeError, ValueError):
        return None
    return v if math.isfinite(v) else None


def write_worst(base, recorded: np.ndarray, period: float, folder: Path) -> Path:
    """The worst case as a scenario that reruns it: the scene, and its human's
    recorded wrench replayed as a step profile at the human's own period."""
    folder.mkdir(parents=True, exist_ok=True)
    write_profile(recorded, folder / "human_wrench.csv")  # every bit: the replay is exact
    scenario = copy.deepcopy(base)
    scenario.name = f"{base.name}_worst"
    scenario.human.model = ReplayHumanConfig(csv="human_wrench.csv", hold="zero_order", period_s=period)
    save_scenario(scenario, folder / "scenario.yaml")
    return folder / "scenario.yaml"


def replay_worst(folder: Path) -> float | None:
    """The worst scenario rerun, as ``cotransport run`` would: its robustness."""
    path = folder / "scenario.yaml"
    if not path.exists():
        return None
    return simulate(load_scenario(path, check_reach=False)).summary["safety_property"]["robustness_m"]


def make_report(spec: SearchSpec, budget: int, out: Path, wall_s: float, ran: int = 0) -> dict:
    """falsify.json (see the module doc and docs/falsification.md)."""
    rows = sorted(read_evaluations(out / EVALUATIONS_FILE).values(), key=lambda r: int(r["index"]))
    scored = [r for r in rows if parse_float(r["robustness_m"]) is not None]
    unsafe = [r for r in rows if r["unsafe"] == "True"]
    families = {f: {"evaluations": sum(r["family"] == f for r in rows),
                    "smallest_robustness_m": min([parse_float(r["robustness_m"]) for r in scored if r["family"] == f],
                                                 default=None),
                    "unsafe": sum(r["family"] == f for r in unsafe)} for f in spec.families}
    worst = min(scored, key=lambda r: (parse_float(r["robustness_m"]), int(r["index"]))) if scored else None
    walls = [parse_float(r["wall_time_s"]) for r in rows if parse_float(r["wall_time_s"]) is not None]
    report = {
        "scenario": spec.scenario, "overrides": spec.overrides, "property": (
            f"always((d_robot + 0.001 >= 0) and (ws_margin + 0.0005 >= 0) and "
            f"(Ts * ({SPEED_BOUND_M_PER_S} - speed) >= 0)), Ts = controller.time_step"),
        "budget": budget, "evaluations": len(rows), "search_seed": spec.seed,
        "cma_seeds": {f: 1 + 1000 * spec.seed + i for i, f in enumerate(spec.families)},
        "simulation_seed": int(base_scenario(spec).simulation.seed), "duration_s": spec.duration_s,
        "smallest_robustness_m": parse_float(worst["robustness_m"]) if worst else None,
        "unsafe_evaluations": len(unsafe), "unsafe_preventable": sum(r["preventable"] == "True" for r in unsafe),
        "failed_evaluations": len(rows) - len(scored), "families": families,
        # This invocation's wall time; each evaluation's own (in its worker), and the search's per evaluation.
        "wall_time_s": wall_s, "mean_wall_time_per_evaluation_s": float(np.mean(walls)) if walls else None,
        "search_wall_time_per_evaluation_s": wall_s / max(1, ran) if ran else None,
        "worst": None,
        "unsafe": [{"index": int(r["index"]), "family": r["family"], "robustness_m": parse_float(r["robustness_m"]),
                    "violated": [v for v in r["violated"].split(";") if v], "preventable": parse_bool(r["preventable"]),
                    "reason": r["reason"]} for r in unsafe],
    }
    if worst is not None:
        replayed = replay_worst(out / "worst")
        value = parse_float(worst["robustness_m"])
        report["worst"] = {
            "index": int(worst["index"]), "family": worst["family"], "robustness_m": value,
            "violated": [v for v in worst["violated"].split(";") if v], "params": json.loads(worst["params"] or "{}"),
            "preventable": parse_bool(worst["preventable"]), "reason": worst["reason"],
            "scenario": "worst/scenario.yaml", "replay_robustness_m": replayed,
            "replay_matches": replayed is not None and abs(replayed - value) <= 1e-9}
    (out / REPORT_FILE).write_text(json.dumps(report, indent=2) + "\n")
    return report


def plot_convergence(out: Path) -> None:
    """convergence.png/pdf: each evaluation's robustness by family, and the smallest so far."""
    plt = pyplot()
    rows = sorted(read_evaluations(out / EVALUATIONS_FILE).values(), key=lambda r: int(r["index"]))
    index = np.array([int(r["index"]) for r in rows])
    value = np.array([parse_float(r["robustness_m"]) if parse_float(r["robustness_m"]) is not None else np.nan for r in rows])
    fig, ax = plt.subplots(figsize=(7, 3.6))
    for family in dict.fromkeys(r["family"] for r in rows):
        mine = np.array([r["family"] == family for r in rows])
        ax.scatter(index[mine], 1000 * value[mine], s=12, label=family)
    ax.step(index, 1000 * np.fmin.accumulate(np.nan_to_num(value, nan=np.inf)), where="post", color="k",
            lw=1.2, label="smallest so far")
    ax.axhline(0.0, color="red", lw=0.8, ls="--")
    ax.set_xlabel("evaluation")
    ax.set_ylabel("robustness, mm (< 0: unsafe)")
    ax.set_yscale("symlog", linthresh=1.0)
    ax.legend(fontsize=7, loc="upper left", bbox_to_anchor=(1.01, 1.0))
    fig.tight_layout()
    for suffix in ("png", "pdf"):
        fig.savefig(out / f"convergence.{suffix}", dpi=150)
    plt.close(fig)
