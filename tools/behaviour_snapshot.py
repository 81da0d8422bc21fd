"""Snapshot the behaviour of the shipped scenarios, to compare before and after a change.

    python tools/behaviour_snapshot.py write FILE      # run and save the summaries
    python tools/behaviour_snapshot.py compare FILE    # run again and compare with FILE
    python tools/behaviour_snapshot.py compare FILE KEY=VALUE ...   # with overrides on every run

Runs each shipped scenario under the policies the README reproduces, with the
MPC's wall-clock budget off (so that the result does not depend on the
machine's load), and keeps every summary field except wall-clock timings.
Numbers are compared at the precision the README and the summaries print
(6 significant digits). Exit code 1 on any difference.
"""

from __future__ import annotations

import json
import math
import sys

RUNS = [  # (scenario, overrides)
    ("default", {}),
    ("fig3_box_known_to_human", {"controller.policy": "mpc_only"}),
    ("fig3_box_known_to_human", {"controller.policy": "trust_safe_stop"}),
    ("fig3_box_known_to_human", {"controller.policy": "mpc_only", "human.model.obstacle_reaction": "khatib"}),
    ("fig3_box_known_to_human", {"controller.policy": "trust_safe_stop", "human.model.obstacle_reaction": "khatib"}),
    ("fig4_wall_unknown_to_human", {"controller.policy": "trust"}),
    ("fig4_wall_unknown_to_human", {"controller.policy": "trust_safe_stop"}),
    ("fig4_wall_unknown_to_human", {"controller.policy": "trust_safe_stop_io"}),
]
TIMING_KEYS = {"wall_time_s", "update_ms_p50", "update_ms_p99", "update_ms_max"}


def _strip(value):
    if isinstance(value, dict):
        return {k: _strip(v) for k, v in value.items() if k not in TIMING_KEYS}
    if isinstance(value, list):
        return [_strip(v) for v in value]
    if isinstance(value, float):
        return float(f"{value:.6g}") if math.isfinite(value) else str(value)
    return value


def snapshot(extra_overrides: dict | None = None) -> dict:
    from cotransport.diagrams.run import simulate
    from cotransport.diagrams.scenario import load_scenario, shipped_scenario
    out = {}
    for name, overrides in RUNS:
        key = name + "".join(f" {k}={v}" for k, v in sorted(overrides.items()))
        overrides = {**overrides, **(extra_overrides or {})}
        scenario = load_scenario(shipped_scenario(name), check_reach=False, **overrides)
        scenario.controller.mpc.solve_time_budget_s = math.inf
        out[key] = _strip(simulate(scenario, duration_s=30.0).summary)
        print(key, out[key]["end_reason"], out[key].get("time_to_target_s"), flush=True)
    return out


def _differences(a, b, path=""):
    """Every value that differs, and every key the 'after' side lost; keys it
    gained (new summary fields) are not differences."""
    if isinstance(a, dict) and isinstance(b, dict):
        for k in sorted(set(a) | set(b)):
            if k not in b:
                yield f"{path}.{k}: missing after"
            elif k in a:
                yield from _differences(a[k], b[k], f"{path}.{k}")
    elif isinstance(a, list) and isinstance(b, list) and len(a) == len(b):
        for i, (x, y) in enumerate(zip(a, b)):
            yield from _differences(x, y, f"{path}[{i}]")
    elif a != b:
        yield f"{path}: {a!r} before, {b!r} after"


def main(argv) -> int:
    if len(argv) < 2 or argv[0] not in ("write", "compare"):
        print(__doc__)
        return 2
    extra = dict(item.split("=", 1) for item in argv[2:])
    result = snapshot(extra)
    if argv[0] == "write":
        with open(argv[1], "w") as f:
            json.dump(result, f, indent=1, sort_keys=True)
        return 0
    with open(argv[1]) as f:
        before = json.load(f)
    differences = list(_differences(before, result))
    for line in differences:
        print(line)
    print(f"{len(result)} runs compared, {len(differences)} differences")
    return 1 if differences else 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
