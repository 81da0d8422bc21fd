"""The safety layer's certificate: a region the object provably never leaves,
and that is free of everything the robot knows.

A :class:`Certificate` is a box Π of positions of the object's centre (world
axes, m) and a corridor Φ of attitudes about a reference R_ref (the body-axis
rotation vector φ = Log(R_ref' R), rad). It is *free* when the object, with
its centre anywhere in Π and any attitude in Φ, keeps ``margin`` from every
robot-known box and wall and stays inside the workspace (checked on one
separating direction per box, :func:`certificate_slacks`). It *holds* the
object when, on each of the six axes, the state is inside the corridor with
both barriers >= 0 (:mod:`cotransport.systems.safety.corridor`) and the corridor is
at least the minimum width wide. A free certificate that holds the object
keeps holding it for ever against any human wrench in U^h if the robot
applies, every period, an action inside the axes' intervals
(:func:`action_box`); ``docs/safety.md`` states the assumptions and the proof.

The filter (:mod:`cotransport.systems.safety.filter`) keeps the certificate of the
last period and builds a fresh one around the object's reach each period;
of those that are free and hold the object it enforces the one that changes
the policy's wrench least. Its period is one compiled kernel
(:mod:`cotransport.systems.safety.kernels`), tested against a numpy
reference in ``tests/safety_reference.py``.
"""

from __future__ import annotations

import dataclasses as dc
import math

import numpy as np

from cotransport.systems.safety.certificate_kernels import ROW_BUFFER, SPEED_BUFFER
from cotransport.systems.safety.corridor import corridor_min_width, min_speed_bound


@dc.dataclass(frozen=True)
class Axes:
    """The six one-axis problems (three world axes of the centre, three body
    axes of the attitude), in acceleration units: x'' = a + d, a in [lo, hi],
    |d| <= delta, |x'| <= speed, corridors at least ``min_width`` wide."""

    lo: np.ndarray  # (6,) m/s², rad/s²
    hi: np.ndarray  # (6,)
    delta: np.ndarray  # (6,)
    speed: np.ndarray  # (6,) m/s, rad/s
    min_width: np.ndarray  # (6,) m, rad
    time_step_s: float  # the filter's period, s

    @property
    def brake(self) -> tuple:
        """(b_U, b_L): the braking deceleration toward each face, (6,) each."""
        return -self.lo - self.delta, self.hi - self.delta

    def certified(self) -> np.ndarray:
        """Per axis, whether the robot out-brakes the disturbance both ways."""
        b_U, b_L = self.brake
        return (b_U > 0) & (b_L > 0) & np.isfinite(self.min_width)


@dc.dataclass(frozen=True)
class Geometry:
    """What is to be kept out of, W frame: robot-known boxes (centres,
    half-sizes), walls (points, unit normals into the wall), the workspace
    (None: not guarded), the margin, and the object's half-size and the
    distance of its corners from each body axis (rotation allowance)."""

    box_centres: np.ndarray  # (k, 3)
    box_halves: np.ndarray  # (k, 3)
    wall_points: np.ndarray  # (w, 3)
    wall_normals: np.ndarray  # (w, 3)
    workspace_lower: np.ndarray | None
    workspace_upper: np.ndarray | None
    margin: float
    half_size: np.ndarray  # (3,)

    @property
    def corner_radii(self) -> np.ndarray:
        """r_j: the largest distance of the object's points from body axis j, m."""
        a = self.half_size
        return np.sqrt(np.array([a[1] ** 2 + a[2] ** 2, a[0] ** 2 + a[2] ** 2, a[0] ** 2 + a[1] ** 2]))


@dc.dataclass(frozen=True)
class Certificate:
    lower: np.ndarray  # (3,) Π, the centre's corridor, W, m
    upper: np.ndarray
    R_ref: np.ndarray  # (3, 3) the reference attitude R_WB
    phi_lower: np.ndarray  # (3,) Φ, the rotation vector's corridor about R_ref, body axes, rad
    phi_upper: np.ndarray
    separations: np.ndarray  # (k, 3): per box, the unit direction (W) from the object toward it

    def corridors(self) -> tuple:
        """(lower, upper) of all six axes: the centre's, then the attitude's."""
        return (np.concatenate([self.lower, self.phi_lower]), np.concatenate([self.upper, self.phi_upper]))

    def rotation_allowance(self, geometry: Geometry) -> float:
        """How far any point of the object moves for an attitude in Φ, m."""
        return float(geometry.corner_radii @ np.maximum(np.abs(self.phi_lower), np.abs(self.phi_upper)))


# ----------------------------------------------------------------------------
# The axes: what the robot can do and what the human can, per axis
# ----------------------------------------------------------------------------

def rotation_disturbance(torque_r, torque_h, inertia, angular_speed, phi_max) -> np.ndarray:
    """The bound on everything but the robot's own torque in the attitude
    corridor's acceleration, rad/s² per body axis (docs/safety.md): the
    human's torque, the gyroscopic term and the coupling of the rotation
    vector's kinematics, for |phi_j| <= phi_max and |w_j| <= angular_speed."""
    J = np.asarray(inertia, float)
    w = np.asarray(angular_speed, float)
    others = ((1, 2), (0, 2), (0, 1))
    gyro = np.array([abs(J[k] - J[l]) * w[k] * w[l] / J[j] for j, (k, l) in enumerate(others)])
    wdot = (np.asarray(torque_r, float) + np.asarray(torque_h, float)) / J + gyro
    theta = math.sqrt(3.0) * phi_max
    first = np.array([0.5 * phi_max * (wdot[k] + wdot[l]) for k, l in others])
    second = theta ** 2 / 12.0 * float(np.linalg.norm(wdot)) * 1.1
    rate = np.array([0.5 * (w[k] * w[l] + w[l] * w[k]) for k, l in others]) * (1.0 + phi_max)
    rate_second = theta / 6.0 * float(np.linalg.norm(w)) ** 2 * 1.1
    return np.asarray(torque_h, float) / J + gyro + first + second + rate + rate_second


def make_axes(mass, inertia, gravity_W, u_r_max, u_h_max, time_step, max_speed, max_angular_speed,
              phi_max) -> Axes:
    """The six axes of a free object under U^r and U^h (box wrench sets:
    forces on world axes, torques on body axes), the translational speed
    held at ``max_speed`` (each axis at max_speed / sqrt(3)) and the
    attitude corridor's rate at ``max_angular_speed`` per body axis."""
    J = np.asarray(inertia, float)
    g = np.asarray(gravity_W, float)
    Fr, Fh = np.asarray(u_r_max[0:3], float), np.asarray(u_h_max[0:3], float)
    Tr, Th = np.asarray(u_r_max[3:6], float), np.asarray(u_h_max[3:6], float)
    rate = np.full(3, float(max_angular_speed))
    # The rate bound enters the disturbance bound (gyroscopic and coupling terms).
    delta_rot = rotation_disturbance(Tr, Th, J, rate * (1.0 + phi_max), phi_max)
    lo = np.concatenate([-Fr / mass + g, -Tr / J])
    hi = np.concatenate([Fr / mass + g, Tr / J])
    delta = np.concatenate([Fh / mass, delta_rot])
    speed = np.concatenate([np.full(3, max_speed / math.sqrt(3.0)), rate])
    # The rows keep ROW_BUFFER inside both faces: the corridor Theorem 1 sees
    # is that much narrower on each side.
    widths = np.array([corridor_min_width(float(lo[i]), float(hi[i]), float(delta[i]), float(time_step),
                                          float(speed[i])) for i in range(6)]) + 2 * ROW_BUFFER
    return Axes(lo, hi, delta, speed, widths, float(time_step))


def speed_requirement(axes: Axes) -> np.ndarray:
    """Per axis, the smallest speed bound the rows can keep (corridor.min_speed_bound,
    plus the rows' SPEED_BUFFER on both sides)."""
    return np.array([min_speed_bound(axes.lo[i], axes.hi[i], axes.delta[i], axes.time_step_s) + 2 * SPEED_BUFFER
                     for i in range(6)])
