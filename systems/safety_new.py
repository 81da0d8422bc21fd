"""The certified filter's decision (draft; becomes systems/safety.py)."""

from __future__ import annotations

import dataclasses as dc
import math

import numpy as np
from pydrake.common.containers import namedview
from pydrake.common.value import Value
from pydrake.systems.framework import LeafSystem, ValueProducer

from cotransport.systems.certificate import (Axes, Certificate, Geometry, action_box, axis_state,
                                             certificate_slacks, constraint_rows, fresh_certificate, holds,
                                             make_axes, planned_motion)
from cotransport.systems.rotations import rotation_matrix_WB
from cotransport.systems import safety_kernels as kernels

SAFETY_STATUS_NAMES = ("active", "min_barrier_m", "binding_constraint", "feasible", "speed_capped",
                       "correction_N", "preventable", "fresh")
SafetyStatus = namedview("SafetyStatus", SAFETY_STATUS_NAMES)
# A certificate may fail its checks by this much and still count (rounding), m, rad.
_TOLERANCE = 1e-9


@dc.dataclass(frozen=True)
class FilterSettings:
    axes: Axes
    geometry: Geometry
    mass: float
    inertia: np.ndarray  # (3,)
    gravity_W: np.ndarray  # (3,)
    u_r_max: np.ndarray  # (6,)
    u_h_max: np.ndarray  # (6,)
    phi_max: float
    time_step: float


def filter_settings(s, phi_max: float = 0.015) -> FilterSettings:
    """From the old BarrierSettings (draft glue)."""
    boxes = s.boxes
    geometry = Geometry(
        box_centres=np.array([o.center for o in boxes]).reshape(-1, 3),
        box_halves=np.array([o.half_size for o in boxes]).reshape(-1, 3),
        wall_points=np.array([o.point for o in s.walls]).reshape(-1, 3),
        wall_normals=np.array([o.normal for o in s.walls]).reshape(-1, 3),
        workspace_lower=s.workspace_lower, workspace_upper=s.workspace_upper, margin=s.margin,
        half_size=np.asarray(s.half_size, float))
    axes = make_axes(s.mass, s.inertia_diagonal, s.gravity_W, s.u_r_max, s.u_h_max, s.time_step, s.max_speed,
                     s.max_angular_speed, phi_max)
    return FilterSettings(axes, geometry, s.mass, np.asarray(s.inertia_diagonal, float),
                          np.asarray(s.gravity_W, float), np.asarray(s.u_r_max, float), np.asarray(s.u_h_max, float),
                          phi_max, s.time_step)


@dc.dataclass(frozen=True)
class Decision:
    wrench: np.ndarray  # (6,) the robot's
    status: np.ndarray  # SafetyStatus
    certificate: Certificate | None


def _to_acceleration(settings: FilterSettings, wrench) -> np.ndarray:
    return np.concatenate([wrench[0:3] / settings.mass + settings.gravity_W, wrench[3:6] / settings.inertia])


def _to_wrench(settings: FilterSettings, a) -> np.ndarray:
    return np.concatenate([settings.mass * (a[0:3] - settings.gravity_W), settings.inertia * a[3:6]])


def _evaluate(settings: FilterSettings, certificate: Certificate, S, R, a_nominal):
    """(action, cost, lo, hi, position, rates) under a certificate, or None
    if it is not free or does not hold the object."""
    position, rates = axis_state(S, R, certificate.R_ref)
    if not holds(settings.axes, certificate, position, rates, settings.phi_max, _TOLERANCE):
        return None
    if np.any(certificate_slacks(settings.geometry, certificate) < -_TOLERANCE):
        return None
    lo, hi = action_box(settings.axes, certificate, position, rates)
    hi = np.maximum(hi, lo)  # rounding at a barrier's boundary (a single point)
    a = np.clip(a_nominal, lo, hi)
    scale = settings.axes.hi - settings.axes.lo
    return a, float(np.sum(((a - a_nominal) / scale) ** 2)), lo, hi, position, rates


def _physical_margin(settings: FilterSettings, certificate: Certificate, position, rates) -> float:
    """The smallest gap left beyond the margin after the worst-case stop on
    every axis, over every constraint of the certificate, m."""
    axes = settings.axes
    b_U, b_L = axes.brake
    up = position[0:3] + np.maximum(rates[0:3], 0.0) ** 2 / (2 * b_U[0:3])
    down = position[0:3] - np.maximum(-rates[0:3], 0.0) ** 2 / (2 * b_L[0:3])
    reach = dc.replace(certificate, lower=down, upper=up)
    slacks = certificate_slacks(settings.geometry, reach)
    return float(np.min(slacks)) if len(slacks) else math.inf


def preventable(settings: FilterSettings, S, R) -> bool:
    """False where no robot within U^r could keep the object out of a
    half-space the robot knows (a workspace face or a wall) against a human
    pushing toward it at the worst corner of U^h, or the human out-pushes
    the robot along an axis (docs/safety.md); True otherwise."""
    axes = settings.axes
    if not np.all(axes.certified()[0:3]):
        return False
    g = settings.geometry
    L, bound = constraint_rows(dc.replace(g, margin=0.0), np.zeros((0, 3)))
    if not len(L):
        return True
    occupied = L @ S[0:3] + np.abs(L @ R) @ g.half_size
    gap = bound - occupied
    v = R @ S[6:9]
    approach = L @ v
    Fr, Fh = settings.u_r_max[0:3], settings.u_h_max[0:3]
    brake = (np.abs(L) @ (Fr - Fh) - settings.mass * (L @ settings.gravity_W)) / settings.mass
    for gap_c, approach_c, brake_c in zip(gap, approach, brake):
        if gap_c < 0 or brake_c <= 0:
            return False  # already through, or the human out-pushes the robot toward it
        if approach_c > 0 and gap_c < approach_c ** 2 / (2 * brake_c):
            return False  # the full brake against the worst push does not stop in time
    return True


def _fallback(settings: FilterSettings, S, R) -> np.ndarray:
    """Outside every certificate: brake each axis toward rest as hard as U^r allows."""
    axes = settings.axes
    rates = np.concatenate([R @ S[6:9], S[9:12]])
    a = np.clip(-rates / settings.time_step, axes.lo, axes.hi)
    return a


def decide(settings: FilterSettings, S, nominal, previous: Certificate | None) -> Decision:
    """The filtered wrench for state S and the policy's wrench, and the
    certificate it keeps (see the module doc)."""
    nominal = np.where(np.isfinite(nominal), nominal, 0.0)
    nominal = np.clip(nominal, -settings.u_r_max, settings.u_r_max)
    R = rotation_matrix_WB(S[3:6])
    a_nominal = _to_acceleration(settings, nominal)
    motion = planned_motion(R @ S[6:9], a_nominal)
    fresh = fresh_certificate(settings.axes, settings.geometry, S, R, motion, settings.phi_max,
                              None if previous is None else previous.separations)
    best, chosen, is_fresh = None, None, False
    for candidate, kind in ((fresh, True), (previous, False)):
        if candidate is None:
            continue
        result = _evaluate(settings, candidate, S, R, a_nominal)
        if result is not None and (best is None or result[1] < best[1] - 1e-12):
            best, chosen, is_fresh = result, candidate, kind
    if best is None:
        a = _fallback(settings, S, R)
        wrench = _to_wrench(settings, a)
        status = np.array([1.0, -math.inf, -1, 0.0, 0.0, float(np.linalg.norm(wrench[0:3] - nominal[0:3])),
                           float(preventable(settings, S, R)), 0.0])
        return Decision(wrench, status, previous)
    a, _, lo, hi, position, rates = best
    wrench = np.clip(_to_wrench(settings, a), -settings.u_r_max, settings.u_r_max)
    change = np.abs(a - a_nominal)
    speed_bound_hi = (settings.axes.speed - rates) / settings.time_step - settings.axes.delta
    speed_capped = bool(np.any(np.isclose(hi[0:3], speed_bound_hi[0:3]) & (a_nominal[0:3] > hi[0:3])))
    status = np.array([float(np.any(change > 1e-9)), _physical_margin(settings, chosen, position, rates),
                       float(np.argmax(change)) if np.any(change > 1e-9) else -1.0, 1.0, float(speed_capped),
                       float(np.linalg.norm(wrench[0:3] - nominal[0:3])), 1.0, float(is_fresh)])
    return Decision(wrench, status, chosen)


_LOOKAHEAD_S = 0.3


def decide_compiled(settings: FilterSettings, S, nominal, previous: Certificate | None) -> Decision:
    """:func:`decide` through the compiled kernel."""
    a, g = settings.axes, settings.geometry
    k = len(g.box_centres)
    if previous is None:
        prev = (np.zeros((2, 3)), np.eye(3), np.zeros((2, 3)), np.zeros((k, 3)), False)
    else:
        prev = (np.array([previous.lower, previous.upper]), previous.R_ref,
                np.array([previous.phi_lower, previous.phi_upper]), previous.separations, True)
    guard = g.workspace_lower is not None
    wrench, status, box, R_ref, phi, sep, has = kernels.decide(
        np.asarray(S, float), np.asarray(nominal, float), *prev, a.lo, a.hi, a.delta, a.speed, a.min_width,
        a.time_step, settings.phi_max, settings.mass, settings.inertia, settings.gravity_W, settings.u_r_max,
        settings.u_h_max, g.workspace_lower if guard else np.zeros(3), g.workspace_upper if guard else np.zeros(3),
        guard, g.wall_points, g.wall_normals, g.box_centres, g.box_halves, g.margin, g.half_size, g.corner_radii,
        _LOOKAHEAD_S)
    certificate = Certificate(box[0].copy(), box[1].copy(), R_ref.copy(), phi[0].copy(), phi[1].copy(),
                              sep.copy()) if has else None
    return Decision(wrench, status, certificate)


def pack(certificate: Certificate | None, boxes: int) -> np.ndarray:
    """The certificate as the filter's discrete state: [held, lower, upper,
    R_ref (row-major), phi_lower, phi_upper, separations]."""
    if certificate is None:
        out = np.zeros(22 + 3 * boxes)
        out[7:16] = np.eye(3).ravel()
        return out
    return np.concatenate([[1.0], certificate.lower, certificate.upper, certificate.R_ref.ravel(),
                           certificate.phi_lower, certificate.phi_upper, certificate.separations.ravel()])


def unpack(x: np.ndarray, boxes: int) -> Certificate | None:
    if x[0] < 0.5:
        return None
    return Certificate(x[1:4].copy(), x[4:7].copy(), x[7:16].reshape(3, 3).copy(), x[16:19].copy(),
                       x[19:22].copy(), x[22:22 + 3 * boxes].reshape(boxes, 3).copy())


class CertifiedSafetyFilter(LeafSystem):
    """Input ports: object_state (12, held at the filter's period),
    nominal_robot_wrench (6). Output ports: robot_wrench (6), status.
    Memory (discrete state): the certificate kept, updated at the filter's
    period with the decision taken on the inputs held since the last tick."""

    def __init__(self, settings: FilterSettings):
        super().__init__()
        self._settings = settings
        self._boxes = len(settings.geometry.box_centres)
        self._state_port = self.DeclareVectorInputPort("object_state", 12)
        self._nominal_port = self.DeclareVectorInputPort("nominal_robot_wrench", 6)
        self._memory = self.DeclareDiscreteState(pack(None, self._boxes))
        self._decision = self.DeclareCacheEntry(
            "decision", ValueProducer(allocate=Value(Decision(np.zeros(6), np.zeros(len(SAFETY_STATUS_NAMES)), None)).Clone,
                                      calc=lambda c, v: v.set_value(self._decide(c))),
            {self.all_input_ports_ticket(), self.discrete_state_ticket(self._memory)})
        decided = {self._decision.ticket()}
        self.DeclareVectorOutputPort("robot_wrench", 6, lambda c, o: o.SetFromVector(self._decision.Eval(c).wrench),
                                     prerequisites_of_calc=decided)
        self.DeclareVectorOutputPort("status", len(SAFETY_STATUS_NAMES),
                                     lambda c, o: o.SetFromVector(self._decision.Eval(c).status),
                                     prerequisites_of_calc=decided)
        self.DeclarePeriodicDiscreteUpdateEvent(settings.time_step, 0.0, self._remember)

    @property
    def settings(self) -> FilterSettings:
        return self._settings

    def _decide(self, context) -> Decision:
        previous = unpack(context.get_discrete_state(self._memory).get_value(), self._boxes)
        return decide_compiled(self._settings, self._state_port.Eval(context), self._nominal_port.Eval(context),
                               previous)

    def _remember(self, context, discrete_state):
        if context.get_time() <= 0.0:
            return
        discrete_state.set_value(self._memory, pack(self._decision.Eval(context).certificate, self._boxes))
