"""The typed scenario schema: what a run simulates, as dataclasses.

Every field is documented where it is declared; a scenario file overrides
these defaults (Drake's ``yaml_load_typed``). A field that holds a variant
is typed by its kind (``arm: ARMS``): its registered classes are the
kind's when the file is read (:mod:`cotransport.diagrams.variants`). The sections that configure one
system are that system's own config dataclass (``sensor``,
``controller.mpc``, ``controller.arbiter``, and the variants); the rest
(the object, the poses, the robot's and the human's grasps and wrench limits,
the obstacles, the workspace) describe the task several systems share. Each
class checks its own fields (``problems()``); loading and the checks across
sections are in :mod:`cotransport.diagrams.scenario`.

Frames: W is the world (z up), O the object's body frame at its centre of mass,
with its axes along the box's edges. The robot holds the object at the point
``robot.grasp_offset_O`` of O, the human at ``human.grasp_offset_O``.
"""

import dataclasses as dc
import typing
from pathlib import Path

import numpy as np

from cotransport.diagrams.variants import ARMS, HUMAN_MODELS, PLANNERS, POLICIES, SAFETY_FILTERS
from cotransport.systems.arbiter import ArbiterConfig
from cotransport.systems.arm import SensorConfig, SensorFaultConfig
from cotransport.systems.mpc import MpcConfig

SCENARIO_DIR = Path(__file__).resolve().parent.parent / "scenarios"
if not SCENARIO_DIR.is_dir():  # installed (non-editable) layout
    import cotransport.scenarios as _shipped
    SCENARIO_DIR = Path(_shipped.__file__).resolve().parent

KNOWERS = ("human", "robot", "both")

__all__ = ["KNOWERS", "SCENARIO_DIR", "ArbiterConfig", "ControllerConfig", "HumanConfig", "MpcConfig",
           "ObjectConfig", "ObstacleConfig", "PoseConfig", "RobotConfig", "Scenario", "ScenarioError", "SensorConfig",
           "SensorFaultConfig", "SimulationConfig", "WorkspaceConfig"]


class ScenarioError(ValueError):
    """A scenario file is malformed; the message names file, field and problem."""

    def __init__(self, filename, field: str, problem: str):
        self.filename, self.field, self.problem = str(filename), field, problem
        super().__init__(f"{filename}: field '{field}': {problem}")


def vector_problem(values, n: int) -> str | None:
    """What is wrong with a list that should hold n numbers, or None."""
    return None if len(values) == n else f"expected {n} numbers, got {len(values)}"


def _vectors(config, n: int, *keys):
    for key in keys:
        problem = vector_problem(getattr(config, key), n)
        if problem:
            yield key, problem


def _positive(config, *keys):
    for key in keys:
        if not getattr(config, key) > 0:
            yield key, f"must be > 0, got {getattr(config, key)}"


@dc.dataclass
class ObjectConfig:
    # Side lengths of the box-shaped object along O's x, y, z axes, m.
    size: typing.List[float] = dc.field(default_factory=lambda: [0.60, 0.30, 0.10])
    # Mass, kg. 10 kg by default: Table I's K2 = 10 makes the safe stop of
    # equation (7), -K2 Rdot / Ts held for one period, a dead-beat stop when
    # K2 equals the mass (and an unstable one, over-braking into oscillation,
    # below half of it).
    mass: float = 10.0
    # Principal moments of inertia about the centre of mass (O's axes), kg·m².
    # Empty: those of a solid box of `size` and `mass`.
    inertia: typing.List[float] = dc.field(default_factory=list)

    def inertia_diagonal(self) -> typing.Tuple[float, float, float]:
        if self.inertia:
            return tuple(float(v) for v in self.inertia)
        a, b, c = self.size
        m = self.mass
        return (m * (b * b + c * c) / 12, m * (a * a + c * c) / 12,
                m * (a * a + b * b) / 12)

    def problems(self):
        yield from _vectors(self, 3, "size")
        if len(self.size) == 3 and not all(s > 0 for s in self.size):
            yield "size", f"every side must be > 0, got {self.size}"
        if not self.mass > 0:
            yield "mass", f"must be > 0 kg, got {self.mass}"
        if self.inertia:
            yield from _vectors(self, 3, "inertia")
            J = np.asarray(self.inertia, float)
            if len(J) == 3 and not np.all(J > 0):
                yield "inertia", f"every moment must be > 0, got {self.inertia}"
            elif len(J) == 3 and not (J[0] + J[1] >= J[2] and J[1] + J[2] >= J[0] and J[0] + J[2] >= J[1]):
                yield "inertia", "violates the triangle inequality of principal moments"


@dc.dataclass
class PoseConfig:
    # Position, m, in the world.
    xyz: typing.List[float] = dc.field(default_factory=lambda: [0.0, 0.0, 0.0])
    # Z-Y-X roll, pitch, yaw, degrees.
    rpy_deg: typing.List[float] = dc.field(default_factory=lambda: [0.0, 0.0, 0.0])

    def problems(self):
        yield from _vectors(self, 3, "xyz", "rpy_deg")


@dc.dataclass
class RobotConfig:
    # Pose of the UR5e's base_link in the world.
    base: PoseConfig = dc.field(default_factory=lambda: PoseConfig(
        xyz=[1.25, 0.0, 0.0], rpy_deg=[0.0, 0.0, 0.0]))
    # The robot's grasp point (its tool flange) in the object frame O, m.
    grasp_offset_O: typing.List[float] = dc.field(default_factory=lambda: [0.30, 0.0, 0.0])
    # Orientation of the flange frame relative to O, Z-Y-X degrees. The
    # default points the flange's z axis along -x of O (into the object).
    grasp_rpy_deg: typing.List[float] = dc.field(default_factory=lambda: [0.0, -90.0, 0.0])
    # U^r: the box of robot wrenches, |F_i| <= force_limit_N, |tau_i| <= torque_limit_Nm.
    force_limit_N: float = 100.0
    torque_limit_Nm: float = 15.0
    # Whether to run the UR5e kinematics and torque check during the run
    # (kinematic arm; the dynamic arm is the plant and always runs).
    simulate_arm: bool = True
    # The arm (a variant): !KinematicArmConfig (kinematic, the default: the
    # robot's wrench acts on the object, the paper's idealisation) or
    # !DynamicArmConfig (dynamic: the UR5e and the object in a MultibodyPlant,
    # admittance control through the joints; systems/arm/dynamic.py).
    arm: ARMS = dc.field(default_factory=ARMS.default)

    def problems(self):
        yield from _vectors(self, 3, "grasp_offset_O", "grasp_rpy_deg")
        yield from _positive(self, "force_limit_N", "torque_limit_Nm")


@dc.dataclass
class HumanConfig:
    # Who drives the object (a variant, see systems/humans): !BlendedHumanConfig
    # (the default leader/follower model, its gains inside), !ReplayHumanConfig
    # (a recorded force profile), !LiveHumanConfig (Meshcat sliders and
    # gamepad) or !OracleFollowerConfig (a test fixture reading u*).
    model: HUMAN_MODELS = dc.field(default_factory=HUMAN_MODELS.default)
    # The human's grasp point in the object frame O, m.
    grasp_offset_O: typing.List[float] = dc.field(default_factory=lambda: [-0.30, 0.0, 0.0])
    # U^h: the box of human wrenches, |F_i| <= force_limit_N, |tau_i| <= torque_limit_Nm.
    force_limit_N: float = 70.0
    torque_limit_Nm: float = 10.0
    # The human's own goal for the object's centre of mass, m; empty: the target.
    goal_xyz: typing.List[float] = dc.field(default_factory=list)

    def problems(self):
        yield from _vectors(self, 3, "grasp_offset_O", *(("goal_xyz",) if self.goal_xyz else ()))
        yield from _positive(self, "force_limit_N", "torque_limit_Nm")


@dc.dataclass
class ObstacleConfig:
    # A name for logs and drawings.
    name: str = "obstacle"
    # "box": an axis-aligned box at `center` with side lengths `size`.
    # "wall": the half-space on the side of `point` that `normal` points to.
    kind: str = "box"
    # Who knows it: "human" (C_h only), "robot" (C_r only) or "both".
    known_by: str = "both"
    center: typing.List[float] = dc.field(default_factory=lambda: [0.0, 0.0, 0.0])
    size: typing.List[float] = dc.field(default_factory=lambda: [0.1, 0.1, 0.1])
    point: typing.List[float] = dc.field(default_factory=lambda: [0.0, 0.0, 0.0])
    normal: typing.List[float] = dc.field(default_factory=lambda: [0.0, 0.0, 1.0])

    def problems(self):
        if self.kind not in ("box", "wall"):
            yield "kind", f"must be 'box' or 'wall', got {self.kind!r}"
        if self.known_by not in KNOWERS:
            yield "known_by", f"must be one of {KNOWERS}, got {self.known_by!r}"
        if self.kind == "box":
            yield from _vectors(self, 3, "center", "size")
            if len(self.size) == 3 and not all(s > 0 for s in self.size):
                yield "size", f"a box needs every side > 0, got {self.size}"
        elif self.kind == "wall":
            yield from _vectors(self, 3, "point", "normal")
            if len(self.normal) == 3 and not np.linalg.norm(self.normal) > 1e-9:
                yield "normal", "must be a nonzero vector"


@dc.dataclass
class WorkspaceConfig:
    # The box X the whole object must stay in, world frame, m.
    lower: typing.List[float] = dc.field(default_factory=lambda: [-0.2, -0.9, 0.05])
    upper: typing.List[float] = dc.field(default_factory=lambda: [1.2, 0.9, 1.2])

    def problems(self):
        yield from _vectors(self, 3, "lower", "upper")
        if len(self.lower) == len(self.upper) == 3 and not np.all(np.subtract(self.upper, self.lower) > 0):
            yield "upper", "must exceed workspace.lower on every axis"


@dc.dataclass
class ControllerConfig:
    # Ts, the control period, s (Table I): every controller runs at its ticks.
    # (The one period named without its unit's _s: files, --set and the
    # studies say controller.time_step; the settings built from it say
    # time_step_s.)
    time_step: float = 0.05
    # p of Assumption 1: u_hat^h = p u*.
    p: float = 0.5
    # The robot's policy (a variant, see systems/arbiter/policies.py), a tag or a
    # shorthand: !TrustSafeStopConfig {} (trust_safe_stop, equation (7), the
    # paper's; {inferred_zone: true}: trust_safe_stop_io, with equation (6)),
    # !TrustConfig (trust: no safe stop), !MpcOnlyConfig (mpc_only: alpha =
    # 1), !FollowerConfig (follower: alpha = 0).
    policy: POLICIES = dc.field(default_factory=POLICIES.default)
    # Problem (2): horizon, weights, limits, margin (systems/mpc/settings.py).
    mpc: MpcConfig = dc.field(default_factory=MpcConfig)
    # The planner that solves it (a variant, see systems/mpc): !FastMpcConfig
    # (fast: real-time iteration, condensed QP, DAQP), !SparseMpcConfig
    # (sparse: the same as a sparse QP for Clarabel), !ReferencePlannerConfig
    # (reference: the full nonlinear program, SNOPT).
    planner: PLANNERS = dc.field(default_factory=PLANNERS.default)
    # Trust, policy (7), safe stop (8), inferred zone (6) and the choices the
    # paper leaves open (systems/arbiter/arbitration.py); shorthand `paper`: the
    # paper's literal policy, for safety_filter: none.
    arbiter: ArbiterConfig = dc.field(default_factory=ArbiterConfig)
    # The safety layer on the robot's wrench, after the policy (a variant, see
    # systems/safety/filter.py): !BrakingBarrierConfig (barrier, the default: a
    # braking-distance barrier against any human force in U^h and a speed
    # bound) or !NoSafetyFilterConfig (none).
    safety_filter: SAFETY_FILTERS = dc.field(default_factory=SAFETY_FILTERS.default)

    def problems(self):
        yield from _positive(self, "time_step")
        if not 0 < self.p < 1:
            yield "p", f"must be in (0, 1) (Assumption 1), got {self.p}"


@dc.dataclass
class SimulationConfig:
    # T, the task duration limit, s (Table I).
    duration_s: float = 100.0
    # Stop the run once the object is at the target and at rest.
    stop_at_target: bool = True
    # Stop the run when the object has come no closer to the target (by 2 cm)
    # for this long, s: the pair is stuck, as an experimenter would call it
    # (8 s at the human's 0.2 m/s is 1.6 m, more than any task's length).
    # The run counts as not reaching the target. 0 runs on to duration_s.
    stall_timeout_s: float = 8.0
    # The object counts as at the target within these, m and m/s.
    target_tolerance_m: float = 0.03
    target_speed_tolerance_m_per_s: float = 0.02
    # Gravity on the object, m/s² (the paper's model has none: both carry it).
    gravity: typing.List[float] = dc.field(default_factory=lambda: [0.0, 0.0, 0.0])
    # The object's step (RK4, its wrenches held) takes steps of at most 2 ms
    # divided by this (a continuous object of another arm: Runge-Kutta 3 in
    # this many steps per Ts).
    integration_substeps: int = 1
    # Seed of every random source in the run.
    seed: int = 0

    def problems(self):
        yield from _positive(self, "duration_s")
        if not self.stall_timeout_s >= 0:
            yield "stall_timeout_s", f"must be >= 0, got {self.stall_timeout_s}"
        for key in ("target_tolerance_m", "target_speed_tolerance_m_per_s"):
            if not getattr(self, key) > 0:
                yield key, "must be > 0"
        yield from _vectors(self, 3, "gravity")
        if not self.integration_substeps >= 1:
            yield "integration_substeps", "must be >= 1"
        if not self.seed >= 0:
            yield "seed", f"must be >= 0, got {self.seed}"


@dc.dataclass
class Scenario:
    name: str = "default"
    object: ObjectConfig = dc.field(default_factory=ObjectConfig)
    robot: RobotConfig = dc.field(default_factory=RobotConfig)
    human: HumanConfig = dc.field(default_factory=HumanConfig)
    sensor: SensorConfig = dc.field(default_factory=SensorConfig)
    # S_0 and S_tar: poses of the object (at rest).
    start: PoseConfig = dc.field(default_factory=lambda: PoseConfig(
        xyz=[0.55, 0.35, 0.45], rpy_deg=[0.0, 0.0, 0.0]))
    target: PoseConfig = dc.field(default_factory=lambda: PoseConfig(
        xyz=[0.55, -0.35, 0.45], rpy_deg=[0.0, 0.0, 0.0]))
    workspace: WorkspaceConfig = dc.field(default_factory=WorkspaceConfig)
    obstacles: typing.List[ObstacleConfig] = dc.field(default_factory=list)
    controller: ControllerConfig = dc.field(default_factory=ControllerConfig)
    simulation: SimulationConfig = dc.field(default_factory=SimulationConfig)

    def problems(self):
        return ()

    def pose_state(self, pose: PoseConfig) -> np.ndarray:
        S = np.zeros(12)
        S[0:3] = pose.xyz
        S[3:6] = np.radians(pose.rpy_deg)
        return S

    @property
    def start_state(self) -> np.ndarray:
        return self.pose_state(self.start)

    @property
    def target_state(self) -> np.ndarray:
        return self.pose_state(self.target)
