"""A study's report: Table II's three rows per configuration, the paired
differences between configurations, and the failures by kind.

``make_table(results_csv, configurations)`` reads ``results.csv`` (one row a
trial and configuration, :mod:`cotransport.studies.study`) and, beside it,
``collisions.csv`` (one row an obstacle a trial entered, with who knows it).

Denominators, as the table states them:

* success, peak force and time above 30 N: the trials that ran without an
  error (``failed``: diverged, or the simulation or the trial raised);
  ``collision_free_rate_all``: every trial, a failed one counted as no success;
* failures by kind: every trial; a trial counts under each kind it shows (one
  into obstacles of two kinds counts in each, one that collided and then
  stalled in both);
* paired differences: the trials both configurations ran without an error;
  the success difference also over every common trial, a failed one counted
  as no success.

95 % intervals: a rate's Wilson score interval; a paired success
difference's Newcombe square-and-add interval (Newcombe 1998, *Statistics in
Medicine* 17: 2635, with the corrected correlation) beside a paired
bootstrap; the mean of a force or a time, and the paired difference of two
(absolute, and relative as the paper reads its Table II: mean B / mean A - 1),
a bootstrap over trials (pairs resampled together).
"""

from __future__ import annotations

import collections
import math
from pathlib import Path

import numpy as np

from cotransport.diagrams.metrics import STALL_CAUSES
from cotransport.studies.engine import append_row, read_rows

PAPER_TABLE_II = {
    "mpc_only": {"collision_free_rate": 0.51, "peak_human_force_N_mean": 63.276, "intervening_force_s_mean": 5.934},
    "trust_safe_stop": {"collision_free_rate": 0.88, "peak_human_force_N_mean": 53.835,
                        "intervening_force_s_mean": 2.265},
}
# The paper's reading of Table II (trust_safe_stop against mpc_only): "37 % increase in the number of
# Collision-Free Successes", peak force "lowers by 14.9 %", intervening forces "shortens by 61.8 %".
PAPER_READING = {"success": "37 % more successes", "peak_human_force_N": "14.9 % lower peak force",
                 "intervening_force_s": "61.8 % shorter above 30 N"}
# Table II's rows: the column's key, its interval's key, its label and the digits it is printed with.
TABLE_II_ROWS = {"collision_free_rate": ("collision_free_ci95", "collision-free success", 2),
                 "peak_human_force_N_mean": ("peak_human_force_N_ci95", "mean peak human force, N", 1),
                 "intervening_force_s_mean": ("intervening_force_s_ci95", "mean time above 30 N, s", 2)}
# A paired difference's metric and the Table II column it differs.
PAIRED_METRICS = {"success": "collision_free_rate", "peak_human_force_N": "peak_human_force_N_mean",
                  "intervening_force_s": "intervening_force_s_mean"}
COLLISION_COLUMNS = ("trial", "policy", "obstacle", "known_by", "first_time_s", "max_penetration_m")
# Failures by kind: key -> (the table's column, what it counts); every trial of a configuration is the denominator.
FAILURE_KINDS = {
    "into_human_only": ("into human-only", "into an obstacle only the human knows"),
    "into_robot_only": ("into robot-only", "into an obstacle only the robot knows"),
    "into_both": ("into both-known", "into an obstacle both know"),
    "collision_unrecorded": ("into ?", "into an obstacle whose knower was not recorded (a study older "
                                       "than collisions.csv)"),
    "stalled": ("stalled", "stalled (no 2 cm of progress for simulation.stall_timeout_s)"),
    "stalled_free_way": ("of those, free way", "stalled with a free straight way to the target"),
    "time_limit": ("time limit", "out of time, not at the target"),
    "diverged": ("diverged", "diverged (more than 1 m out of the workspace)"),
    "error": ("error", "the simulation or the trial raised"),
}
_INTO = {"human": "into_human_only", "robot": "into_robot_only", "both": "into_both"}
_Z95 = 1.959963984540054


def wilson_interval(successes: int, n: int, z: float = _Z95):
    """95 % Wilson score interval of a binomial proportion."""
    if n == 0:
        return [None, None]
    p = successes / n
    denominator = 1 + z * z / n
    centre = (p + z * z / (2 * n)) / denominator
    half = z * math.sqrt(p * (1 - p) / n + z * z / (4 * n * n)) / denominator
    return [max(0.0, centre - half), min(1.0, centre + half)]


def newcombe_paired_interval(a, b, z: float = _Z95):
    """The difference of paired success rates, mean(b) - mean(a), and its 95 %
    Newcombe square-and-add interval (the module doc): ``a`` and ``b`` are
    the two outcomes (bool) of the same trials. Returns (difference, [low, high])."""
    a, b = np.asarray(a, bool), np.asarray(b, bool)
    n = len(a)
    if n == 0:
        return None, [None, None]
    both, only_a, only_b, neither = (int(np.sum(x)) for x in (a & b, a & ~b, ~a & b, ~a & ~b))
    pa, pb = (both + only_a) / n, (both + only_b) / n
    la, ua = wilson_interval(both + only_a, n, z)
    lb, ub = wilson_interval(both + only_b, n, z)
    margins = (both + only_a) * (only_b + neither) * (both + only_b) * (only_a + neither)
    cross = both * neither - only_a * only_b
    # The correlation of the two rates, corrected toward 0 by n/2 when positive (Newcombe's method 10).
    corrected = cross - n / 2 if cross > n / 2 else (cross if cross < 0 else 0.0)
    phi = corrected / math.sqrt(margins) if margins > 0 else 0.0
    d = pb - pa
    low = d - math.sqrt(max(0.0, (pb - lb) ** 2 - 2 * phi * (pb - lb) * (ua - pa) + (ua - pa) ** 2))
    high = d + math.sqrt(max(0.0, (ub - pb) ** 2 - 2 * phi * (ub - pb) * (pa - la) + (pa - la) ** 2))
    return d, [max(-1.0, low), min(1.0, high)]


def _bootstrap_mean_ci(values, rng, resamples: int = 2000):
    values = np.asarray(values, float)
    if len(values) == 0:
        return [None, None]
    means = rng.choice(values, size=(resamples, len(values))).mean(axis=1)
    return [float(np.percentile(means, 2.5)), float(np.percentile(means, 97.5))]


def paired_relative(a, b, rng, resamples: int = 2000) -> dict:
    """mean(b) / mean(a) - 1 over paired values, and its 95 % bootstrap
    interval with the pairs resampled together (None where mean(a) is 0)."""
    a, b = np.asarray(a, float), np.asarray(b, float)
    if len(a) == 0 or not a.mean() > 0:
        return {"mean": None, "ci95": [None, None]}
    index = rng.integers(0, len(a), size=(resamples, len(a)))
    denominators = a[index].mean(axis=1)
    ratios = np.where(denominators > 0, b[index].mean(axis=1) / np.where(denominators > 0, denominators, 1.0) - 1,
                      np.nan)
    return {"mean": float(b.mean() / a.mean() - 1),
            "ci95": [float(np.nanpercentile(ratios, 2.5)), float(np.nanpercentile(ratios, 97.5))]}


def _as_float(value):
    try:
        return float(value)
    except (TypeError, ValueError):
        return None


def _as_bool(value):
    return {"True": True, "False": False}.get(value)


# --------------------------------------------------------------------------
# collisions.csv: which obstacles each trial entered
# --------------------------------------------------------------------------

def collisions_path(results_csv) -> Path:
    """The collisions.csv beside a results.csv."""
    return Path(results_csv).with_name("collisions.csv")


def start_collisions(results_csv) -> None:
    """The collisions.csv beside a results.csv, with its header, if it is not there yet
    (a study in which nothing collides has one too)."""
    path = collisions_path(results_csv)
    if not path.exists():
        path.parent.mkdir(parents=True, exist_ok=True)
        path.write_text(",".join(COLLISION_COLUMNS) + "\n")


def append_collisions(results_csv, row: dict, summary: dict) -> None:
    """Append a finished trial's collisions (the summary's ``collisions``) to
    the collisions.csv beside its results.csv: before its results row, so
    that a trial in results.csv has its collisions on disk (a rerun after an
    interruption may repeat rows; readers keep one)."""
    for c in summary.get("collisions") or []:
        append_row(collisions_path(results_csv), {"trial": row["trial"], "policy": row["policy"], **c},
                   COLLISION_COLUMNS)


def read_collisions(path) -> dict:
    """(trial, policy) -> the set of who knew each obstacle entered."""
    kinds = collections.defaultdict(set)
    for r in read_rows(path):
        kinds[(r["trial"], r["policy"])].add(r["known_by"])
    return dict(kinds)


def failure_kinds(rows: list, collisions: dict) -> dict:
    """Failures by kind over ``rows`` (one configuration's; the module doc)."""
    counts = {"trials": len(rows), "successes": sum(_as_bool(r["success"]) is True for r in rows), "collided": 0,
              **dict.fromkeys(FAILURE_KINDS, 0)}
    for r in rows:
        if _as_bool(r.get("collision_free")) is False:
            counts["collided"] += 1
            kinds = collisions.get((r["trial"], r["policy"]), set())
            for kind in kinds:
                counts[_INTO[kind]] += 1
            if not kinds:
                counts["collision_unrecorded"] += 1
        end = r.get("end_reason") or ""
        if end == "stalled":
            counts["stalled"] += 1
            counts["stalled_free_way"] += _as_bool(r.get("stall_free_way")) is True
        if end == "time_limit" and _as_bool(r.get("reached_target")) is not True:
            counts["time_limit"] += 1
        if end == "diverged":
            counts["diverged"] += 1
        elif r.get("error"):
            counts["error"] += 1
    counts["failures"] = counts["trials"] - counts["successes"]
    counts["share_of_collisions_into_human_only"] = (counts["into_human_only"] / counts["collided"]
                                                     if counts["collided"] else None)
    return counts


# --------------------------------------------------------------------------
# The table
# --------------------------------------------------------------------------

def make_table(results_csv, policies, collisions_csv=None) -> dict:
    """The study's table (see the module doc); ``collisions_csv``: the
    collisions.csv beside ``results_csv`` unless given."""
    # In trial order: workers append rows as they finish, and the
    # bootstrap's resamples must not depend on which finished first.
    rows = sorted(read_rows(results_csv), key=lambda r: (r["trial"], r["policy"]))
    collisions = read_collisions(collisions_csv or collisions_path(results_csv))
    rng = np.random.default_rng(0)
    extra = np.random.default_rng(1)  # the intervals added later: the earlier ones stay as they were
    table = {"policies": {}, "paired": {}, "paper": PAPER_TABLE_II, "failures": {}}
    by_policy = {p: {r["trial"]: r for r in rows if r["policy"] == p} for p in policies}
    for policy, trials in by_policy.items():
        ok = [r for r in trials.values() if not r["error"]]
        success = sum(_as_bool(r["success"]) is True for r in ok)
        peak = [v for v in (_as_float(r["peak_human_force_N"]) for r in ok) if v is not None]
        intervening = [v for v in (_as_float(r["intervening_force_s"]) for r in ok) if v is not None]
        reach = [_as_bool(r["reached_target"]) is True for r in ok]
        ttt = [v for v in (_as_float(r["time_to_target_s"]) for r in ok) if v is not None]
        table["policies"][policy] = {
            "trials": len(trials), "failed": len(trials) - len(ok),
            "collision_free_rate": success / len(ok) if ok else None,
            "collision_free_ci95": wilson_interval(success, len(ok)),
            "reached_target_rate": float(np.mean(reach)) if reach else None,
            "peak_human_force_N_mean": float(np.mean(peak)) if peak else None,
            "peak_human_force_N_ci95": _bootstrap_mean_ci(peak, rng),
            "intervening_force_s_mean": float(np.mean(intervening)) if intervening else None,
            "intervening_force_s_ci95": _bootstrap_mean_ci(intervening, rng),
            "time_to_target_s_mean": float(np.mean(ttt)) if ttt else None,
            "stalls_by_cause": dict(collections.Counter(r.get("stall_cause") or "unrecorded"
                                                        for r in ok if r["end_reason"] == "stalled")),
            "stalls_with_free_way": sum(_as_bool(r.get("stall_free_way")) is True
                                        for r in ok if r["end_reason"] == "stalled"),
            "collision_free_rate_all": success / len(trials) if trials else None,
            "collision_free_all_ci95": wilson_interval(success, len(trials)),
        }
        table["failures"][policy] = failure_kinds(list(trials.values()), collisions)
    for i, a in enumerate(policies):
        for b in policies[i + 1:]:
            table["paired"][f"{b} - {a}"] = _paired(by_policy[a], by_policy[b], a, b, rng, extra)
    return table


def _paired(rows_a: dict, rows_b: dict, a: str, b: str, rng, extra) -> dict:
    common = [t for t in rows_a if t in rows_b and not rows_a[t]["error"] and not rows_b[t]["error"]]
    diff = {}
    for key, convert in (("success", lambda v: float(_as_bool(v) is True)),
                         ("peak_human_force_N", _as_float), ("intervening_force_s", _as_float)):
        pairs = [(convert(rows_a[t][key]), convert(rows_b[t][key])) for t in common]
        pairs = [(x, y) for x, y in pairs if x is not None and y is not None]
        d = [y - x for x, y in pairs]
        diff[key] = {"mean": float(np.mean(d)) if d else None, "ci95": _bootstrap_mean_ci(d, rng)}
    for key in ("peak_human_force_N", "intervening_force_s"):
        pairs = [(_as_float(rows_a[t][key]), _as_float(rows_b[t][key])) for t in common]
        pairs = np.array([p for p in pairs if None not in p], float).reshape(-1, 2)
        diff[key]["relative"] = paired_relative(pairs[:, 0], pairs[:, 1], extra)
    success = [(_as_bool(rows_a[t]["success"]) is True, _as_bool(rows_b[t]["success"]) is True) for t in common]
    diff["success"]["ci95_newcombe"] = newcombe_paired_interval(*zip(*success))[1] if success else [None, None]
    every = [t for t in rows_a if t in rows_b]
    mean, ci = newcombe_paired_interval([_as_bool(rows_a[t]["success"]) is True for t in every],
                                        [_as_bool(rows_b[t]["success"]) is True for t in every])
    entry = {"trials": len(common), **diff,
             "success_all": {"trials": len(every), "mean": mean, "ci95_newcombe": ci}}
    if a in PAPER_TABLE_II and b in PAPER_TABLE_II:
        pa, pb = PAPER_TABLE_II[a], PAPER_TABLE_II[b]
        entry["paper"] = {key: {"mean": pb[column] - pa[column],
                                "relative": None if key == "success" else pb[column] / pa[column] - 1}
                          for key, column in PAIRED_METRICS.items()}
    return entry


def against_paper(table: dict) -> dict:
    """For each configuration of the table that is a column of Table II, each
    row's paper value, the table's value and interval, the miss (value -
    paper) and whether the paper's value lies inside the interval."""
    out = {}
    for policy, row in table["policies"].items():
        if policy not in PAPER_TABLE_II:
            continue
        out[policy] = {}
        for key, (ci_key, _, _) in TABLE_II_ROWS.items():
            paper, value, (low, high) = PAPER_TABLE_II[policy][key], row[key], row[ci_key]
            out[policy][key] = {"paper": paper, "value": value, "ci95": [low, high],
                                "miss": None if value is None else value - paper,
                                "inside": bool(low is not None and low <= paper <= high)}
    return out


def against_paper_markdown(table: dict, roles: dict | None = None) -> list:
    """:func:`against_paper` as markdown lines; ``roles``: a word per
    configuration (fitted, predicted)."""
    lines = ["| configuration | metric | paper | measured (95 % CI) | miss | paper inside |",
             "| --- | --- | --- | --- | --- | --- |"]
    for policy, rows in against_paper(table).items():
        name = f"{policy} ({roles[policy]})" if roles and policy in roles else policy
        for key, r in rows.items():
            _, label, digits = TABLE_II_ROWS[key]
            lines.append(f"| {name} | {label} | {_fmt(r['paper'], digits)} | {_fmt(r['value'], digits)} "
                         f"{_fmt(r['ci95'], digits)} | {_fmt(r['miss'], digits, True)} | "
                         f"{'yes' if r['inside'] else 'no'} |")
    return lines


# --------------------------------------------------------------------------
# Markdown
# --------------------------------------------------------------------------

def _fmt(value, digits=3, sign=False):
    if value is None:
        return "–"
    if isinstance(value, list):
        return f"[{_fmt(value[0], digits, sign)}, {_fmt(value[1], digits, sign)}]"
    return f"{value:+.{digits}f}" if sign else f"{value:.{digits}f}"


def _percent(value):
    if isinstance(value, list):
        return f"[{_percent(value[0])}, {_percent(value[1])}]"
    return "–" if value is None else f"{100 * value:+.1f} %"


def table_markdown(table: dict) -> str:
    lines = ["| policy | trials | failed | collision-free success (95 % CI) | reached target | "
             "peak human force N (95 % CI) | force > 30 N, s (95 % CI) | time to target s | paper: success, peak N, > 30 N s |",
             "| --- | --- | --- | --- | --- | --- | --- | --- | --- |"]
    for policy, row in table["policies"].items():
        paper = table["paper"].get(policy)
        paper_text = (f"{paper['collision_free_rate']:.2f}, {paper['peak_human_force_N_mean']:.1f}, "
                      f"{paper['intervening_force_s_mean']:.2f}") if paper else "–"
        lines.append(f"| {policy} | {row['trials']} | {row['failed']} | {_fmt(row['collision_free_rate'], 2)} "
                     f"{_fmt(row['collision_free_ci95'], 2)} | {_fmt(row['reached_target_rate'], 2)} | "
                     f"{_fmt(row['peak_human_force_N_mean'], 1)} {_fmt(row['peak_human_force_N_ci95'], 1)} | "
                     f"{_fmt(row['intervening_force_s_mean'], 2)} {_fmt(row['intervening_force_s_ci95'], 2)} | "
                     f"{_fmt(row['time_to_target_s_mean'], 1)} | {paper_text} |")
    lines += ["", "Success, peak force and time above 30 N are over the trials without an error (`failed`: "
              "diverged or raised; see *Failures by kind*). Over every trial, a failed one counted as no success:", "",
              "| policy | successes | trials | collision-free success (95 % CI) |", "| --- | --- | --- | --- |"]
    for policy, row in table["policies"].items():
        failures = table.get("failures", {}).get(policy, {})
        lines.append(f"| {policy} | {failures.get('successes', '–')} | {row['trials']} | "
                     f"{_fmt(row.get('collision_free_rate_all'), 2)} {_fmt(row.get('collision_free_all_ci95'), 2)} |")
    lines += ["", "Stalls by cause (diagrams/metrics.py:stall_cause):", "",
              "| policy | " + " | ".join(STALL_CAUSES) + " | of all these, with a free way to the target |",
              "| --- |" + " --- |" * (len(STALL_CAUSES) + 1)]
    for policy, row in table["policies"].items():
        causes = row.get("stalls_by_cause", {})
        lines.append(f"| {policy} | " + " | ".join(str(causes.get(c, 0)) for c in STALL_CAUSES)
                     + f" | {row.get('stalls_with_free_way', '–')} |")
    lines += failures_markdown(table) + paired_markdown(table)
    return "\n".join(lines) + "\n"


def failures_markdown(table: dict) -> list:
    """The failures by kind, as markdown lines."""
    if not table.get("failures"):
        return []
    lines = ["", "Failures by kind, over every trial of a configuration. A trial counts under each kind it shows: "
             "one into obstacles of two kinds counts in each, one that collided and then stalled in both; "
             "the last column is the share of the collided trials that entered an obstacle only the human knows.",
             "", "| policy | trials | not a success | collided | "
             + " | ".join(label for label, _ in FAILURE_KINDS.values()) + " | human-only share |",
             "| --- |" + " --- |" * (len(FAILURE_KINDS) + 4)]
    for policy, f in table["failures"].items():
        lines.append(f"| {policy} | {f['trials']} | {f['failures']} | {f['collided']} | "
                     + " | ".join(str(f[k]) for k in FAILURE_KINDS)
                     + f" | {_fmt(f['share_of_collisions_into_human_only'], 2)} |")
    return lines + [""] + [f"* {label}: {what}" for label, what in FAILURE_KINDS.values()]


def paired_markdown(table: dict) -> list:
    """The paired differences (B - A on the same trials) beside the paper's, as markdown lines."""
    lines = ["", "Paired differences (B - A on the same scenarios and people; over the trials both ran without "
             "an error unless said): success with Newcombe's interval (and the paired bootstrap's), forces and "
             "times with a paired bootstrap; relative: mean B / mean A - 1.", "",
             "| difference | metric | pairs | this study (95 % CI) | relative (95 % CI) | paper |",
             "| --- | --- | --- | --- | --- | --- |"]
    for name, d in table["paired"].items():
        paper = d.get("paper", {})
        s = d["success"]
        reading = " (" + PAPER_READING["success"] + ")" if paper and name == "trust_safe_stop - mpc_only" else ""
        lines.append(f"| {name} | success | {d['trials']} | {_fmt(s['mean'], 2, True)} "
                     f"{_fmt(s.get('ci95_newcombe'), 2, True)} (bootstrap {_fmt(s['ci95'], 2, True)}) | – | "
                     f"{_fmt(paper['success']['mean'], 2, True) + reading if paper else '–'} |")
        every = d.get("success_all")
        if every:
            lines.append(f"| {name} | success, a failed trial as none | {every['trials']} | "
                         f"{_fmt(every['mean'], 2, True)} {_fmt(every['ci95_newcombe'], 2, True)} | – | "
                         f"{_fmt(paper['success']['mean'], 2, True) if paper else '–'} |")
        for key, label, digits, unit in (("peak_human_force_N", "peak human force", 1, "N"),
                                         ("intervening_force_s", "time above 30 N", 2, "s")):
            m = d[key]
            relative = m.get("relative") or {"mean": None, "ci95": [None, None]}
            paper_text = "–"
            if paper:
                paper_text = f"{_fmt(paper[key]['mean'], digits, True)} {unit} ({_percent(paper[key]['relative'])})"
                if name == "trust_safe_stop - mpc_only":
                    paper_text += f": {PAPER_READING[key]}"
            lines.append(f"| {name} | {label}, {unit} | {d['trials']} | {_fmt(m['mean'], digits, True)} "
                         f"{_fmt(m['ci95'], digits, True)} | {_percent(relative['mean'])} "
                         f"{_percent(relative['ci95'])} | {paper_text} |")
    return lines
