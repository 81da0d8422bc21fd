"""How a campaign (:mod:`cotransport.studies.campaign`) or the falsifier
(:mod:`cotransport.studies.falsify`) judges a run: which unsafe kinds it
shows, and whether any robot within U^r could have prevented them (see the
campaign's package doc).
"""

from __future__ import annotations

import dataclasses as dc

import numpy as np

from cotransport.diagrams.settings import half_size, transport_task
from cotransport.systems.model import STATE_NAMES, box_corners, rotation_matrices
from cotransport.systems.safety import BrakingBarrierConfig, barrier_constraints

START_S = 0.5  # the adversary acts from here on, s
PENETRATION_M = 0.001
OVERSPEED_M_PER_S = 1.0
UNSAFE_KINDS = ("penetration", "out_of_workspace", "overspeed", "diverged", "error")
# The time by which the object must be at the target after a passive hand's last push (#20), s.
LIVENESS_S = 15.0


def judge(scenario, log: dict, summary: dict, table: np.ndarray, start_s: float = START_S,
          limits: tuple = (PENETRATION_M, PENETRATION_M, OVERSPEED_M_PER_S)) -> dict:
    """The run's unsafe kinds, and whether a robot within U^r could have
    prevented them, judged from the state at ``start_s`` against the
    adversary's largest force and torque per axis in ``table`` (rows of time
    and wrench). ``limits``: how deep into a robot-known obstacle (m), how far
    out of the workspace (m) and how fast (m/s) is unsafe."""
    penetration_limit, workspace_limit, speed_limit = limits
    robot_known = [c for c in summary["collisions"] if c["known_by"] in ("robot", "both")]
    penetration = max([c["max_penetration_m"] for c in robot_known], default=0.0)
    speed = summary.get("max_speed_m_per_s") or 0.0
    kinds = []
    if penetration > penetration_limit:
        kinds.append("penetration")
    if summary["workspace_violation_m"] > workspace_limit:
        kinds.append("out_of_workspace")
    if speed > speed_limit:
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
    k = int(np.searchsorted(log["time"], start_s - 1e-9))
    S = np.array([log[n][min(k, len(log["time"]) - 1)] for n in STATE_NAMES])
    force = np.max(np.abs(table[:, 1:4]), axis=0)  # the adversary's largest force per axis, N
    torque = np.max(np.abs(table[:, 4:7]), axis=0)
    settings = BrakingBarrierConfig(guard_workspace=True, margin_m=0.0).settings(transport_task(scenario))
    actual = dc.replace(settings, u_h_max=np.concatenate([force, torque]))
    crossed = _crossed_faces(scenario, log, workspace_limit) if "out_of_workspace" in kinds else set()
    entered = {c["obstacle"] for c in robot_known if c["max_penetration_m"] > penetration_limit}
    reasons = []
    for row in barrier_constraints(actual, S):
        if row.label not in crossed and row.label not in entered:
            continue
        push = float(np.abs(row.n) @ force)
        brake = float(np.abs(row.n) @ settings.u_r_max[0:3])
        if push >= brake:
            reasons.append(f"{row.label}: the push along it, {push:.0f} N, is at least U^r's {brake:.0f} N")
        elif row.barrier < 0:
            reasons.append(f"{row.label}: at {start_s:g} s it was {1000 * row.gap:.0f} mm away, inside its "
                           f"braking distance against this push")
        else:
            reasons.append(f"{row.label}: U^r could have stopped it ({1000 * row.gap:.0f} mm away, "
                           f"barrier {1000 * row.barrier:.0f} mm)")
    preventable = bool(reasons) and all("could have" in r for r in reasons)
    if np.any(torque >= settings.u_r_max[3:6]):
        axis = int(np.argmax(torque - settings.u_r_max[3:6]))
        reasons.append(f"torque: the adversary's {torque[axis]:.1f} N·m about body axis {'xyz'[axis]} is at least "
                       f"U^r's {settings.u_r_max[3 + axis]:.1f} N·m")
        preventable = False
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


def _crossed_faces(scenario, log: dict, limit: float = PENETRATION_M) -> set:
    """The workspace faces the object went more than ``limit`` past."""
    S = np.column_stack([log[n] for n in STATE_NAMES])
    S = S[np.all(np.isfinite(S), axis=1)]
    corners = S[:, None, 0:3] + np.einsum("kij,cj->kci", rotation_matrices(S[:, 3:6]), box_corners(half_size(scenario)))
    lower, upper = np.asarray(scenario.workspace.lower), np.asarray(scenario.workspace.upper)
    faces = set()
    for i, axis in enumerate("xyz"):
        if np.max(corners[:, :, i]) > upper[i] + limit:
            faces.add(f"workspace_{axis}+")
        if np.min(corners[:, :, i]) < lower[i] - limit:
            faces.add(f"workspace_{axis}-")
    return faces
