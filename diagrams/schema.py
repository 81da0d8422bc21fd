"""The typed scenario schema: what a run simulates, as dataclasses.

Every field is documented where it is declared; a scenario file overrides
these defaults (Drake's ``yaml_load_typed``). Loading and validation are in
:mod:`cotransport.diagrams.scenario`.

Frames: W is the world (z up), O the object's body frame at its centre of mass,
with its axes along the box's edges. The robot holds the object at the point
``robot.grasp_offset_O`` of O, the human at ``human.grasp_offset_O``.
"""

import dataclasses as dc
import math
import typing
from pathlib import Path

import numpy as np

from cotransport.diagrams.variants import (HUMAN_MODELS, PLANNERS, POLICIES, SAFETY_FILTERS, ArmVariant,
                                           HumanModel, PlannerVariant, PolicyVariant, SafetyFilterVariant,
                                           shorthands)
from cotransport.systems.humans import BlendedHumanConfig
from cotransport.systems.mpc import FastMpcConfig
from cotransport.systems.policies import TrustSafeStopConfig
from cotransport.systems.safety import BrakingBarrierConfig
from cotransport.systems.ur5e import KinematicArmConfig

SCENARIO_DIR = Path(__file__).resolve().parent.parent / "scenarios"
if not SCENARIO_DIR.is_dir():  # installed (non-editable) layout
    import cotransport.scenarios as _shipped
    SCENARIO_DIR = Path(_shipped.__file__).resolve().parent

KNOWERS = ("human", "robot", "both")
POLICY_NAMES = tuple(shorthands(POLICIES))
PLANNER_NAMES = tuple(shorthands(PLANNERS))
HUMAN_MODEL_NAMES = tuple(shorthands(HUMAN_MODELS))
SAFETY_FILTER_NAMES = tuple(shorthands(SAFETY_FILTERS))


class ScenarioDeprecationWarning(FutureWarning):
    """A scenario uses a key of the earlier schema; it is read as the new one."""


class ScenarioError(ValueError):
    """A scenario file is malformed; the message names file, field and problem."""

    def __init__(self, filename, field: str, problem: str):
        self.filename, self.field, self.problem = str(filename), field, problem
        super().__init__(f"{filename}: field '{field}': {problem}")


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


@dc.dataclass
class PoseConfig:
    # Position, m, in the world.
    xyz: typing.List[float] = dc.field(default_factory=lambda: [0.0, 0.0, 0.0])
    # Z-Y-X roll, pitch, yaw, degrees.
    rpy_deg: typing.List[float] = dc.field(default_factory=lambda: [0.0, 0.0, 0.0])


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
    # admittance control through the joints; systems/ur5e_dynamic.py).
    arm: ArmVariant = dc.field(default_factory=KinematicArmConfig)


@dc.dataclass
class HumanConfig:
    # Who drives the object (a variant, see systems/humans): !BlendedHumanConfig
    # (the default leader/follower model, its gains inside), !ReplayHumanConfig
    # (a recorded force profile), !LiveHumanConfig (Meshcat sliders and
    # gamepad) or !OracleFollowerConfig (a test fixture reading u*).
    model: HumanModel = dc.field(default_factory=BlendedHumanConfig)
    # The human's grasp point in the object frame O, m.
    grasp_offset_O: typing.List[float] = dc.field(default_factory=lambda: [-0.30, 0.0, 0.0])
    # U^h: the box of human wrenches, |F_i| <= force_limit_N, |tau_i| <= torque_limit_Nm.
    force_limit_N: float = 70.0
    torque_limit_Nm: float = 10.0
    # The human's own goal for the object's centre of mass, m; empty: the target.
    goal_xyz: typing.List[float] = dc.field(default_factory=list)


@dc.dataclass
class SensorFaultConfig:
    # "dropout" (every sample lost), "freeze" (a stuck reading), "bias" (a
    # constant wrench added) or "nan" (NaN on every axis).
    kind: str = "dropout"
    # When it begins and how long it lasts, s (0: to the end of the run).
    start_s: float = 0.0
    duration_s: float = 0.0
    # For "bias": the wrench added, N and N·m (force in W, torque in O).
    bias: typing.List[float] = dc.field(default_factory=lambda: [0.0] * 6)


@dc.dataclass
class SensorConfig:
    # Wrist force/torque sensor between the human's true wrench and the robot.
    force_noise_N: float = 0.2
    torque_noise_Nm: float = 0.02
    force_bias_N: typing.List[float] = dc.field(default_factory=lambda: [0.0, 0.0, 0.0])
    torque_bias_Nm: typing.List[float] = dc.field(default_factory=lambda: [0.0, 0.0, 0.0])
    # Probability that a sample is lost (the sensor then repeats its last one).
    dropout_probability: float = 0.0
    # Faults over given intervals (adversarial campaigns).
    faults: typing.List[SensorFaultConfig] = dc.field(default_factory=list)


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


@dc.dataclass
class WorkspaceConfig:
    # The box X the whole object must stay in, world frame, m.
    lower: typing.List[float] = dc.field(default_factory=lambda: [-0.2, -0.9, 0.05])
    upper: typing.List[float] = dc.field(default_factory=lambda: [1.2, 0.9, 1.2])


@dc.dataclass
class ControllerConfig:
    # The robot's policy (a variant, see systems/policies.py), a tag or a
    # shorthand: !TrustSafeStopConfig {} (trust_safe_stop, equation (7), the
    # paper's; {inferred_zone: true}: trust_safe_stop_io, with equation (6)),
    # !TrustConfig (trust: no safe stop), !MpcOnlyConfig (mpc_only: alpha =
    # 1), !FollowerConfig (follower: alpha = 0).
    policy: PolicyVariant = dc.field(default_factory=TrustSafeStopConfig)
    # The planner (a variant, see systems/mpc): !FastMpcConfig (fast: real-time
    # iteration, condensed QP, DAQP), !SparseMpcConfig (sparse: the same as a
    # sparse QP for Clarabel), !ReferencePlannerConfig (reference: the full
    # nonlinear program, SNOPT).
    planner: PlannerVariant = dc.field(default_factory=FastMpcConfig)
    # The safety layer on the robot's wrench, after the policy (a variant, see
    # systems/safety.py): !BrakingBarrierConfig (barrier, the default: a
    # braking-distance barrier against any human force in U^h, a speed bound,
    # an admittance follower and release detection) or !NoSafetyFilterConfig
    # (none: the paper's literal controller).
    safety_filter: SafetyFilterVariant = dc.field(default_factory=BrakingBarrierConfig)
    # Ts, the control period, s, and N, the horizon (Table I).
    time_step: float = 0.05
    horizon: int = 20
    # p of Assumption 1: u_hat^h = p u*.
    p: float = 0.5
    # Safe stop thresholds, m, m/s (Table I), and K2.
    d_thr: float = 0.15
    v_thr: float = 0.05
    K1: float = 1.0
    K2: float = 10.0
    # Inferred obstacle zone: angle threshold, rad, gain, number of points,
    # scale of the random offsets o_i, m (Table I leaves the last two open).
    nu_thr: float = math.pi / 6
    K3: float = 0.005
    inferred_points: int = 5
    inferred_offset_m: float = 0.02
    # Safe stop choices the paper leaves open (see systems/arbitration.py):
    # brake against the measured human force too, and hold safe stop while
    # it is still needed instead of releasing it the moment the object stops.
    safe_stop_cancels_human: bool = True
    safe_stop_latch: bool = True
    # Count the faces of the workspace X among the obstacles (8) guards.
    # The paper's C_r is the obstacles the robot knows, X is a separate
    # constraint of (2); true also brakes before the workspace's faces.
    safe_stop_guards_workspace: bool = False
    # Weight of the inferred obstacle zone penalty I_O in the MPC cost.
    io_weight: float = 1.0
    # delta_thr of equation (5), N (and N·m): the estimate/measurement gap at
    # which trust reaches 0. Not given in the paper; we take Table II's 30 N
    # intervening force (see arbitration.py).
    delta_thr: float = 30.0
    # Q_s on (x, y, z, roll, pitch, yaw) and Q_i on (F, tau) (Table I).
    Q_s: typing.List[float] = dc.field(default_factory=lambda: [20, 20, 20, 1, 1, 1])
    Q_i: typing.List[float] = dc.field(default_factory=lambda: [10, 10, 10, 100, 100, 100])
    # The units Q_s is written in (Table I states none); Q_i is per N² and
    # (N·m)². We read Q_s per cm² and per deg²: in metres and radians Table I
    # gives the plan a stiffness of 1.4 N/m (a 1 N push moves the object
    # 0.7 m), with which no robot leads or resists anything. Set 1.0 and
    # 57.2958 for the literal SI reading. See systems/mpc.py.
    Q_s_position_unit_m: float = 0.01
    Q_s_angle_unit_deg: float = 1.0
    # Speed limits of the plan (soft constraints on every predicted state):
    # ISO 10218-1's 250 mm/s for collaborative operation, and 0.5 rad/s.
    speed_limit_m_per_s: float = 0.25
    angular_speed_limit_rad_per_s: float = 0.5
    # Rate limits of the planned wrench, N/s and N·m/s.
    force_rate_limit_N_per_s: float = 100.0
    torque_rate_limit_Nm_per_s: float = 10.0
    # Terminal cost on S_N: "lqr" adds the infinite-horizon LQR cost-to-go of
    # the model linearised at the target (Q = Q_s, R = Q_i). The paper states
    # none; without it a 1 s horizon with no velocity weight overshoots the
    # target by about its own distance. "none" is the paper's literal cost.
    terminal_cost: str = "lqr"
    # Clearance the planner keeps from every obstacle it knows, m.
    safety_margin_m: float = 0.02
    # Bound on the planned roll and pitch, rad (soft, like the speed limits,
    # on every predicted state). The paper states none; a carried box stays near
    # level, and the Z-Y-X angles of the model are singular at pitch ±90 deg,
    # where the linearisation fails.
    max_tilt_rad: float = 0.5
    # Wall-clock budget of one MPC update, s; over it the fallback is used.
    # Applied in real time only (cotransport run --realtime or --live): in
    # simulation the planner's budget is DAQP's iteration limit, so that the
    # same seed gives the same run whatever the machine's load.
    solve_time_budget_s: float = 0.04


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
    # The simulator integrates the object between ticks with fixed-step
    # Runge-Kutta 3 in this many steps per Ts.
    integration_substeps: int = 1
    # Seed of every random source in the run.
    seed: int = 0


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

    # Where the scenario came from (not a YAML field): for messages and
    # relative paths.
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


# --------------------------------------------------------------------------
# Loading and validation
# --------------------------------------------------------------------------

