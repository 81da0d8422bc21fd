"""The arbiter's configuration (``controller.arbiter``) and the settings it
builds: trust (5), policy (7), the safe stop (8), the inferred zone (6), and
the safety layer's release detection and memory of opposition. What each
field does and why: ``docs/arbiter.md``; the arbiter: ``arbitration.py``."""

import dataclasses as dc
import math
import typing

import numpy as np

from cotransport.systems.arbiter.policies import Policy
from cotransport.systems.interfaces import TransportTask
from cotransport.systems.model import ObstacleSet, object_surface_points

@dc.dataclass
class ReleaseDetection:
    """When a quiet wrist means a hand that let go (see :func:`is_quiet`).
    Released, the robot brings the object to rest and holds it; release
    detection is for liveness, not safety (a false release stops the object
    for a while, inside the barrier)."""

    # (The defaults' reasons: docs/arbiter.md, "The constants".)
    force_N: float = 1.0  # measured human force below this is quiet, N
    expected_share_N: float = 4.0  # ... while the plan expects at least this of the human, |p u*_F|, N
    after_s: float = 0.5  # ... for this long, s
    rest_time_constant_s: float = 0.25  # a released object is braked to rest with this time constant, s
    hold_s: float = 1.5  # and held this long before the robot carries on with all of u*, s
    rearm_s: float = 2.0  # a hand felt this long after a release is a partner again, s

    def problems(self):
        for key in ("force_N", "expected_share_N", "after_s", "rest_time_constant_s", "hold_s", "rearm_s"):
            if not getattr(self, key) > 0:
                yield key, f"must be > 0, got {getattr(self, key)}"


@dc.dataclass
class OppositionMemory:
    """Trust that sees persistent opposition (docs/arbiter.md)."""

    window_s: float = 2.0  # W, the time constant of the exponential window, s
    impulse_Ns: float = 6.0  # the impulse I at which alpha reaches 0, N·s
    moving_speed_m_per_s: float = 0.05  # v_m: moving the plan's way this fast, nothing is held back, m/s

    def problems(self):
        for key in ("window_s", "impulse_Ns", "moving_speed_m_per_s"):
            if not getattr(self, key) > 0:
                yield key, f"must be > 0, got {getattr(self, key)}"


# Below this expected human force |p u*_F|, N, the plan expects nothing to
# oppose: in a deadlock the plan's force is its direction of motion.
_MIN_EXPECTED_FORCE_N = 0.5


def opposition(u_hat_h, u_h_measured, v_W=np.zeros(3), moving_speed=0.05) -> float:
    """o_t, N: how hard the human pushes against the plan's expected human
    force p u*_F (0 when that is below 0.5 N), weighted by how little the
    object moves the plan's way (1 at rest, 0 from ``moving_speed``, m/s;
    ``v_W`` the object's velocity in W)."""
    f_hat = np.asarray(u_hat_h[0:3], float)
    norm = np.linalg.norm(f_hat)
    if norm < _MIN_EXPECTED_FORCE_N:
        return 0.0
    direction = f_hat / norm
    held = 1.0 - min(1.0, max(0.0, float(np.asarray(v_W, float) @ direction)) / moving_speed)
    return max(0.0, -float(np.asarray(u_h_measured[0:3], float) @ direction)) * held


@dc.dataclass(frozen=True)
class ArbiterSettings:
    """Everything the arbiter needs, in SI units (:meth:`ArbiterConfig.settings`)."""

    policy: Policy
    time_step_s: float  # Ts, the arbiter's period, s
    delta_thr: float  # equation (5), N (and N·m)
    K1: float
    K2: float  # kg: the safe stop's gain, equation (7)
    K3: float  # m/N: equation (6)
    d_thr: float  # m
    v_thr: float  # m/s
    nu_thr: float  # rad
    u_r_max: np.ndarray  # (6,) half-widths of the box U^r, N and N·m
    mass: float  # of the object, kg
    inertia_diagonal: np.ndarray  # of the object, kg·m²
    obstacles: ObstacleSet  # C_r (and the workspace faces if asked)
    points_O: np.ndarray  # the robot's sample points on the object, O frame
    human_grasp_O: np.ndarray  # the human's grasp point, O frame, m
    n_inferred: int  # n of equation (6)
    inferred_offset_m: float  # half-side of the cube the offsets o_i are drawn in, m
    safe_stop_cancels_human: bool
    safe_stop_latch: bool
    inferred_spacing_m: float = 0.03  # a new set of points this far from every kept one, m
    max_inferred_points: int = 60
    # The follower branch: None is the paper's K1 u^h; a (6,) damping (N·s/m,
    # N·m·s/rad) renders the admittance K1 u^h - (1 + K1) D [v_W; w_B].
    follower_damping: np.ndarray | None = None
    # None: no release detection (the paper's policy).
    release: ReleaseDetection | None = None
    # None: trust (5) alone (the paper's); else it also sees persistent opposition.
    opposition: OppositionMemory | None = None



@dc.dataclass
class ArbiterConfig:
    """``controller.arbiter``: trust (5), policy (7), the safe stop (8), the
    inferred zone (6) (Table I), and the choices the paper leaves open. The
    defaults are the controller with the safety layer (its admittance
    follower, release detection, memory of opposition, no latch); the
    shorthand ``paper`` is the paper's literal policy (7), latched (see the
    docs/arbiter.md), for ``controller.safety_filter: none``."""

    # (Table I's values where it gives them; the others' reasons: docs/arbiter.md.)
    delta_thr: float = 30.0  # (5): the estimate/measurement gap at which trust reaches 0, N (and N·m)
    K1: float = 1.0  # (7): the follower's gain on the measured human wrench
    d_thr: float = 0.15  # (8): distance threshold, m
    v_thr: float = 0.05  # (8): approach speed threshold, m/s
    K2: float = 10.0  # (7): the safe stop's gain, kg (-K2 Rdot / Ts: dead-beat at the object's mass)
    nu_thr: float = math.pi / 6  # (IO): angle threshold, rad
    K3: float = 0.005  # (6): gain, m/N
    inferred_points: int = 5  # (6): n
    inferred_offset_m: float = 0.02  # (6): half-side of the cube the offsets o_i are drawn in, m
    inferred_spacing_m: float = 0.03  # a new set of points is kept only this far from every kept one, m
    max_inferred_points: int = 60  # at most this many points are kept
    safe_stop_cancels_human: bool = True  # the safe stop brakes against the measured human force too
    safe_stop_latch: bool = False  # the safe stop holds while it is still needed
    safe_stop_guards_workspace: bool = False  # (8) guards the workspace's faces too
    admittance_follower: bool = True  # the follower branch as K1 u^h - (1 + K1) D [v_W; w_B]
    follower_damping_Ns_per_m: float = 20.0  # D on translation, N·s/m
    follower_rot_damping_Nms_per_rad: float = 0.5  # D on rotation, N·m·s/rad
    release_detection: bool = True  # tell a released object from a disagreeing human
    release: ReleaseDetection = dc.field(default_factory=ReleaseDetection)
    opposition_memory: bool = True  # trust that also sees persistent opposition
    opposition: OppositionMemory = dc.field(default_factory=OppositionMemory)

    shorthands: typing.ClassVar[dict] = {
        "with_safety_layer": {},
        "paper": {"safe_stop_latch": True, "admittance_follower": False, "release_detection": False,
                  "opposition_memory": False}}

    def problems(self):
        for key in ("delta_thr", "K1", "K2", "K3", "d_thr", "v_thr", "nu_thr", "inferred_spacing_m"):
            if not getattr(self, key) > 0:
                yield key, f"must be > 0, got {getattr(self, key)}"
        for key in ("inferred_offset_m", "follower_damping_Ns_per_m", "follower_rot_damping_Nms_per_rad"):
            if not getattr(self, key) >= 0:
                yield key, f"must be >= 0, got {getattr(self, key)}"
        for key in ("inferred_points", "max_inferred_points"):
            if not getattr(self, key) >= 0:
                yield key, "must be >= 0"

    def settings(self, policy: Policy, task: TransportTask) -> ArbiterSettings:
        """The arbiter's settings for a policy and a task."""
        damping = np.repeat([self.follower_damping_Ns_per_m, self.follower_rot_damping_Nms_per_rad], 3)
        return ArbiterSettings(
            policy=policy, time_step_s=task.time_step_s, delta_thr=self.delta_thr, K1=self.K1, K2=self.K2,
            K3=self.K3, d_thr=self.d_thr, v_thr=self.v_thr, nu_thr=self.nu_thr, u_r_max=task.u_r_max,
            mass=task.params.mass, inertia_diagonal=np.asarray(task.params.inertia_diagonal, float),
            obstacles=task.robot_known(with_workspace=self.safe_stop_guards_workspace),
            points_O=object_surface_points(task.half_size), human_grasp_O=np.asarray(task.human_grasp_O, float),
            n_inferred=self.inferred_points, inferred_offset_m=self.inferred_offset_m,
            safe_stop_cancels_human=self.safe_stop_cancels_human, safe_stop_latch=self.safe_stop_latch,
            inferred_spacing_m=self.inferred_spacing_m, max_inferred_points=self.max_inferred_points,
            follower_damping=damping if self.admittance_follower else None,
            release=dc.replace(self.release) if self.release_detection else None,
            opposition=dc.replace(self.opposition) if self.opposition_memory else None)
