"""Typed scenarios: what a run simulates, loaded from YAML.

A scenario file overrides the defaults of :class:`Scenario` (Drake's
``yaml_load_typed`` convention, as in its ``hardware_sim`` example). Every
field is documented where it is declared. Units are SI; angles in files are in
degrees where the field name ends in ``_deg`` and in radians elsewhere.

Frames: W is the world (z up), O the object's body frame at its centre of mass,
with its axes along the box's edges. The robot holds the object at the point
``robot.grasp_offset_O`` of O, the human at ``human.grasp_offset_O``.

Loading validates everything and raises :class:`ScenarioError`, whose message
names the file, the field and what is wrong.
"""

import dataclasses as dc
import math
import os
import typing
from pathlib import Path

import numpy as np
from pydrake.common.yaml import yaml_load, yaml_load_typed

SCENARIO_DIR = Path(__file__).resolve().parent.parent / "scenarios"
if not SCENARIO_DIR.is_dir():  # installed (non-editable) layout
    import cotransport.scenarios as _shipped
    SCENARIO_DIR = Path(_shipped.__file__).resolve().parent

KNOWERS = ("human", "robot", "both")
POLICIES = ("trust_safe_stop", "trust_safe_stop_io", "trust", "mpc_only", "follower")
PLANNERS = ("fast", "sparse", "reference")
HUMAN_MODELS = ("blended", "replay", "live", "oracle_follower")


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
    # Whether to run the UR5e kinematics and torque check during the run.
    simulate_arm: bool = True


@dc.dataclass
class HumanConfig:
    # Which human drives the object: "blended" (leader/follower model),
    # "replay" (a recorded force profile, see replay_csv), "live" (Meshcat
    # sliders and gamepad) or "oracle_follower" (a test fixture reading u*).
    model: str = "blended"
    # The human's grasp point in the object frame O, m.
    grasp_offset_O: typing.List[float] = dc.field(default_factory=lambda: [-0.30, 0.0, 0.0])
    # U^h: the box of human wrenches, |F_i| <= force_limit_N, |tau_i| <= torque_limit_Nm.
    force_limit_N: float = 70.0
    torque_limit_Nm: float = 10.0
    # The human's own goal for the object's centre of mass, m; empty: the target.
    goal_xyz: typing.List[float] = dc.field(default_factory=list)
    # Baseline leadership: 0 a pure follower (Assumption 1), 1 a leader that
    # pulls along its own minimum-jerk plan. Obstacles it sees raise it.
    leadership: float = 0.0
    # Follower: the share of the needed input the human supplies (0.3, below
    # p = 0.5: see systems/human.py), and the viscous part of its arm's
    # impedance that it does not compensate.
    follower_share: float = 0.3
    follower_damping_Ns_per_m: float = 10.0
    # Reaction delay of the human's perception, s.
    reaction_delay_s: float = 0.15
    # Leader impedance: stiffness N/m and damping N·s/m on position,
    # N·m/rad and N·m·s/rad on orientation.
    stiffness_N_per_m: float = 200.0
    damping_Ns_per_m: float = 40.0
    rot_stiffness_Nm_per_rad: float = 1.0
    rot_damping_Nms_per_rad: float = 0.2
    # Average speed of the leader's minimum-jerk plan to its goal, m/s.
    plan_speed_m_per_s: float = 0.2
    # Obstacle the human sees: distance at which it starts to react (steering
    # along its route), m; and its bracing at close range, a spring of this
    # stiffness, N/m, within this distance of the obstacle, m (1000 N/m, the
    # top of the arm endpoint stiffness a co-contracting person reaches; 70 N,
    # the force limit, at contact).
    obstacle_influence_m: float = 0.25
    # How it pushes away at close range: "brace" (the default) or "khatib",
    # Khatib's potential eta (1/d - 1/d0) / d² on the perceived (150 ms old)
    # gap, with eta = obstacle_repulsion_Nm2 (0.002: 70 N at 3 cm). The
    # latter is the model of earlier versions; its effective stiffness near
    # contact (~5000 N/m) behind the perception delay makes the pair
    # oscillate (see systems/human.py).
    obstacle_reaction: str = "brace"
    obstacle_brace_stiffness_N_per_m: float = 1000.0
    obstacle_brace_distance_m: float = 0.07
    obstacle_repulsion_Nm2: float = 0.002
    # Time constant of the leadership blend, s.
    blend_time_constant_s: float = 0.3
    # A leader that feels sustained resistance (pushing hard, object not
    # moving its way) for this long yields and becomes a follower; 0 disables.
    yield_after_s: float = 1.5
    # Standard deviation of the human's force noise (tremor/drift), N and N·m.
    force_noise_N: float = 0.1
    torque_noise_Nm: float = 0.002
    # For model "replay": CSV file with columns t,Fx,Fy,Fz,tx,ty,tz (relative
    # paths are relative to the scenario file).
    replay_csv: str = ""


@dc.dataclass
class SensorConfig:
    # Wrist force/torque sensor between the human's true wrench and the robot.
    force_noise_N: float = 0.2
    torque_noise_Nm: float = 0.02
    force_bias_N: typing.List[float] = dc.field(default_factory=lambda: [0.0, 0.0, 0.0])
    torque_bias_Nm: typing.List[float] = dc.field(default_factory=lambda: [0.0, 0.0, 0.0])
    # Probability that a sample is lost (the sensor then repeats its last one).
    dropout_probability: float = 0.0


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
    # The robot's policy: "trust_safe_stop" (equation (7), the paper's),
    # "trust_safe_stop_io" (with the inferred obstacle zone, equation (6)),
    # "trust" (no safe stop), "mpc_only" (alpha = 1), "follower" (alpha = 0).
    policy: str = "trust_safe_stop"
    # "fast" (real-time iteration, condensed QP, DAQP), "sparse" (the same
    # iteration as a sparse QP for Clarabel) or "reference" (full nonlinear
    # program, SNOPT). See systems/mpc.py.
    planner: str = "fast"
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
    # Wall-clock budget of one fast MPC update, s; over it the fallback is used.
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

def _type_name(t) -> str:
    return getattr(t, "__name__", str(t))


def _check_schema(raw, schema, path: str, filename) -> None:
    """Walk the raw YAML against the dataclass schema, naming the bad field."""
    origin = typing.get_origin(schema)
    if dc.is_dataclass(schema):
        if not isinstance(raw, dict):
            raise ScenarioError(filename, path or "<top>",
                                f"expected a mapping of {_type_name(schema)} fields, got {raw!r}")
        hints = typing.get_type_hints(schema)
        for key, value in raw.items():
            sub = f"{path}.{key}" if path else str(key)
            if key not in hints:
                known = ", ".join(hints)
                raise ScenarioError(filename, sub, f"unknown field (known: {known})")
            _check_schema(value, hints[key], sub, filename)
    elif origin in (list, typing.List):
        if not isinstance(raw, list):
            raise ScenarioError(filename, path, f"expected a list, got {raw!r}")
        (item,) = typing.get_args(schema)
        for i, value in enumerate(raw):
            _check_schema(value, item, f"{path}[{i}]", filename)
    elif schema is float:
        if isinstance(raw, bool) or not isinstance(raw, (int, float)):
            raise ScenarioError(filename, path, f"expected a number, got {raw!r}")
        if not math.isfinite(raw):
            raise ScenarioError(filename, path, f"must be finite, got {raw!r}")
    elif schema is int:
        if isinstance(raw, bool) or not isinstance(raw, int):
            raise ScenarioError(filename, path, f"expected an integer, got {raw!r}")
    elif schema is bool:
        if not isinstance(raw, bool):
            raise ScenarioError(filename, path, f"expected true or false, got {raw!r}")
    elif schema is str:
        if not isinstance(raw, str):
            raise ScenarioError(filename, path, f"expected a string, got {raw!r}")


def _require(cond: bool, filename, field: str, problem: str) -> None:
    if not cond:
        raise ScenarioError(filename, field, problem)


def _vector(values, n: int, filename, field: str) -> np.ndarray:
    _require(len(values) == n, filename, field,
             f"expected {n} numbers, got {len(values)}")
    return np.asarray(values, dtype=float)


def validate(scenario: Scenario, filename="<scenario>", check_reach: bool = True) -> None:
    """Check a loaded scenario; raises ScenarioError naming the bad field."""
    f = filename
    o = scenario.object
    _vector(o.size, 3, f, "object.size")
    _require(all(s > 0 for s in o.size), f, "object.size", f"every side must be > 0, got {o.size}")
    _require(o.mass > 0, f, "object.mass", f"must be > 0 kg, got {o.mass}")
    if o.inertia:
        J = _vector(o.inertia, 3, f, "object.inertia")
        _require(bool(np.all(J > 0)), f, "object.inertia", f"every moment must be > 0, got {o.inertia}")
        _require(J[0] + J[1] >= J[2] and J[1] + J[2] >= J[0] and J[0] + J[2] >= J[1],
                 f, "object.inertia", "violates the triangle inequality of principal moments")
    for name in ("start", "target"):
        pose = getattr(scenario, name)
        _vector(pose.xyz, 3, f, f"{name}.xyz")
        rpy = _vector(pose.rpy_deg, 3, f, f"{name}.rpy_deg")
        _require(abs(rpy[1]) < 80, f, f"{name}.rpy_deg",
                 "pitch must be within ±80 deg (Z-Y-X Euler angles are singular at ±90)")
    r = scenario.robot
    _vector(r.base.xyz, 3, f, "robot.base.xyz")
    _vector(r.base.rpy_deg, 3, f, "robot.base.rpy_deg")
    _vector(r.grasp_offset_O, 3, f, "robot.grasp_offset_O")
    _vector(r.grasp_rpy_deg, 3, f, "robot.grasp_rpy_deg")
    _require(r.force_limit_N > 0, f, "robot.force_limit_N", f"must be > 0, got {r.force_limit_N}")
    _require(r.torque_limit_Nm > 0, f, "robot.torque_limit_Nm", f"must be > 0, got {r.torque_limit_Nm}")
    h = scenario.human
    _require(h.model in HUMAN_MODELS, f, "human.model", f"must be one of {HUMAN_MODELS}, got {h.model!r}")
    _require(h.obstacle_reaction in ("brace", "khatib"), f, "human.obstacle_reaction",
             f"must be 'brace' or 'khatib', got {h.obstacle_reaction!r}")
    _vector(h.grasp_offset_O, 3, f, "human.grasp_offset_O")
    if h.goal_xyz:
        _vector(h.goal_xyz, 3, f, "human.goal_xyz")
    for key in ("force_limit_N", "torque_limit_Nm", "stiffness_N_per_m",
                "plan_speed_m_per_s", "obstacle_influence_m", "blend_time_constant_s"):
        _require(getattr(h, key) > 0, f, f"human.{key}", f"must be > 0, got {getattr(h, key)}")
    for key in ("damping_Ns_per_m", "rot_stiffness_Nm_per_rad", "rot_damping_Nms_per_rad",
                "obstacle_brace_stiffness_N_per_m", "obstacle_brace_distance_m", "obstacle_repulsion_Nm2", "follower_damping_Ns_per_m", "yield_after_s", "force_noise_N",
                "torque_noise_Nm", "reaction_delay_s"):
        _require(getattr(h, key) >= 0, f, f"human.{key}", f"must be >= 0, got {getattr(h, key)}")
    _require(0 <= h.leadership <= 1, f, "human.leadership", f"must be in [0, 1], got {h.leadership}")
    _require(0 <= h.follower_share < 1, f, "human.follower_share",
             f"must be in [0, 1), got {h.follower_share}")
    if h.model == "replay":
        _require(bool(h.replay_csv), f, "human.replay_csv", "model 'replay' needs a CSV file")
    s = scenario.sensor
    for key in ("force_noise_N", "torque_noise_Nm"):
        _require(getattr(s, key) >= 0, f, f"sensor.{key}", f"must be >= 0, got {getattr(s, key)}")
    _vector(s.force_bias_N, 3, f, "sensor.force_bias_N")
    _vector(s.torque_bias_Nm, 3, f, "sensor.torque_bias_Nm")
    _require(0 <= s.dropout_probability < 1, f, "sensor.dropout_probability",
             f"must be in [0, 1), got {s.dropout_probability}")
    w = scenario.workspace
    lo, hi = _vector(w.lower, 3, f, "workspace.lower"), _vector(w.upper, 3, f, "workspace.upper")
    _require(bool(np.all(hi > lo)), f, "workspace.upper", "must exceed workspace.lower on every axis")
    c = scenario.controller
    _require(c.policy in POLICIES, f, "controller.policy", f"must be one of {POLICIES}, got {c.policy!r}")
    _require(c.planner in PLANNERS, f, "controller.planner", f"must be one of {PLANNERS}, got {c.planner!r}")
    _require(c.terminal_cost in ("lqr", "none"), f, "controller.terminal_cost",
             f"must be 'lqr' or 'none', got {c.terminal_cost!r}")
    _require(c.time_step > 0, f, "controller.time_step", f"must be > 0, got {c.time_step}")
    _require(c.horizon >= 1, f, "controller.horizon", f"must be >= 1, got {c.horizon}")
    _require(0 < c.p < 1, f, "controller.p", f"must be in (0, 1) (Assumption 1), got {c.p}")
    for key in ("d_thr", "v_thr", "K1", "K2", "K3", "nu_thr", "delta_thr",
                "solve_time_budget_s", "Q_s_position_unit_m", "Q_s_angle_unit_deg",
                "speed_limit_m_per_s", "angular_speed_limit_rad_per_s",
                "force_rate_limit_N_per_s", "torque_rate_limit_Nm_per_s", "max_tilt_rad"):
        _require(getattr(c, key) > 0, f, f"controller.{key}", f"must be > 0, got {getattr(c, key)}")
    for key in ("safety_margin_m", "io_weight", "inferred_offset_m"):
        _require(getattr(c, key) >= 0, f, f"controller.{key}", f"must be >= 0, got {getattr(c, key)}")
    _require(c.inferred_points >= 0, f, "controller.inferred_points", "must be >= 0")
    Qs, Qi = _vector(c.Q_s, 6, f, "controller.Q_s"), _vector(c.Q_i, 6, f, "controller.Q_i")
    _require(bool(np.all(Qs >= 0)), f, "controller.Q_s", "must be >= 0 (Q_s is positive semidefinite)")
    _require(bool(np.all(Qi > 0)), f, "controller.Q_i", "must be > 0 (Q_i is positive definite)")
    sim = scenario.simulation
    _require(sim.duration_s > 0, f, "simulation.duration_s", f"must be > 0, got {sim.duration_s}")
    _require(sim.stall_timeout_s >= 0, f, "simulation.stall_timeout_s", f"must be >= 0, got {sim.stall_timeout_s}")
    _require(sim.target_tolerance_m > 0, f, "simulation.target_tolerance_m", "must be > 0")
    _require(sim.target_speed_tolerance_m_per_s > 0, f, "simulation.target_speed_tolerance_m_per_s", "must be > 0")
    _vector(sim.gravity, 3, f, "simulation.gravity")
    _require(sim.integration_substeps >= 1, f, "simulation.integration_substeps", "must be >= 1")
    _require(sim.seed >= 0, f, "simulation.seed", f"must be >= 0, got {sim.seed}")

    from cotransport.systems.obstacles import ObstacleSet, object_box_penetration
    for i, ob in enumerate(scenario.obstacles):
        field = f"obstacles[{i}]"
        _require(ob.kind in ("box", "wall"), f, f"{field}.kind", f"must be 'box' or 'wall', got {ob.kind!r}")
        _require(ob.known_by in KNOWERS, f, f"{field}.known_by",
                 f"must be one of {KNOWERS}, got {ob.known_by!r}")
        if ob.kind == "box":
            _vector(ob.center, 3, f, f"{field}.center")
            size = _vector(ob.size, 3, f, f"{field}.size")
            _require(bool(np.all(size > 0)), f, f"{field}.size",
                     f"a box needs every side > 0, got {ob.size}")
        else:
            _vector(ob.point, 3, f, f"{field}.point")
            n = _vector(ob.normal, 3, f, f"{field}.normal")
            _require(np.linalg.norm(n) > 1e-9, f, f"{field}.normal", "must be a nonzero vector")
    obstacles = ObstacleSet.from_scenario(scenario)
    half = 0.5 * np.asarray(o.size)
    for name in ("start", "target"):
        S = getattr(scenario, f"{name}_state")
        for i, ob in enumerate(obstacles.all):
            depth = object_box_penetration(S, half, ob)
            _require(depth <= 0, f, f"{name}.xyz",
                     f"the object at the {name} is inside obstacle '{ob.name}' "
                     f"(obstacles[{i}]) by {1000 * depth:.0f} mm")
            # The planner keeps this clearance; a goal closer than it cannot be reached.
            _require(-depth >= c.safety_margin_m, f, f"{name}.xyz",
                     f"the object at the {name} is {-1000 * depth:.0f} mm from obstacle '{ob.name}' "
                     f"(obstacles[{i}]), closer than controller.safety_margin_m "
                     f"({1000 * c.safety_margin_m:.0f} mm)")
        depth = obstacles.workspace_violation(S, half)
        _require(depth <= 0, f, f"{name}.xyz",
                 f"the object at the {name} sticks out of the workspace by {1000 * depth:.0f} mm")
    if check_reach and r.simulate_arm:
        from cotransport.systems.ur5e import check_reachable
        for name in ("start", "target"):
            reason = check_reachable(scenario, getattr(scenario, f"{name}_state"))
            _require(reason is None, f, f"{name}.xyz", f"the UR5e cannot hold the object there: {reason}")


def load_scenario(filename, check_reach: bool = True, **overrides) -> Scenario:
    """Load and validate a scenario file.

    Raises:
        ScenarioError: naming the file, the field and what is wrong.
    """
    path = Path(filename)
    if not path.is_file():
        raise ScenarioError(filename, "<file>", "no such file")
    try:
        raw = yaml_load(filename=str(path))
    except Exception as e:  # malformed YAML syntax
        raise ScenarioError(filename, "<file>", f"not valid YAML: {e}") from None
    if raw is None:
        raw = {}
    _check_schema(raw, Scenario, "", filename)
    try:
        scenario = yaml_load_typed(schema=Scenario, filename=str(path), defaults=Scenario())
    except Exception as e:
        raise ScenarioError(filename, "<file>", str(e)) from None
    if scenario.human.replay_csv and not os.path.isabs(scenario.human.replay_csv):
        scenario.human.replay_csv = str((path.parent / scenario.human.replay_csv).resolve())
    apply_overrides(scenario, overrides)
    validate(scenario, filename, check_reach=check_reach)
    return scenario


def apply_overrides(scenario: Scenario, overrides: dict) -> None:
    """Set dotted fields, e.g. {"controller.policy": "mpc_only"}.

    A value given as text (from the command line's ``--set KEY=VALUE``) is
    read as YAML; every value goes through the same schema check as a file's
    (an integer is taken for a float field)."""
    for dotted, value in overrides.items():
        target = scenario
        *parents, leaf = dotted.split(".")
        for p in parents:
            if not dc.is_dataclass(target) or not hasattr(target, p):
                raise ScenarioError("--set", dotted, "unknown field")
            target = getattr(target, p)
        hints = typing.get_type_hints(type(target)) if dc.is_dataclass(target) else {}
        if leaf not in hints or dc.is_dataclass(hints[leaf]):
            raise ScenarioError("--set", dotted, "unknown field")
        if isinstance(value, str) and hints[leaf] is not str:
            import yaml
            try:
                value = yaml.safe_load(value)
            except yaml.YAMLError:
                raise ScenarioError("--set", dotted, f"not a YAML value: {value!r}") from None
        _check_schema(value, hints[leaf], dotted, "--set")
        setattr(target, leaf, float(value) if hints[leaf] is float else value)


def save_scenario(scenario: Scenario, filename) -> None:
    """Write a scenario as YAML that load_scenario reads back identically."""
    from pydrake.common.yaml import yaml_dump_typed
    Path(filename).write_text(yaml_dump_typed(scenario))


def shipped_scenario(name: str) -> Path:
    """The path of a shipped scenario, e.g. shipped_scenario("default")."""
    return SCENARIO_DIR / (name if name.endswith(".yaml") else f"{name}.yaml")
