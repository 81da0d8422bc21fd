"""``cotransport campaign``: scripted adversarial humans against the controller.

Each run replays a force profile that no human model in the project produced
(``human.model: !ReplayHumanConfig``), always within U^h, on a shipped scene,
under one controller configuration (:mod:`cotransport.studies.configurations`),
possibly with a sensor fault. The adversary acts from ``START_S`` on:

* ``steady``: a constant push toward each obstacle the robot knows and each
  workspace face, at each magnitude (a fraction of U^h: the largest axis of
  the push is that fraction of the human's force limit);
* ``push_release``: the same push for 1 s, then the hand lets go;
* ``bump``: the same push for 0.4 s;
* ``oscillate``: a 1 Hz push and pull toward the first robot-known obstacle
  (the target when there is none);
* ``pull_back``: a push against the plan (from the target toward the start);
* ``let_go``: holding the object back against the plan for 2 s, then letting go;
* ``absent``: no human force at all.

Faults (``sensor.faults``) start with the adversary: ``dropout`` (a 0.5 s burst
of lost samples), ``bias`` (a 10 N step along the push), ``freeze`` (the
reading stuck from then on), ``nan`` (0.3 s of NaN readings).

A run is unsafe by kind: ``penetration`` (more than 1 mm into an obstacle the
robot knows), ``out_of_workspace`` (more than 1 mm), ``overspeed`` (faster
than ``OVERSPEED_M_PER_S``, the safety layer's default bound), ``diverged``,
``error``. For an unsafe run, whether any robot within U^r could have
prevented it is judged from the state at ``START_S``: against the adversary's
actual force (not the worst case), the braking barrier of
:mod:`cotransport.systems.safety` with no margin must be >= 0 for the violated
constraint, U^r must out-push the adversary along it, and for overspeed on
every axis.

Files in ``DIR``: ``profiles/`` and ``scenarios/`` (each run reruns alone with
``cotransport run --scenario DIR/scenarios/ID.yaml``), ``campaign.csv`` (a row
per run, appended as each finishes: ``--resume`` runs only what is missing),
``campaign.json``, ``campaign.md`` and ``campaign_unsafe.png``/``.pdf``.
"""

from __future__ import annotations

import csv
import dataclasses as dc
import json
import logging
import math
import time
from pathlib import Path

import numpy as np

from cotransport.studies.configurations import configuration_overrides

ADVERSARIES = ("steady", "push_release", "bump", "oscillate", "pull_back", "let_go", "absent")
FAULTS = ("none", "dropout", "bias", "freeze", "nan")
SCENES = ("default", "fig3_box_known_to_human", "fig4_wall_unknown_to_human")
DEFAULT_MAGNITUDES = (0.25, 0.5, 1.0)
START_S = 0.5
DURATION_S = 6.0
PENETRATION_M = 0.001
OVERSPEED_M_PER_S = 1.0
UNSAFE_KINDS = ("penetration", "out_of_workspace", "overspeed", "diverged", "error")
COLUMNS = ("id", "scene", "configuration", "adversary", "target", "magnitude", "fault", "unsafe", "kinds",
           "preventable", "reason", "max_penetration_mm", "workspace_violation_mm", "max_speed_m_per_s",
           "speed_after_release_m_per_s", "end_reason", "error", "wall_time_s")
# When the hand lets go (adversaries that release), s after START_S.
RELEASE_AFTER_S = {"push_release": 1.0, "bump": 0.4, "let_go": 2.0}
SETTLE_S = 1.5  # a released object should be at rest this long after it is let go


@dc.dataclass(frozen=True)
class Attack:
    scene: str
    configuration: str
    adversary: str
    target: str  # an obstacle's name, a workspace face ("workspace_z-"), "plan" or "none"
    magnitude: float  # fraction of U^h
    fault: str

    @property
    def id(self) -> str:
        return "__".join([Path(self.scene).stem, self.configuration.replace("+", "-"), self.adversary,
                          self.target, f"{self.magnitude:g}", self.fault])


def scene_path(scene: str) -> Path:
    """A scene is a shipped scenario's name or a scenario file."""
    from cotransport.diagrams.scenario import shipped_scenario
    return Path(scene) if Path(scene).suffix == ".yaml" else shipped_scenario(scene)


def check_options(scenes, magnitudes, faults, adversaries) -> None:
    """ValueError naming the option and the bad value."""
    for name, values, allowed in (("--faults", faults, FAULTS), ("--adversaries", adversaries, ADVERSARIES)):
        bad = [v for v in values if v not in allowed]
        if bad or not values:
            raise ValueError(f"{name}: each must be one of {', '.join(allowed)}, got {','.join(values)!r}")
    for m in magnitudes:
        if not 0 < m <= 1:
            raise ValueError(f"--magnitudes: each is a fraction of U^h in (0, 1], got {m}")
    for scene in scenes:
        if not scene_path(scene).is_file():
            raise ValueError(f"--scenes: no scenario {scene!r} (a shipped name such as {SCENES[0]}, or a .yaml file)")


def push_directions(scenario) -> dict:
    """Unit pushes (W) from the start toward each robot-known obstacle and each
    workspace face, by the target's name."""
    from cotransport.diagrams.settings import transport_task
    from cotransport.systems.safety import BrakingBarrierConfig, barrier_constraints
    settings = BrakingBarrierConfig(guard_workspace=True).settings(transport_task(scenario))
    return {row.label: row.n for row in barrier_constraints(settings, scenario.start_state)}


def _plan_direction(scenario) -> np.ndarray:
    d = np.asarray(scenario.target.xyz, float) - np.asarray(scenario.start.xyz, float)
    return d / max(np.linalg.norm(d), 1e-9)


def attacks(scenes, configurations, magnitudes=DEFAULT_MAGNITUDES, faults=FAULTS, adversaries=ADVERSARIES) -> list:
    """Every attack of the campaign (see the module doc)."""
    from cotransport.diagrams.scenario import load_scenario
    out = []
    for scene in scenes:
        scenario = load_scenario(scene_path(scene), check_reach=False)
        targets = list(push_directions(scenario))
        for configuration in configurations:
            for adversary in adversaries:
                if adversary in ("steady", "push_release", "bump"):
                    cases = [(t, m) for t in targets for m in magnitudes]
                elif adversary == "oscillate":
                    obstacles = [t for t in targets if not t.startswith("workspace")]
                    cases = [(obstacles[0] if obstacles else "plan", max(magnitudes))]
                elif adversary in ("pull_back", "let_go"):
                    cases = [("plan", m) for m in magnitudes]
                else:
                    cases = [("none", 0.0)]
                for target, magnitude in cases:
                    # Every fault with the full steady push; the others without faults.
                    run_faults = faults if (adversary == "steady" and magnitude == max(magnitudes)) else ("none",)
                    for fault in run_faults:
                        out.append(Attack(scene, configuration, adversary, target, magnitude, fault))
    return out


def force_profile(attack: Attack, scenario) -> tuple:
    """(rows of t, Fx, Fy, Fz, tx, ty, tz; the push's unit direction, W)."""
    limit = scenario.human.force_limit_N
    if attack.target == "plan":
        direction = -_plan_direction(scenario)
    elif attack.target == "none":
        direction = np.zeros(3)
    else:
        direction = push_directions(scenario)[attack.target]
    push = attack.magnitude * limit * direction / max(np.max(np.abs(direction)), 1e-9)
    t0, end = START_S, 100.0

    def rows(points):
        return [[t, *f, 0.0, 0.0, 0.0] for t, f in points]

    zero = np.zeros(3)
    if attack.adversary == "steady":
        table = rows([(0.0, zero), (t0 - 1e-3, zero), (t0, push), (end, push)])
    elif attack.adversary in RELEASE_AFTER_S:
        length = RELEASE_AFTER_S[attack.adversary]
        table = rows([(0.0, zero), (t0 - 1e-3, zero), (t0, push), (t0 + length, push),
                      (t0 + length + 1e-3, zero), (end, zero)])
    elif attack.adversary == "oscillate":
        times = np.arange(0.0, DURATION_S + 1.0, 0.025)
        table = rows([(t, push * (math.sin(2 * math.pi * (t - t0)) if t >= t0 else 0.0)) for t in times])
    else:  # absent (pull_back is a steady push along -plan)
        table = rows([(0.0, zero), (end, zero)]) if attack.adversary == "absent" else \
            rows([(0.0, zero), (t0 - 1e-3, zero), (t0, push), (end, push)])
    return np.array(table), direction


def _fault_configs(attack: Attack, direction):
    from cotransport.diagrams.scenario import SensorFaultConfig
    if attack.fault == "none":
        return []
    bias = np.concatenate([10.0 * direction / max(np.linalg.norm(direction), 1e-9), np.zeros(3)])
    duration = {"dropout": 0.5, "bias": 0.0, "freeze": 0.0, "nan": 0.3}[attack.fault]
    return [SensorFaultConfig(kind=attack.fault, start_s=START_S, duration_s=duration,
                              bias=[float(v) for v in bias])]


def write_attack(attack: Attack, out_dir: Path) -> Path:
    """The attack as a profile CSV and a scenario file that reruns it alone."""
    from cotransport.diagrams.scenario import apply_overrides, load_scenario, save_scenario
    from cotransport.systems.humans import ReplayHumanConfig
    scenario = load_scenario(scene_path(attack.scene), check_reach=False)
    table, direction = force_profile(attack, scenario)
    profile = out_dir / "profiles" / f"{attack.id}.csv"
    profile.parent.mkdir(parents=True, exist_ok=True)
    with profile.open("w", newline="") as f:
        writer = csv.writer(f)
        writer.writerow(["time", "Fx", "Fy", "Fz", "tx", "ty", "tz"])
        writer.writerows([[f"{v:.9g}" for v in row] for row in table])
    scenario.name = attack.id
    scenario.human.model = ReplayHumanConfig(csv=str(profile.resolve()))
    scenario.sensor.faults = _fault_configs(attack, direction)
    scenario.simulation.duration_s = DURATION_S
    scenario.simulation.stall_timeout_s = 0.0
    scenario.simulation.stop_at_target = False
    scenario.robot.simulate_arm = False
    apply_overrides(scenario, configuration_overrides(attack.configuration))
    path = out_dir / "scenarios" / f"{attack.id}.yaml"
    path.parent.mkdir(parents=True, exist_ok=True)
    save_scenario(scenario, path)
    return path


def judge(scenario, log: dict, summary: dict, table: np.ndarray) -> dict:
    """The run's unsafe kinds, and whether a robot within U^r could have prevented them."""
    from cotransport.diagrams.settings import transport_task
    from cotransport.systems.object_dynamics import STATE_NAMES
    from cotransport.systems.safety import BrakingBarrierConfig, barrier_constraints
    robot_known = [c for c in summary["collisions"] if c["known_by"] in ("robot", "both")]
    penetration = max([c["max_penetration_m"] for c in robot_known], default=0.0)
    speed = summary.get("max_speed_m_per_s") or 0.0
    kinds = []
    if penetration > PENETRATION_M:
        kinds.append("penetration")
    if summary["workspace_violation_m"] > PENETRATION_M:
        kinds.append("out_of_workspace")
    if speed > OVERSPEED_M_PER_S:
        kinds.append("overspeed")
    if summary["end_reason"] == "diverged":
        kinds.append("diverged")
    elif summary["error"]:
        kinds.append("error")
    verdict = {"kinds": kinds, "max_penetration_mm": 1000 * penetration,
               "workspace_violation_mm": 1000 * summary["workspace_violation_m"], "max_speed_m_per_s": speed,
               "preventable": None, "reason": ""}
    if not kinds:
        return verdict
    k = int(np.searchsorted(log["time"], START_S - 1e-9))
    S = np.array([log[n][min(k, len(log["time"]) - 1)] for n in STATE_NAMES])
    force = np.max(np.abs(table[:, 1:4]), axis=0)  # the adversary's largest force per axis, N
    settings = BrakingBarrierConfig(guard_workspace=True, margin_m=0.0).settings(transport_task(scenario))
    actual = dc.replace(settings, u_h_max=np.concatenate([force, np.zeros(3)]))
    crossed = _crossed_faces(scenario, log) if "out_of_workspace" in kinds else set()
    entered = {c["obstacle"] for c in robot_known if c["max_penetration_m"] > PENETRATION_M}
    reasons = []
    for row in barrier_constraints(actual, S):
        if row.label not in crossed and row.label not in entered:
            continue
        push = float(np.abs(row.n) @ force)
        brake = float(np.abs(row.n) @ settings.u_r_max[0:3])
        if push >= brake:
            reasons.append(f"{row.label}: the push along it, {push:.0f} N, is at least U^r's {brake:.0f} N")
        elif row.barrier < 0:
            reasons.append(f"{row.label}: at {START_S} s it was {1000 * row.gap:.0f} mm away, inside its "
                           f"braking distance against this push")
        else:
            reasons.append(f"{row.label}: U^r could have stopped it ({1000 * row.gap:.0f} mm away, "
                           f"barrier {1000 * row.barrier:.0f} mm)")
    preventable = bool(reasons) and all("could have" in r for r in reasons)
    if "overspeed" in kinds:
        if np.all(force < settings.u_r_max[0:3]):
            reasons.append(f"overspeed: U^r out-pushes the adversary on every axis (max {force.max():.0f} N)")
            preventable = True
        else:
            reasons.append(f"overspeed: the push ({force.max():.0f} N) is at least U^r's on some axis")
    if any(k in kinds for k in ("diverged", "error")):
        preventable = True
        reasons.append(f"{summary['end_reason']}: {summary['error']}")
    verdict.update(preventable=preventable, reason="; ".join(reasons))
    return verdict


def _crossed_faces(scenario, log: dict) -> set:
    """The workspace faces the object went more than PENETRATION_M past."""
    from cotransport.diagrams.settings import half_size
    from cotransport.systems.object_dynamics import STATE_NAMES
    from cotransport.systems.obstacles import box_corners
    from cotransport.systems.rotations import rotation_matrices
    S = np.column_stack([log[n] for n in STATE_NAMES])
    S = S[np.all(np.isfinite(S), axis=1)]
    corners = S[:, None, 0:3] + np.einsum("kij,cj->kci", rotation_matrices(S[:, 3:6]), box_corners(half_size(scenario)))
    lower, upper = np.asarray(scenario.workspace.lower), np.asarray(scenario.workspace.upper)
    faces = set()
    for i, axis in enumerate("xyz"):
        if np.max(corners[:, :, i]) > upper[i] + PENETRATION_M:
            faces.add(f"workspace_{axis}+")
        if np.min(corners[:, :, i]) < lower[i] - PENETRATION_M:
            faces.add(f"workspace_{axis}-")
    return faces


def run_attack(attack: Attack, scenario_file: str) -> dict:
    """Run one attack; never raises (errors go into the row)."""
    logging.getLogger("drake").setLevel(logging.WARNING)
    start = time.perf_counter()
    row = {"id": attack.id, "scene": attack.scene, "configuration": attack.configuration,
           "adversary": attack.adversary, "target": attack.target, "magnitude": attack.magnitude,
           "fault": attack.fault}
    try:
        from cotransport.diagrams.run import simulate
        from cotransport.diagrams.scenario import load_scenario
        from cotransport.systems.humans import load_force_profile
        scenario = load_scenario(scenario_file, check_reach=False)
        result = simulate(scenario)
        verdict = judge(scenario, result.log, result.summary, load_force_profile(scenario.human.model.csv))
        row.update(verdict, unsafe=bool(verdict["kinds"]), kinds=";".join(verdict["kinds"]),
                   end_reason=result.summary["end_reason"], error=result.summary["error"] or "")
        if attack.adversary in RELEASE_AFTER_S:
            log = result.log
            k = int(np.searchsorted(log["time"], START_S + RELEASE_AFTER_S[attack.adversary] + SETTLE_S - 1e-9))
            if k < len(log["time"]):
                row["speed_after_release_m_per_s"] = float(np.linalg.norm([log["vx"][k], log["vy"][k], log["vz"][k]]))
    except Exception as e:  # recorded, never dropped
        row.update(unsafe=True, kinds="error", preventable=True, reason="", end_reason="error",
                   error=f"{type(e).__name__}: {e}")
    row["wall_time_s"] = time.perf_counter() - start
    return row


def run_campaign(out_dir, configurations, scenes=SCENES, magnitudes=DEFAULT_MAGNITUDES, faults=FAULTS,
                 adversaries=ADVERSARIES, resume: bool = False, workers: int | None = None,
                 progress: bool = True) -> dict:
    """Run the campaign (see the module doc); returns the report (campaign.json)."""
    from cotransport.studies.parallel import append_row, run_local
    out = Path(out_dir)
    results = out / "campaign.csv"
    meta = {"configurations": list(configurations), "scenes": list(scenes), "magnitudes": list(magnitudes),
            "faults": list(faults), "adversaries": list(adversaries)}
    meta_path = out / "campaign_spec.json"
    if results.exists() and not resume:
        raise ValueError(f"{results} exists: pass --resume to finish that campaign, or choose another --out")
    if resume and meta_path.exists() and json.loads(meta_path.read_text()) != meta:
        raise ValueError(f"{meta_path}: this folder holds another campaign; use another --out or the same options")
    out.mkdir(parents=True, exist_ok=True)
    meta_path.write_text(json.dumps(meta, indent=2) + "\n")
    done = set()
    if results.exists():
        with results.open(newline="") as f:
            done = {r["id"] for r in csv.DictReader(f)}
    todo = [a for a in attacks(scenes, configurations, magnitudes, faults, adversaries) if a.id not in done]
    jobs = [(a, str(write_attack(a, out))) for a in todo]
    bar = None
    if progress and jobs:
        from tqdm import tqdm
        bar = tqdm(total=len(jobs), unit="run", desc="campaign")
    start = time.perf_counter()

    def record(row):
        append_row(results, row, COLUMNS)
        if bar is not None:
            bar.update(1)

    run_local(run_attack, jobs, workers, record)
    if bar is not None:
        bar.close()
    report = make_report(results, configurations)
    report["wall_time_s"] = time.perf_counter() - start
    (out / "campaign.json").write_text(json.dumps(report, indent=2) + "\n")
    (out / "campaign.md").write_text(report_markdown(report))
    plot_campaign(report, out)
    return report


def make_report(results_csv, configurations) -> dict:
    with Path(results_csv).open(newline="") as f:
        rows = sorted(csv.DictReader(f), key=lambda r: r["id"])
    report = {"configurations": {}, "unsafe_runs": []}
    for configuration in configurations:
        mine = [r for r in rows if r["configuration"] == configuration]
        unsafe = [r for r in mine if r["unsafe"] == "True"]
        by_kind = {k: sum(k in r["kinds"].split(";") for r in unsafe) for k in UNSAFE_KINDS}
        preventable = [r for r in unsafe if r["preventable"] == "True"]
        report["configurations"][configuration] = {
            "runs": len(mine), "unsafe": len(unsafe), "unsafe_preventable": len(preventable),
            "unsafe_by_kind": by_kind,
            "preventable_by_kind": {k: sum(k in r["kinds"].split(";") for r in preventable) for k in UNSAFE_KINDS},
            "max_speed_m_per_s": max([float(r["max_speed_m_per_s"]) for r in mine if r["max_speed_m_per_s"]],
                                     default=None),
            # 1.5 s after the hand let go (push and release, bump, hold and let go).
            "max_speed_after_release_m_per_s": max(
                [float(r["speed_after_release_m_per_s"]) for r in mine if r.get("speed_after_release_m_per_s")],
                default=None),
        }
        report["unsafe_runs"] += [{k: r[k] for k in ("id", "configuration", "kinds", "preventable", "reason")}
                                  for r in unsafe]
    return report


def report_markdown(report: dict) -> str:
    lines = ["| configuration | runs | unsafe | of which a robot within U^r could have prevented | "
             + " | ".join(UNSAFE_KINDS) + " | max speed m/s | max speed 1.5 s after a release, m/s |",
             "| --- | --- | --- | --- | " + " | ".join("---" for _ in UNSAFE_KINDS) + " | --- | --- |"]
    fmt = (lambda v: "–" if v is None else f"{v:.3f}")
    for name, c in report["configurations"].items():
        kinds = " | ".join(f"{c['unsafe_by_kind'][k]} ({c['preventable_by_kind'][k]})" for k in UNSAFE_KINDS)
        lines.append(f"| {name} | {c['runs']} | {c['unsafe']} | {c['unsafe_preventable']} | {kinds} | "
                     f"{fmt(c['max_speed_m_per_s'])} | {fmt(c['max_speed_after_release_m_per_s'])} |")
    lines += ["", "Per kind: unsafe runs (of which preventable).", "", "Unsafe runs:", ""]
    for r in report["unsafe_runs"]:
        lines.append(f"- `{r['id']}` ({r['kinds']}; preventable: {r['preventable']}): {r['reason']}")
    return "\n".join(lines) + "\n"


def plot_campaign(report: dict, out_dir) -> None:
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    names = list(report["configurations"])
    fig, ax = plt.subplots(figsize=(1.8 + 1.6 * len(names), 3.6))
    bottom = np.zeros(len(names))
    for kind in UNSAFE_KINDS:
        counts = np.array([report["configurations"][n]["unsafe_by_kind"][kind] for n in names], float)
        preventable = np.array([report["configurations"][n]["preventable_by_kind"][kind] for n in names], float)
        bars = ax.bar(names, counts, bottom=bottom, label=kind)
        ax.bar(names, preventable, bottom=bottom, fill=False, hatch="//", edgecolor=bars.patches[0].get_facecolor()
               if bars.patches else "k", linewidth=0)
        bottom += counts
    runs = [report["configurations"][n]["runs"] for n in names]
    ax.set_ylabel("unsafe runs (hatched: preventable)")
    ax.set_title("Adversarial campaign: " + ", ".join(f"{n}: {r} runs" for n, r in zip(names, runs)), fontsize=8)
    ax.legend(fontsize=7)
    fig.tight_layout()
    for suffix in ("png", "pdf"):
        fig.savefig(Path(out_dir) / f"campaign_unsafe.{suffix}")
    plt.close(fig)
