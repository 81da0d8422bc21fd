"""Which U^h the robot certifies (diagrams/guarantee.py, cotransport check),
the UR5e's torque map against its inverse dynamics, and the dynamic arm's
filter held against a human at the certified U^h."""

import json

import numpy as np
import pytest

from cotransport.cli import main as cli_main
from cotransport.diagrams.guarantee import guarantee
from cotransport.diagrams.run import simulate
from cotransport.diagrams.scenario import load_scenario, shipped_scenario
from cotransport.diagrams.settings import half_size, obstacle_set, rigid_body_parameters, transport_task, ur5e_mount
from cotransport.systems.model.obstacles import object_box_penetrations
from cotransport.systems.arbiter.policies import FollowerConfig
from cotransport.systems.arm.ur5e import TORQUE_LIMITS_NM, initial_joint_positions
from cotransport.systems.arm.capability import TORQUE_RESERVE, certified_scale, route_states, torque_map
from cotransport.systems.arm.plant import make_arm_plant, weight_shares

from test_safety import _PushingHumanConfig, _pushing_human_registered  # noqa: F401 (the fixture)


@pytest.mark.parametrize("name", ["default", "fig3_box_known_to_human", "fig4_wall_unknown_to_human"])
def test_with_the_kinematic_arm_every_shipped_scene_is_covered(name):
    entry = guarantee(load_scenario(shipped_scenario(name)))
    assert entry["covered"] and entry["certified_human_force_N"] >= 70.0 and entry["certified_human_torque_Nm"] >= 10


def test_the_paper_s_literal_controller_certifies_nothing():
    entry = guarantee(load_scenario(shipped_scenario("default"), **{"controller.safety_filter": "none",
                                                                    "controller.arbiter": "paper"}))
    assert not entry["covered"] and entry["certified_human_force_N"] == 0


def test_the_capability_cache_keys_by_what_decides_the_capability():
    """The same task gives the same key; what certify reads changes it (an
    obstacle, the brake ratio, the yaw band, the speed box); what it does not
    read (Ts, simulating the kinematic arm) does not."""
    import dataclasses as dc
    from cotransport.systems.arm import CapabilityCache
    from cotransport.systems.arm.capability import CertificationSettings
    scenario = load_scenario(shipped_scenario("fig4_wall_unknown_to_human"), **{"robot.arm": "dynamic"})
    task = transport_task(scenario)
    settings = CertificationSettings(1.2, 0.05, 0.05, (0.29,) * 3 + (0.3,) * 3)
    key = CapabilityCache.key(task, settings)
    assert key == CapabilityCache.key(transport_task(scenario), settings)
    assert key == CapabilityCache.key(dc.replace(task, time_step_s=0.1, simulate_arm=False), settings)
    for changed in (dc.replace(settings, brake_ratio=1.3), dc.replace(settings, yaw_allowance=0.1),
                    dc.replace(settings, speeds=(0.3,) * 6)):
        assert key != CapabilityCache.key(task, changed)
    scenario.obstacles[0].center = [c + 1e-9 for c in scenario.obstacles[0].center]  # the panel, a nanometre away
    assert key != CapabilityCache.key(transport_task(scenario), settings)


def test_the_torque_map_is_the_arm_s_inverse_dynamics():
    """At a posture of Fig. 4's start, the affine map's torque for random
    commands and human wrenches equals the computed-torque feed-forward
    computed directly (an independent evaluation through the plant), at rest."""
    scenario = load_scenario(shipped_scenario("fig4_wall_unknown_to_human"), **{"robot.arm": "dynamic"})
    mount = ur5e_mount(scenario)
    model, _, body = make_arm_plant(mount, rigid_body_parameters(scenario), 0.0)
    context = model.CreateDefaultContext()
    S = scenario.start_state
    q = initial_joint_positions(mount, S)
    _, share = weight_shares(scenario.robot.grasp_offset_O, scenario.human.grasp_offset_O)
    m = torque_map(model, context, body, q, S, 10.0, scenario.object.inertia_diagonal(),
                   scenario.human.grasp_offset_O, share)
    # Independent: the whole arm-and-object plant's inverse dynamics with the object's
    # acceleration from u^r + u^h, less the human's wrench and weight share through the grasp.
    from pydrake.multibody.tree import JacobianWrtVariable, MultibodyForces
    from cotransport.systems.arm.plant import GRAVITY_W
    rng = np.random.default_rng(0)
    model.SetPositions(context, q)
    J = model.CalcJacobianSpatialVelocity(context, JacobianWrtVariable.kV, body.body_frame(), np.zeros(3),
                                          model.world_frame(), model.world_frame())
    J_h = model.CalcJacobianTranslationalVelocity(context, JacobianWrtVariable.kV, body.body_frame(),
                                                  np.asarray(scenario.human.grasp_offset_O), model.world_frame(),
                                                  model.world_frame())
    forces = MultibodyForces(model)
    model.CalcForceElementsContribution(context, forces)
    inertia = np.asarray(scenario.object.inertia_diagonal())
    for _ in range(5):
        u, w = rng.uniform(-1, 1, 6) * [100, 100, 100, 15, 15, 15], rng.uniform(-1, 1, 6) * [70, 70, 70, 10, 10, 10]
        total = u + w
        qdd = np.linalg.lstsq(J, np.concatenate([(total[3:6] / inertia), total[0:3] / 10.0]), rcond=None)[0]
        expected = (model.CalcInverseDynamics(context, qdd, forces) - J_h.T @ (-share * 10.0 * GRAVITY_W)
                    - J.T @ np.concatenate([w[3:6], w[0:3]]))
        np.testing.assert_allclose(m.b0 + m.A @ u + m.B @ w, expected, atol=1e-8)


def _oracle_torque(model, context, body, q, S, V, w, d, share, human_grasp_O):
    """The joint torques the admittance's feed-forward needs at posture q,
    the object moving at V (its centre's velocity W, its body rates) under
    the net wrench w with the human's d (force W, torque O): the plant's own
    inverse dynamics with the free body's acceleration, J-dot v by a central
    difference of the Jacobian, less the human's wrench and weight share."""
    from pydrake.multibody.tree import JacobianWrtVariable, MultibodyForces
    from cotransport.systems.arm.plant import GRAVITY_W
    from cotransport.systems.model import rotation_matrix_WB
    world, frame = model.world_frame(), body.body_frame()

    def jacobian(qq):
        model.SetPositions(context, qq)
        return model.CalcJacobianSpatialVelocity(context, JacobianWrtVariable.kV, frame, np.zeros(3), world, world)

    R = rotation_matrix_WB(S[3:6])
    inertia = np.diag(body.default_spatial_inertia().CalcRotationalInertia().CopyToFullMatrix3())
    mass = body.default_mass()
    J = jacobian(q)
    v = np.linalg.solve(J, np.concatenate([R @ V[3:6], V[0:3]]))
    h = 1e-6
    J_dot_v = (jacobian(q + h * v) - jacobian(q - h * v)) / (2 * h) @ v
    w_O = V[3:6]
    alpha_O = (w[3:6] - np.cross(w_O, inertia * w_O)) / inertia
    qdd = np.linalg.solve(J, np.concatenate([R @ alpha_O, w[0:3] / mass]) - J_dot_v)
    model.SetPositions(context, q)
    model.SetVelocities(context, v)
    forces = MultibodyForces(model)
    model.CalcForceElementsContribution(context, forces)
    J_h = model.CalcJacobianTranslationalVelocity(context, JacobianWrtVariable.kV, frame, np.asarray(human_grasp_O),
                                                  world, world)
    tau = (model.CalcInverseDynamics(context, qdd, forces) - J_h.T @ (-share * mass * GRAVITY_W)
           - J.T @ np.concatenate([R @ d[3:6], d[0:3]]))
    model.SetVelocities(context, np.zeros(6))
    return tau


@pytest.mark.parametrize("which", ["start", "worst"])
def test_a_posture_s_certified_scale_holds_at_the_speed_box_s_corners(which):
    """The independent oracle: at Fig. 4's start posture and at the posture
    that sets its scale (a corner of the region, tilted), with the filter's
    net wrench and the human at the certified scale, every corner of the
    filter's speed box keeps every joint within its share of the rating
    (the plant's inverse dynamics, velocity terms and all), and some corner
    comes near it (the bound is not loose); the velocity terms alone stay
    within their bound at every corner. (Each joint at its worst corner of the
    net box and the human's: the torque is affine in both.)"""
    import itertools
    from cotransport.systems.arm.capability import certification_postures, speed_box, yaw_band
    scenario = load_scenario(shipped_scenario("fig4_wall_unknown_to_human"), **{"robot.arm": "dynamic"})
    arm, task = scenario.robot.arm, transport_task(scenario)
    mount = ur5e_mount(scenario)
    model, _, body = make_arm_plant(mount, rigid_body_parameters(scenario), 0.0)
    context = model.CreateDefaultContext()
    _, share = weight_shares(scenario.robot.grasp_offset_O, scenario.human.grasp_offset_O)
    speeds = speed_box(arm.filter_max_speed_m_per_s, arm.filter_max_angular_speed_rad_per_s)
    states, postures, _, _ = certification_postures(task, arm.filter_max_tilt_rad,
                                                    yaw_band(task, arm.filter_yaw_allowance_rad))

    def scale_of(k):
        m = torque_map(model, context, body, postures[k], states[k], task.params.mass,
                       task.params.inertia_diagonal, task.human_grasp_O, share, speeds)
        return certified_scale(m, task.u_r_max, task.u_h_max, arm.brake_ratio), m
    k = 0 if which == "start" else int(np.argmin([scale_of(i)[0] for i in range(len(states))]))
    lam, m = scale_of(k)
    q, S = postures[k], states[k]
    assert 0.1 < lam < 1.0
    u_h = lam * task.u_h_max
    u_net = (arm.brake_ratio - 1.0) * u_h
    limit = (1.0 - TORQUE_RESERVE) * TORQUE_LIMITS_NM
    worst = np.zeros(6)
    for signs in itertools.product((-1.0, 1.0), repeat=6):
        V = np.array(signs) * speeds
        rest = _oracle_torque(model, context, body, q, S, V, np.zeros(6), np.zeros(6), share, task.human_grasp_O)
        still = _oracle_torque(model, context, body, q, S, np.zeros(6), np.zeros(6), np.zeros(6), share,
                               task.human_grasp_O)
        assert np.all(np.abs(rest - still) <= m.velocity + 1e-6)  # the velocity terms within their bound
        for joint in range(6):
            for side in (-1.0, 1.0):
                # The corner of the two boxes that loads this joint most, this way.
                w = side * np.sign(m.A[joint]) * u_net
                d = -side * np.sign(m.A[joint] - m.B[joint]) * u_h
                tau = _oracle_torque(model, context, body, q, S, V, w, d, share, task.human_grasp_O)
                worst[joint] = max(worst[joint], abs(tau[joint]))
    assert np.all(worst <= limit + 1e-6)
    # Near it: the velocity terms' bound (sum |Q_ij| s_i s_j) exceeds their
    # largest value at the corners by up to a tenth of the binding joint's share.
    assert np.max(worst / limit) > 0.85


def test_the_routes_join_start_and_target():
    scenario = load_scenario(shipped_scenario("fig4_wall_unknown_to_human"))
    states = route_states(transport_task(scenario))
    assert np.allclose(states[0, 0:3], scenario.start.xyz) and np.allclose(states[-1, 0:3], scenario.target.xyz)
    assert np.max(np.linalg.norm(np.diff(states[:, 0:3], axis=0), axis=1)) <= 0.02 + 1e-9 or len(states) > 30


def test_check_says_before_the_run_that_the_ur5e_cannot_hold_fig4_s_human(capsys):
    scene = str(shipped_scenario("fig4_wall_unknown_to_human"))
    assert cli_main(["check", scene, "--set", "robot.arm=dynamic"]) == 1
    first, verdict = capsys.readouterr().out.strip().split("\n")
    entry = json.loads(first)
    assert not entry["covered"] and 5.0 < entry["certified_human_force_N"] < 70.0
    assert "NOT covered" in verdict and "shoulder lift" in entry["reason"] + verdict
    assert cli_main(["check", scene]) == 0  # the kinematic arm covers it
    assert cli_main(["check", "no_such_file.yaml"]) == 2


@pytest.mark.slow
def test_fig4_with_the_dynamic_arm_and_the_certified_human_is_collision_free_at_the_target():
    scene = load_scenario(shipped_scenario("fig4_wall_unknown_to_human"), **{"robot.arm": "dynamic"})
    entry = guarantee(scene)
    scene.human.force_limit_N = entry["certified_human_force_N"]
    scene.human.torque_limit_Nm = entry["certified_human_torque_Nm"]
    summary = simulate(scene).summary
    assert summary["collision_free"] and summary["reached_target"]
    assert summary["guarantee"]["covered"] and summary["guarantee"]["certified_fraction"] == 1.0
    assert summary["arm"]["torque_saturated_s"] == 0.0


@pytest.mark.slow
def test_the_dynamic_arm_pushed_toward_a_panel_at_the_certified_U_h_keeps_out():
    """A steady push at the certified U^h toward Fig. 4's panel, with full
    certified torque, the robot adding the push (the follower policy): the
    real object keeps the filter's margin less the arm's tracking error."""
    scene = load_scenario(shipped_scenario("fig4_wall_unknown_to_human"), **{"robot.arm": "dynamic"})
    entry = guarantee(scene)
    F, T = entry["certified_human_force_N"], entry["certified_human_torque_Nm"]
    scene.human.force_limit_N, scene.human.torque_limit_Nm = F, T
    scene.human.model = _PushingHumanConfig((0.0, -F, 0.0), (T, T, T))
    scene.controller.policy = FollowerConfig()
    scene.simulation.stall_timeout_s = 0.0
    result = simulate(scene, duration_s=4.0)
    summary = result.summary
    panel = obstacle_set(scene).known_to("robot").all[0]
    depth = np.max(object_box_penetrations(np.column_stack([result.log[n] for n in
                                                            ("x", "y", "z", "roll", "pitch", "yaw", "vx", "vy", "vz",
                                                             "wx", "wy", "wz")]), half_size(scene), panel))
    tracking = summary["arm"]["max_tracking_error_m"]
    assert depth <= -scene.controller.safety_filter.margin_m + tracking + 1e-6
    assert summary["arm"]["torque_saturated_s"] == 0.0 and summary["guarantee"]["certified_fraction"] == 1.0
    assert tracking < 0.001


def _crate(y_centre):
    from cotransport.diagrams.schema import ObstacleConfig
    return ObstacleConfig(name="crate", kind="box", known_by="both", center=[0.55, y_centre, 0.45], size=[0.2, 0.1, 0.2])


@pytest.mark.parametrize("where", ["start", "target"])
def test_a_start_or_target_the_filter_cannot_certify_is_refused_at_load(tmp_path, where):
    """The promise starts at a certified state (a red team drove the object
    into a box from a start 21 mm away with margin_m 30 mm, never certified);
    and the object can arrive only where a certificate holds. 1 mm beyond the
    margin both load."""
    from cotransport.diagrams.scenario import ScenarioError, save_scenario
    scenario = load_scenario(shipped_scenario("default"), check_reach=False)
    scenario.start.xyz, scenario.target.xyz = [0.55, 0.35, 0.45], [0.55, -0.35, 0.45]
    scenario.controller.safety_filter.margin_m = 0.03
    side = 1.0 if where == "start" else -1.0
    for gap, refused in ((0.021, True), (0.045, False)):
        # The object's half width along y is 0.15 m, the crate's 0.05 m.
        scenario.obstacles = [_crate(side * (0.35 - 0.15 - gap - 0.05))]
        path = save_scenario(scenario, tmp_path / f"{where}_{gap}.yaml") or tmp_path / f"{where}_{gap}.yaml"
        if refused:
            with pytest.raises(ScenarioError, match=f"controller.safety_filter.margin_m.*at the {where}"):
                load_scenario(path, check_reach=False)
        else:
            load_scenario(path, check_reach=False)


def test_an_unguarded_workspace_is_not_covered_and_a_tilt_bound_at_the_singularity_is_refused():
    from cotransport.diagrams.scenario import ScenarioError
    entry = guarantee(load_scenario(shipped_scenario("default"),
                                    **{"controller.safety_filter.guard_workspace": False}))
    assert not entry["covered"] and entry["certified_human_force_N"] == 0 and "guard_workspace" in entry["reason"]
    with pytest.raises(ScenarioError, match="max_tilt_rad"):
        load_scenario(shipped_scenario("default"), **{"controller.safety_filter.max_tilt_rad": 1.5705})
    load_scenario(shipped_scenario("default"), **{"controller.safety_filter.max_tilt_rad": 1.5})


@pytest.mark.parametrize("name", ["default", "fig3_box_known_to_human", "fig4_wall_unknown_to_human"])
def test_the_certified_postures_stay_on_the_start_posture_s_branch(name):
    """Along every route the certified postures start at the arm's start
    posture (its IK solution, refined), hold the grasp (the plant's forward kinematics), and move on
    continuously: no 2 cm step turns a joint by more than 0.25 rad (a change
    of IK branch turns the shoulder by a radian or more; at the smallest
    singular value allowed, 0.08, 2 cm is at most 0.35 rad across all joints)."""
    from cotransport.systems.arm.capability import certification_postures, routes, yaw_band
    from cotransport.systems.arm.ur5e import GRASP_FRAME, object_pose, plant_for
    scenario = load_scenario(shipped_scenario(name), **{"robot.arm": "dynamic"})
    arm, task = scenario.robot.arm, transport_task(scenario)
    states, postures, _, reason = certification_postures(task, arm.filter_max_tilt_rad,
                                                         yaw_band(task, arm.filter_yaw_allowance_rad))
    assert reason == ""
    plant = plant_for(task.mount)
    context = plant.CreateDefaultContext()
    q0 = initial_joint_positions(task.mount, task.start)
    first = 0
    for route in routes(task):
        q = postures[first:first + len(route)]
        np.testing.assert_allclose(states[first:first + len(route)], route)
        np.testing.assert_allclose(q[0], q0, atol=0.01)  # the start's IK, refined by Newton to 1e-9
        assert np.max(np.abs(np.diff(q, axis=0))) < 0.25
        for qk, S in zip(q[::5], route[::5]):
            plant.SetPositions(context, qk)
            X = plant.GetFrameByName(GRASP_FRAME).CalcPoseInWorld(context)
            wanted = object_pose(S) @ task.mount.X_OG
            assert np.linalg.norm(X.translation() - wanted.translation()) < 1e-6
            assert np.allclose(X.rotation().matrix(), wanted.rotation().matrix(), atol=1e-6)
        first += len(route)


def test_a_yawed_start_is_certified_with_the_dynamic_arm():
    """The default scene with the object yawed 5 degrees at the start: the
    filter keeps the whole object within the certified region plus its level
    half size, and the yawed object reaches 2 cm further along y; the region
    is grown by that much at the ends, so the embedded filter holds a
    certificate at the start at rest (before, it never held one: the study
    scenes' yawed starts stalled)."""
    from cotransport.diagrams.settings import arm_limits
    from cotransport.systems.arm.capability import attitude_excess
    from cotransport.systems.safety import SafetyStatus
    scenario = load_scenario(shipped_scenario("default"), **{"robot.arm": "dynamic"})
    scenario.start.rpy_deg = [0.0, 0.0, 5.0]
    task = transport_task(scenario)
    limits = arm_limits(scenario, task)
    capability = limits.joints.along_the_way()
    assert capability.reason == "" and capability.scale > 0.1
    excess = attitude_excess(task)
    assert 0.02 < excess[1] < 0.03
    assert capability.region[1][1] >= task.start[1] + excess[1] + 0.01 - 1e-9
    step = scenario.controller.safety_filter.make(task, limits).step
    _, status, _ = step.decide(np.asarray(task.start, float), np.zeros(6), step.initial_memory(), np.zeros(6))
    assert SafetyStatus(status).feasible == 1.0
