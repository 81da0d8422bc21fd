"""From a scenario to the settings of each system: the one place where the
scenario's fields are turned into what ``systems/`` takes.

Also the quantities several systems share, computed once here: the wrench
boxes U^r, U^h and U^r (+) U^h, the object's half-size and mass properties,
the obstacle sets C_r and C_h.
"""

from __future__ import annotations

import dataclasses as dc

import numpy as np

from cotransport.systems.arbitration import ArbiterSettings, OppositionMemory, ReleaseDetection
from cotransport.systems.force_sensor import ForceTorqueSensor, SensorFault
from cotransport.systems.humans import BlendedHumanConfig, HumanTask
from cotransport.systems.mpc import MpcSettings, lqr_terminal_cost
from cotransport.systems.object_dynamics import RigidBodyParameters
from cotransport.systems.obstacles import Obstacle, ObstacleSet, object_surface_points
from cotransport.systems.safety import BarrierSettings, BrakingBarrierConfig
from cotransport.systems.ur5e import Ur5eMount


def wrench_box(force_limit: float, torque_limit: float) -> np.ndarray:
    """Half-widths (6,) of a box of wrenches |F_i| <= force_limit, |tau_i| <= torque_limit."""
    return np.array([force_limit] * 3 + [torque_limit] * 3, float)


def robot_wrench_limits(scenario) -> np.ndarray:
    """U^r, (6,)."""
    return wrench_box(scenario.robot.force_limit_N, scenario.robot.torque_limit_Nm)


def human_wrench_limits(scenario) -> np.ndarray:
    """U^h, (6,)."""
    return wrench_box(scenario.human.force_limit_N, scenario.human.torque_limit_Nm)


def half_size(scenario) -> np.ndarray:
    """The object's half side lengths in O, m."""
    return 0.5 * np.asarray(scenario.object.size, float)


def rigid_body_parameters(scenario) -> RigidBodyParameters:
    return RigidBodyParameters(scenario.object.mass, scenario.object.inertia_diagonal(),
                               tuple(scenario.simulation.gravity))


def obstacle_set(scenario) -> ObstacleSet:
    """Every obstacle of the scenario, with the workspace X."""
    obstacles = []
    for o in scenario.obstacles:
        if o.kind == "box":
            obstacles.append(Obstacle(o.name, "box", o.known_by, center=np.asarray(o.center, float),
                                      half_size=0.5 * np.asarray(o.size, float)))
        else:
            n = np.asarray(o.normal, float)
            obstacles.append(Obstacle(o.name, "wall", o.known_by, point=np.asarray(o.point, float),
                                      normal=n / np.linalg.norm(n)))
    return ObstacleSet(obstacles, scenario.workspace.lower, scenario.workspace.upper)


def robot_known(scenario, with_workspace: bool) -> ObstacleSet:
    """C_r, and the faces of the workspace X as walls if ``with_workspace``."""
    known = obstacle_set(scenario).known_to("robot")
    return ObstacleSet(known.all + known.workspace_walls()) if with_workspace else known


def mpc_settings(scenario) -> MpcSettings:
    """Problem (2) of a scenario, in SI units (see systems/mpc)."""
    c = scenario.controller
    half = half_size(scenario)
    settings = MpcSettings(
        params=rigid_body_parameters(scenario), time_step=c.time_step, horizon=c.horizon,
        Q_s=np.asarray(c.Q_s, float) / np.repeat(
            [c.Q_s_position_unit_m ** 2, np.radians(c.Q_s_angle_unit_deg) ** 2], 3),
        Q_i=np.asarray(c.Q_i, float), target=scenario.target_state,
        u_max=robot_wrench_limits(scenario) + human_wrench_limits(scenario),
        obstacles=robot_known(scenario, with_workspace=True), half_size=half,
        safety_margin=c.safety_margin_m, human_grasp_O=np.asarray(scenario.human.grasp_offset_O, float),
        io_weight=c.io_weight, speed_limit=c.speed_limit_m_per_s,
        angular_speed_limit=c.angular_speed_limit_rad_per_s,
        # Also keeps the iterates off the Euler singularity at pitch = ±90 deg.
        max_tilt=min(c.max_tilt_rad, 1.4),
        rate_limit=c.time_step * np.repeat([c.force_rate_limit_N_per_s, c.torque_rate_limit_Nm_per_s], 3),
        route_margin=c.safety_margin_m + 0.03,
        route_z_range=(scenario.workspace.lower[2] + half[2] + 0.02,
                       scenario.workspace.upper[2] - half[2] - 0.02))
    if c.terminal_cost == "lqr":
        settings = dc.replace(settings, terminal_P=lqr_terminal_cost(settings))
    return dc.replace(settings, route=settings.route_from(scenario.start.xyz))


def make_planner(scenario):
    """The scenario's planner (``controller.planner``) for its problem (2)."""
    return scenario.controller.planner.make(mpc_settings(scenario))


def arbiter_settings(scenario) -> ArbiterSettings:
    c = scenario.controller
    return ArbiterSettings(
        policy=c.policy, time_step=c.time_step, delta_thr=c.delta_thr, K1=c.K1, K2=c.K2,
        K3=c.K3, d_thr=c.d_thr, v_thr=c.v_thr, nu_thr=c.nu_thr, u_r_max=robot_wrench_limits(scenario),
        mass=scenario.object.mass, inertia_diagonal=np.asarray(scenario.object.inertia_diagonal(), float),
        obstacles=robot_known(scenario, with_workspace=c.safe_stop_guards_workspace),
        points_O=object_surface_points(half_size(scenario)),
        human_grasp_O=np.asarray(scenario.human.grasp_offset_O, float),
        n_inferred=c.inferred_points, inferred_offset_m=c.inferred_offset_m,
        **{"safe_stop_cancels_human": c.safe_stop_cancels_human, "safe_stop_latch": c.safe_stop_latch,
           **_safe_policy(c.safety_filter)})


def _safe_policy(safety) -> dict:
    """The arbiter's admittance follower, release detection and memory of
    opposition (the safety layer's changes to policy (7)); none for the
    paper's literal controller."""
    if not isinstance(safety, BrakingBarrierConfig):
        return {}
    # The latch kept a braked object from creeping into the wall in increments;
    # the barrier does that now, and latched, the stop held a pair whose target
    # lies within d_thr of a wall at a standstill (Fig. 3: 12 s, 5 cm short).
    return {"safe_stop_latch": False,
            "follower_damping": np.repeat([safety.follower_damping_Ns_per_m,
                                           safety.follower_rot_damping_Nms_per_rad], 3),
            "release": ReleaseDetection(safety.release_force_N, safety.release_expected_share_N,
                                        safety.release_after_s, safety.release_rest_time_constant_s,
                                        safety.release_hold_s),
            "opposition": OppositionMemory(safety.trust_opposition_window_s, safety.trust_opposition_impulse_Ns)
            if safety.trust_opposition_window_s > 0 else None}


def barrier_settings(scenario) -> BarrierSettings | None:
    """The safety layer's settings, or None without one (``safety_filter: none``)."""
    safety = scenario.controller.safety_filter
    if not isinstance(safety, BrakingBarrierConfig):
        return None
    known = obstacle_set(scenario).known_to("robot")
    guard = safety.guard_workspace
    return BarrierSettings(
        time_step=safety.time_step_s, mass=scenario.object.mass,
        inertia_diagonal=np.asarray(scenario.object.inertia_diagonal(), float),
        gravity_W=np.asarray(scenario.simulation.gravity, float), u_r_max=robot_wrench_limits(scenario),
        u_h_max=human_wrench_limits(scenario), half_size=half_size(scenario),
        walls=tuple(o for o in known.all if o.kind == "wall"), boxes=tuple(o for o in known.all if o.kind == "box"),
        workspace_lower=np.asarray(scenario.workspace.lower, float) if guard else None,
        workspace_upper=np.asarray(scenario.workspace.upper, float) if guard else None,
        margin=safety.margin_m, max_speed=safety.max_speed_m_per_s,
        max_angular_speed=safety.max_angular_speed_rad_per_s)


def human_task(scenario, meshcat=None) -> HumanTask:
    h = scenario.human
    return HumanTask(
        time_step=scenario.controller.time_step, mass=scenario.object.mass,
        inertia_diagonal=scenario.object.inertia_diagonal(), start=scenario.start_state,
        goal_xyz=np.asarray(h.goal_xyz if h.goal_xyz else scenario.target.xyz, float),
        goal_rpy=np.radians(scenario.target.rpy_deg), seen=obstacle_set(scenario).known_to("human"),
        half_size=half_size(scenario), force_limit=h.force_limit_N, torque_limit=h.torque_limit_Nm,
        p=scenario.controller.p, meshcat=meshcat, robot_known=obstacle_set(scenario).known_to("robot"))


def bracing_distance(scenario) -> float:
    """How close to an obstacle it sees the scenario's human braces, m (0 for
    a human without bracing)."""
    model = scenario.human.model
    return model.obstacle_brace_distance_m if isinstance(model, BlendedHumanConfig) else 0.0


def make_sensor(scenario) -> ForceTorqueSensor:
    s = scenario.sensor
    faults = tuple(SensorFault(f.kind, f.start_s, f.duration_s if f.duration_s > 0 else np.inf,
                               np.asarray(f.bias, float)) for f in s.faults)
    return ForceTorqueSensor(scenario.controller.time_step, s.force_noise_N, s.torque_noise_Nm,
                             np.concatenate([s.force_bias_N, s.torque_bias_Nm]), s.dropout_probability, faults)


def ur5e_mount(scenario) -> Ur5eMount:
    r = scenario.robot
    return Ur5eMount(tuple(r.base.xyz), tuple(r.base.rpy_deg), tuple(r.grasp_offset_O), tuple(r.grasp_rpy_deg))
