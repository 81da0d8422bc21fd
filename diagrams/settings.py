"""What several systems share, derived from several sections of a scenario:
the wrench boxes U^r and U^h, the object's half size and mass properties,
the obstacle sets, the UR5e's mount, gathered as the
:class:`~cotransport.systems.interfaces.TransportTask` every variant that
builds part of the diagram is given (and the human's :class:`HumanTask`).

Each system's own settings come from its own config with this task
(``scenario.controller.mpc.settings(task)``, ...); :func:`mpc_settings` and
:func:`arbiter_settings` are those, for a whole scenario. What the arm can
deliver (:func:`arm_limits`) is the arm's, with the one cache of what the
UR5e's joints certify (:data:`CAPABILITIES`: this process's, and on disk).
"""

import numpy as np

from cotransport.cache import DiskStore
from cotransport.systems.arbiter import ArbiterSettings
from cotransport.systems.arm import CapabilityCache, Ur5eMount
from cotransport.systems.humans import HumanTask
from cotransport.systems.interfaces import ArmLimits, TransportTask
from cotransport.systems.model import MAX_STEP_S, Obstacle, ObstacleSet, RigidBodyParameters
from cotransport.systems.mpc import MpcSettings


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


def ur5e_mount(scenario) -> Ur5eMount:
    r = scenario.robot
    return Ur5eMount(tuple(r.base.xyz), tuple(r.base.rpy_deg), tuple(r.grasp_offset_O), tuple(r.grasp_rpy_deg))


def fine_period(scenario) -> float:
    """The fastest controller's period, s: the safety filter's (Ts without
    one), or the human's hand's where it holds its wrench for less."""
    Ts = scenario.controller.time_step
    hand = getattr(scenario.human.model, "wrench_period_s", None)
    return min(Ts, scenario.controller.safety_filter.period_s(Ts), Ts if hand is None else hand(Ts))


def driven_parameters(scenario, params=None):
    """The body the robot's wrench moves (``robot.arm.driven``: the object, or
    its admittance's body), or None where the arm variant does not say."""
    driven = getattr(scenario.robot.arm, "driven", None)  # optional in ArmVariant
    return None if driven is None else driven(rigid_body_parameters(scenario) if params is None else params)


def transport_task(scenario) -> TransportTask:
    """The task the arm, the safety filter, the arbiter and the MPC are built for."""
    params = rigid_body_parameters(scenario)
    return TransportTask(
        time_step_s=scenario.controller.time_step, params=params, driven_params=driven_parameters(scenario, params),
        start=scenario.start_state, target=scenario.target_state, half_size=half_size(scenario),
        u_r_max=robot_wrench_limits(scenario), u_h_max=human_wrench_limits(scenario),
        obstacles=obstacle_set(scenario), mount=ur5e_mount(scenario),
        human_grasp_O=np.asarray(scenario.human.grasp_offset_O, float), simulate_arm=scenario.robot.simulate_arm,
        fine_period_s=fine_period(scenario), max_step_s=MAX_STEP_S / max(1, int(scenario.simulation.integration_substeps)))


# What the UR5e's joints certified, per task: the builder's and the guarantee's,
# in this process and on disk (cotransport/cache.py).
CAPABILITIES = CapabilityCache(DiskStore("capability"))


def arm_limits(scenario, task: TransportTask | None = None) -> ArmLimits:
    """What the scenario's arm can deliver for its task (``robot.arm.limits``)."""
    return scenario.robot.arm.limits(transport_task(scenario) if task is None else task, CAPABILITIES)


def human_task(scenario, meshcat=None) -> HumanTask:
    h = scenario.human
    load = driven_parameters(scenario)  # the load it feels
    return HumanTask(
        time_step_s=scenario.controller.time_step, mass=scenario.object.mass,
        inertia_diagonal=scenario.object.inertia_diagonal(), start=scenario.start_state,
        goal_xyz=np.asarray(h.goal_xyz if h.goal_xyz else scenario.target.xyz, float),
        goal_rpy=np.radians(scenario.target.rpy_deg), seen=obstacle_set(scenario).known_to("human"),
        half_size=half_size(scenario), force_limit=h.force_limit_N, torque_limit=h.torque_limit_Nm,
        p=scenario.controller.p, meshcat=meshcat, robot_known=obstacle_set(scenario).known_to("robot"),
        load_mass_kg=None if load is None else load.mass,
        load_damping_N_s_per_m=0.0 if load is None else load.damping_N_s_per_m)


def mpc_settings(scenario) -> MpcSettings:
    """Problem (2) of a scenario (``controller.mpc`` for its task)."""
    return scenario.controller.mpc.settings(transport_task(scenario))


def arbiter_settings(scenario) -> ArbiterSettings:
    """The arbiter's settings of a scenario (``controller.arbiter`` with its policy and task)."""
    return scenario.controller.arbiter.settings(scenario.controller.policy, transport_task(scenario))
