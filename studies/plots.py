"""Figures of a run (and of a study), as PNG and PDF, with matplotlib.

``plot_run(result, out_dir)`` writes, like the panels of the paper's Fig. 3
and Fig. 4:

* ``path.png/pdf``: the object's path in top (x-y) and side (y-z) views, the
  obstacles coloured by who knows them, start, target and the inferred
  obstacle points;
* ``alpha.png/pdf``: alpha vs time with the safe-stop intervals shaded;
* ``forces.png/pdf``: the human's and the robot's force, each axis and the
  norm, vs time, with the 30 N intervening-force line.

``plot_study(table, results_csv, out_dir)`` writes a study's
``study_metrics`` (success, peak force, time above 30 N per policy, with
intervals and the paper's values), ``paired_differences`` (B - A on the same
trials, with intervals and the paper's), ``failures_by_kind`` and
``peak_force_distribution``.

Every figure of the studies is drawn with :func:`pyplot`.
"""

from __future__ import annotations

import csv
from pathlib import Path

import numpy as np

from cotransport.systems.arm import TORQUE_LIMITS_NM

KNOWER_COLORS = {"human": "#9450d9", "robot": "#ff8c1a", "both": "#737373"}


def pyplot(files: bool = True):
    """matplotlib's pyplot, on the Agg backend (files, no windows) unless
    ``files`` is False (a figure for a notebook keeps the notebook's)."""
    # Imported here, not at the top: the processes that only run trials import
    # this module's users and never draw; pyplot would cost each about a second.
    import matplotlib
    if files:
        matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    return plt


def save_figure(fig, out: Path, name: str) -> list:
    """Write ``name.png`` and ``name.pdf`` in ``out`` and close the figure; the paths."""
    paths = []
    for ext in ("png", "pdf"):
        path = out / f"{name}.{ext}"
        fig.savefig(path, dpi=150, bbox_inches="tight")
        paths.append(path)
    pyplot().close(fig)
    return paths


def _shade_safe_stop(ax, summary) -> None:
    for start, end in summary.get("safe_stop_intervals_s", []):
        ax.axvspan(start, end, color="red", alpha=0.15, lw=0)


def plot_run(result, out_dir) -> list:
    plt = pyplot()
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    log, scenario, summary = result.log, result.scenario, result.summary
    t = log["time"]
    paths = []

    fig, axes = plt.subplots(1, 2, figsize=(10, 4.2))
    for ax, (i, j), title in ((axes[0], (0, 1), "top view"), (axes[1], (1, 2), "side view")):
        names = "xyz"
        for o in scenario.obstacles:
            color = KNOWER_COLORS[o.known_by]
            if o.kind == "box":
                c, s = np.asarray(o.center), np.asarray(o.size)
                ax.add_patch(plt.Rectangle((c[i] - s[i] / 2, c[j] - s[j] / 2), s[i], s[j], color=color, alpha=0.5,
                                       label=f"{o.name} (known by {o.known_by})"))
            else:
                n, p = np.asarray(o.normal, float), np.asarray(o.point, float)
                if abs(n[i]) > 0.9:
                    ax.axvline(p[i], color=color, ls="--", label=f"{o.name} (known by {o.known_by})")
                elif abs(n[j]) > 0.9:
                    ax.axhline(p[j], color=color, ls="--", label=f"{o.name} (known by {o.known_by})")
        ax.plot(log[names[i]], log[names[j]], color="#1f4e9c", lw=1.5, label="object centre")
        ax.plot(*np.array(scenario.start.xyz)[[i, j]], "ko", label="start")
        ax.plot(*np.array(scenario.target.xyz)[[i, j]], "g*", ms=12, label="target")
        ax.set_xlabel(f"{names[i]} [m]")
        ax.set_ylabel(f"{names[j]} [m]")
        ax.set_title(title)
        ax.set_aspect("equal", adjustable="datalim")
    axes[1].legend(fontsize=7, loc="best")
    fig.suptitle(f"{scenario.name}: {scenario.controller.policy.name}")
    paths += save_figure(fig, out, "path")

    fig, ax = plt.subplots(figsize=(8, 3))
    ax.plot(t, log["alpha"], color="k")
    ax.axhline(0.5, color="grey", ls=":")
    _shade_safe_stop(ax, summary)
    ax.set_xlabel("time [s]")
    ax.set_ylabel(r"trust $\alpha$")
    ax.set_ylim(-0.05, 1.05)
    ax.set_title("trust (safe stop shaded)")
    paths += save_figure(fig, out, "alpha")

    fig, axes = plt.subplots(2, 1, figsize=(8, 5), sharex=True)
    for ax, prefix, who in ((axes[0], "uh_", "human"), (axes[1], "ur_", "robot")):
        F = np.column_stack([log[f"{prefix}F{a}"] for a in "xyz"])
        for k, a in enumerate("xyz"):
            ax.plot(t, F[:, k], lw=1, label=f"F{a}")
        ax.plot(t, np.linalg.norm(F, axis=1), "k", lw=1.5, label="|F|")
        ax.axhline(30, color="red", ls="--", lw=1, label="30 N")
        _shade_safe_stop(ax, summary)
        ax.set_ylabel(f"{who} force [N]")
        ax.legend(fontsize=7, ncol=5, loc="upper right")
    axes[1].set_xlabel("time [s]")
    paths += save_figure(fig, out, "forces")

    if "tau1" in log:
        fig, axes = plt.subplots(2, 3, figsize=(11, 5), sharex=True)
        model = summary.get("arm", {}).get("model", "kinematic")
        for i, ax in enumerate(axes.ravel()):
            ax.plot(t, log[f"tau{i + 1}"], lw=1, color="#1f4e9c")
            for sign in (-1, 1):
                ax.axhline(sign * TORQUE_LIMITS_NM[i], color="red", ls="--", lw=1)
            _shade_safe_stop(ax, summary)
            ax.set_title(f"joint {i + 1} (limit {TORQUE_LIMITS_NM[i]:.0f} N·m)", fontsize=9)
            if i % 3 == 0:
                ax.set_ylabel("torque [N·m]")
            if i >= 3:
                ax.set_xlabel("time [s]")
        what = "applied (the plant's actuation)" if model == "dynamic" else "needed (kinematic arm)"
        fig.suptitle(f"UR5e joint torques, {what}; rated limits dashed")
        paths += save_figure(fig, out, "torques")
    return paths


def plot_study(table: dict, results_csv, out_dir) -> list:
    """A study's figures: ``study_metrics.png/pdf``, per policy the
    collision-free success rate, the mean peak human force and the mean time
    above 30 N, each with its 95 % interval and the paper's Table II value
    where it has one; ``peak_force_distribution.png/pdf``, the distribution
    of the peak human force per policy."""
    plt = pyplot()
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    policies = list(table["policies"])
    metrics = (("collision_free_rate", "collision_free_ci95", "collision-free success"),
               ("peak_human_force_N_mean", "peak_human_force_N_ci95", "peak human force, N"),
               ("intervening_force_s_mean", "intervening_force_s_ci95", "time above 30 N, s"))
    fig, axes = plt.subplots(1, 3, figsize=(11, 3.6))
    x = np.arange(len(policies))
    for ax, (key, ci_key, label) in zip(axes, metrics):
        values = np.array([np.nan if table["policies"][p][key] is None else table["policies"][p][key]
                           for p in policies])
        low_high = np.array([[np.nan if v is None else v for v in table["policies"][p][ci_key]] for p in policies])
        errors = np.abs(np.vstack([values - low_high[:, 0], low_high[:, 1] - values]))
        ax.bar(x, values, yerr=errors, capsize=4, color="#4a7ab5", label="this study (95 % CI)")
        paper = [table["paper"].get(p, {}).get(key) for p in policies]
        if any(v is not None for v in paper):
            ax.scatter(x, [np.nan if v is None else v for v in paper], marker="D", color="k", zorder=3,
                       label="paper, Table II")
        ax.set_xticks(x, policies, rotation=15)
        ax.set_title(label)
    axes[0].set_ylim(0, 1)
    axes[0].legend(fontsize=7, loc="lower right")
    fig.tight_layout()
    paths = save_figure(fig, out, "study_metrics")

    with Path(results_csv).open(newline="") as f:
        rows = list(csv.DictReader(f))
    fig, ax = plt.subplots(figsize=(6, 3.6))
    peaks = {p: [float(r["peak_human_force_N"]) for r in rows
                 if r["policy"] == p and r["peak_human_force_N"] not in ("", None)] for p in policies}
    top = max([max(v) for v in peaks.values() if v] + [1.0])
    bins = np.linspace(0, top, 25)
    for p in policies:
        ax.hist(peaks[p], bins=bins, histtype="step", lw=1.6, label=f"{p} (n = {len(peaks[p])})")
    ax.axvline(30.0, color="k", ls="--", lw=0.8, label="30 N")
    ax.set_xlabel("peak human force per trial, N")
    ax.set_ylabel("trials")
    ax.legend(fontsize=8)
    fig.tight_layout()
    paths += save_figure(fig, out, "peak_force_distribution")
    return paths + plot_paired(table, out) + plot_failures(table, out)


def plot_paired(table: dict, out: Path) -> list:
    """``paired_differences.png/pdf``: each pair's B - A in success (Newcombe's
    interval), peak force and time above 30 N (paired bootstrap), and the
    paper's difference where it has both columns."""
    pairs = list(table["paired"])
    if not pairs:
        return []
    plt = pyplot()
    fig, axes = plt.subplots(1, 3, figsize=(11, 0.9 + 0.55 * max(len(pairs), 2)), sharey=True)
    y = np.arange(len(pairs))
    for ax, (key, ci_key, label) in zip(axes, (("success", "ci95_newcombe", "success"),
                                               ("peak_human_force_N", "ci95", "peak human force, N"),
                                               ("intervening_force_s", "ci95", "time above 30 N, s"))):
        means = np.array([np.nan if table["paired"][p][key]["mean"] is None else table["paired"][p][key]["mean"]
                          for p in pairs])
        # A table made before Newcombe's interval has the bootstrap's only.
        low_high = np.array([[np.nan if v is None else v for v in table["paired"][p][key].get(ci_key)
                              or table["paired"][p][key]["ci95"]] for p in pairs], float).reshape(-1, 2)
        ax.errorbar(means, y, xerr=np.abs(np.vstack([means - low_high[:, 0], low_high[:, 1] - means])), fmt="o",
                    color="#1f4e9c", capsize=4, label="this study (95 % CI)")
        paper = [table["paired"][p].get("paper", {}).get(key, {}).get("mean") for p in pairs]
        if any(v is not None for v in paper):
            ax.scatter([np.nan if v is None else v for v in paper], y, marker="D", color="k", zorder=3,
                       label="paper, Table II")
        ax.axvline(0.0, color="grey", lw=0.8)
        ax.set_title(f"{label}: B - A")
    axes[0].set_yticks(y, pairs)
    axes[0].invert_yaxis()
    fig.legend(*axes[0].get_legend_handles_labels(), fontsize=7, loc="lower center", ncol=2)
    fig.tight_layout(rect=(0, 0.1, 1, 1))
    return save_figure(fig, out, "paired_differences")


def plot_failures(table: dict, out: Path) -> list:
    """``failures_by_kind.png/pdf``: per configuration, the share of its
    trials under each failure kind (a trial counts under each kind it shows)."""
    from cotransport.studies.table import FAILURE_KINDS
    policies = list(table.get("failures", {}))
    if not policies:  # a table made before the failures were counted
        return []
    plt = pyplot()
    kinds = list(FAILURE_KINDS)
    fig, ax = plt.subplots(figsize=(11, 3.8))
    width = 0.8 / max(len(policies), 1)
    x = np.arange(len(kinds))
    for k, policy in enumerate(policies):
        f = table["failures"][policy]
        ax.bar(x + (k - (len(policies) - 1) / 2) * width, [f[kind] / max(f["trials"], 1) for kind in kinds], width,
               label=f"{policy} ({f['failures']} of {f['trials']} not a success)")
    ax.set_xticks(x, [FAILURE_KINDS[kind][0] for kind in kinds], rotation=20)
    ax.set_ylabel("share of the trials")
    ax.set_title("failures by kind (a trial counts under each kind it shows)")
    ax.legend(fontsize=8)
    fig.tight_layout()
    return save_figure(fig, out, "failures_by_kind")
