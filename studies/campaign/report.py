"""A campaign's report (:mod:`cotransport.studies.campaign`): ``campaign.json``'s
counts per configuration from ``campaign.csv``, ``campaign.md`` and the
``campaign_unsafe`` figure.
"""

from __future__ import annotations

import csv
from pathlib import Path

import numpy as np

from cotransport.studies.judge import LIVENESS_S, UNSAFE_KINDS
from cotransport.studies.plots import pyplot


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
        passive = [r for r in mine if r.get("passive_end") == "True"]
        late = [r for r in passive if r.get("reached_target") != "True"]
        report["configurations"][configuration]["liveness"] = {
            "passive_runs": len(passive), "reached_target": len(passive) - len(late), "within_s": LIVENESS_S,
            "max_target_after_last_push_s": max(
                [float(r["target_after_last_push_s"]) for r in passive if r.get("target_after_last_push_s")],
                default=None),
            "not_reached": [r["id"] for r in late]}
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
    lines += ["", "Per kind: unsafe runs (of which preventable).", "",
              f"Liveness: runs whose hand is passive from its last push on, at the target within {LIVENESS_S:g} s "
              "of that push:", ""]
    for name, c in report["configurations"].items():
        live = c["liveness"]
        lines.append(f"- {name}: {live['reached_target']} of {live['passive_runs']}, the latest "
                     f"{fmt(live['max_target_after_last_push_s'])} s after the last push"
                     + (f"; not reached: {', '.join(live['not_reached'])}" if live["not_reached"] else ""))
    lines += ["", "Unsafe runs:", ""]
    for r in report["unsafe_runs"]:
        lines.append(f"- `{r['id']}` ({r['kinds']}; preventable: {r['preventable']}): {r['reason']}")
    if report.get("falsification"):
        lines += ["", "Falsification (`falsify/*/falsify.json`; robustness < 0: unsafe):", "",
                  "| scene | configuration | evaluations | smallest robustness mm | unsafe | of which preventable | "
                  "worst: family, violated |", "| --- | --- | --- | --- | --- | --- | --- |"]
        for f in report["falsification"].values():
            value = f["smallest_robustness_m"]
            lines.append(f"| {f['scene']} | {f['configuration']} | {f['evaluations']} | "
                         f"{'–' if value is None else f'{1000 * value:.2f}'} | {f['unsafe']} | "
                         f"{f['unsafe_preventable']} | {f['worst_family']}, {', '.join(f['worst_violated'] or []) or '–'} |")
    return "\n".join(lines) + "\n"


def plot_campaign(report: dict, out_dir) -> None:
    plt = pyplot()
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
