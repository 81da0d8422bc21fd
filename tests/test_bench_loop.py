"""The paper's bench (studies/paper.py:BENCH): policy (7) through the UR5e's
admittance, the experiment's person (ImpedanceHuman). Closed-loop runs with
the real simulator: a standoff holds a person's force (40 N for 3 s not
yet: a strict xfail), a follower who agrees helps and is trusted, a bracing
person is not thrown; the guarantee says the filters do not model the
admittance."""

import numpy as np
import pytest

from cotransport.diagrams.guarantee import guarantee
from cotransport.diagrams.run import simulate
from cotransport.diagrams.scenario import Scenario, ScenarioError, apply_overrides
from cotransport.studies.configurations import configuration_overrides
from cotransport.studies.paper import BENCH

FOLLOWER = "!ImpedanceHumanConfig {leadership: 0.0}"
# A panel across the way that only the person sees (no way around it in y; over or under it in z).
PANEL = [{"name": "panel", "kind": "box", "known_by": "human", "center": [0.55, 0.05, 0.45], "size": [1.0, 0.1, 0.4]}]


def bench(configuration: str, obstacles: list, duration_s: float = 15.0) -> Scenario:
    s = Scenario()
    apply_overrides(s, {**configuration_overrides(configuration), **dict(BENCH), "human.model": FOLLOWER,
                        "start.xyz": [0.55, 0.45, 0.45], "target.xyz": [0.55, -0.45, 0.45], "obstacles": obstacles,
                        "simulation.duration_s": duration_s})
    return s


def human_force(log) -> np.ndarray:
    return np.sqrt(log["uh_Fx"] ** 2 + log["uh_Fy"] ** 2 + log["uh_Fz"] ** 2)


def longest_run_s(mask, dt: float) -> float:
    best = run = 0
    for above in mask:
        run = run + 1 if above else 0
        best = max(best, run)
    return best * dt


@pytest.mark.slow
def test_a_person_resisting_mpc_only_before_what_only_they_see_intervenes_for_3_s():
    """Above Table II's 30 N of an intervening force for 3 s at a stretch
    (measured: 3.3 s, a peak of 70.6 N: the person steering under the panel
    pushes down 30-35 N while the robot holds its margin above the
    workspace floor and pushes 20 N along its way; last session's 5.0 s came
    from the planner's margin bug, 65-79 N up)."""
    scenario = bench("mpc_only", PANEL)
    result = simulate(scenario)
    F = human_force(result.log)
    assert longest_run_s(F >= 30.0, scenario.controller.time_step) >= 3.0
    assert result.summary["collision_free"] and result.summary["end_reason"] != "diverged"


@pytest.mark.slow
@pytest.mark.xfail(strict=True, reason="issue 28's standoff of 40 N for 3 s: the mpc_only robot pushes 20 N "
                                        "((1 - p) u* of a plan of about 25 N per m of error through the "
                                        "admittance's damper) and the person's 40 N lasts 0.9 s")
def test_a_person_resisting_mpc_only_before_what_only_they_see_holds_a_standoff_of_40_N_for_3_s():
    scenario = bench("mpc_only", PANEL)
    result = simulate(scenario)
    F = human_force(result.log)
    assert longest_run_s(F >= 40.0, scenario.controller.time_step) >= 3.0


@pytest.mark.slow
def test_a_follower_who_agrees_never_resists_and_supplies_its_share_while_the_robot_carries_the_object():
    """Assumption 1 as a person: its force is along the motion, a share of the
    load's damper force (the default share 0.35 of D v), never against it."""
    scenario = bench("mpc_only", [])
    result = simulate(scenario)
    L = result.log
    v = np.stack([L["vx"], L["vy"], L["vz"]], axis=1)  # the object's level (roll, pitch, yaw stay near 0)
    F = np.stack([L["uh_Fx"], L["uh_Fy"], L["uh_Fz"]], axis=1)
    speed = np.linalg.norm(v, axis=1)
    moving = speed > 0.01
    along = np.einsum("ij,ij->i", F[moving], v[moving]) / speed[moving]
    assert along.min() > -1.0  # never against the motion (beyond its tremor)
    cruise = moving & (L["time"] > 2.0) & (L["human_leadership"] < 0.5)
    share = np.median(np.einsum("ij,ij->i", F[cruise], v[cruise]) / (400.0 * speed[cruise] ** 2))
    assert 0.25 < share < 0.45
    moved = np.hypot(L["x"][-1] - 0.55, L["y"][-1] - 0.45)
    assert moved > 0.5  # the pair carried it most of the way, at the admittance's pace


@pytest.mark.slow
def test_the_robot_trusts_a_follower_who_agrees():
    """Under trust_safe_stop on an empty bench, the follower meets the robot's
    estimate p u* closely enough that trust stays high once the pair moves
    (measured: alpha 0.31 at the start, 0.63 at 2 s, above 0.68 from 3 s on;
    a follower with no share keeps it at 0.31-0.49 for 12 s)."""
    result = simulate(bench("trust_safe_stop", []))
    L = result.log
    later = L["time"] > 3.0
    assert L["alpha"][later].min() > 0.6
    assert result.summary["end_reason"] != "diverged"


@pytest.mark.slow
def test_a_bracing_person_under_trust_safe_stop_is_not_thrown():
    """At alpha near 0 policy (7)'s follower term returns the person's force
    one period late; through the admittance's damping that is not a throw."""
    result = simulate(bench("trust_safe_stop", PANEL))
    assert result.summary["end_reason"] != "diverged" and result.error is None
    assert human_force(result.log).max() > 40.0  # they braced
    assert result.summary["max_speed_m_per_s"] < 0.5


def test_the_guarantee_says_the_filters_do_not_model_the_admittance():
    scenario = bench("trust_safe_stop+barrier", PANEL)
    entry = guarantee(scenario)
    assert entry["covered"] is False and "admittance" in entry["reason"]
    plain = Scenario()
    apply_overrides(plain, configuration_overrides("trust_safe_stop+barrier"))
    assert guarantee(plain)["covered"] is True


@pytest.mark.parametrize("field, value", [("virtual_mass_kg", 0.0), ("damping_N_s_per_m", -1.0),
                                          ("wrist_lowpass_time_constant_s", 0.0), ("inertia_compensation", 1.5)])
def test_a_bad_admittance_is_named(field, value):
    from cotransport.diagrams.scenario import validate
    s = Scenario()
    apply_overrides(s, {"robot.arm.admittance": {field: value}})
    with pytest.raises(ScenarioError, match=f"robot.arm.admittance.{field}"):
        validate(s, check_reach=False)


def _with_admittance(admittance: dict, **fields) -> Scenario:
    s = Scenario()
    apply_overrides(s, {**configuration_overrides("mpc_only"), **dict(BENCH), "human.model": FOLLOWER,
                        "simulation.duration_s": 3.0, "robot.arm.admittance": admittance, **fields})
    return s


def test_an_admittance_faster_than_the_ur5es_loop_is_refused_at_load():
    from cotransport.diagrams.scenario import validate
    # 0.5 kg under a 10 kg object's inertial reading: the low-pass closes in under half a millisecond.
    with pytest.raises(ScenarioError, match="robot.arm.admittance.*500 Hz"):
        validate(_with_admittance({"virtual_mass_kg": 0.5}), check_reach=False)
    # Each rate alone 2 ms or slower, the coupled loop's fastest mode 1.06 ms (a red team's case).
    with pytest.raises(ScenarioError, match="robot.arm.admittance"):
        validate(_with_admittance({"virtual_mass_kg": 1.0, "damping_N_s_per_m": 480.0,
                                   "wrist_lowpass_time_constant_s": 0.0226, "virtual_inertia_kg_m2": 0.05,
                                   "rotational_damping_N_m_s_per_rad": 20.0}), check_reach=False)
    validate(_with_admittance({}), check_reach=False)  # the defaults: 4.8 ms


def test_an_admittance_near_the_loops_limit_is_stepped_finely_enough_to_stay_accurate():
    """At a 2.1 ms time constant the object's steps shrink to half of it:
    the run agrees with one stepped four times finer."""
    stiff = {"virtual_mass_kg": 3.5, "wrist_lowpass_time_constant_s": 0.01}
    coarse = simulate(_with_admittance(stiff))
    fine = simulate(_with_admittance(stiff, **{"simulation.integration_substeps": 4}))
    assert coarse.error is None and coarse.log["y"][-1] < 0.45 - 0.01  # it moved
    for axis in ("x", "y", "z"):
        np.testing.assert_allclose(coarse.log[axis], fine.log[axis], atol=1e-5)


def test_a_hand_period_too_short_to_simulate_is_refused():
    from cotransport.diagrams.scenario import validate
    s = bench("mpc_only", [])
    apply_overrides(s, {"human.model.hand_period_s": 1e-9})
    with pytest.raises(ScenarioError, match="human.model.hand_period_s"):
        validate(s, check_reach=False)


def test_the_planner_predicts_the_body_the_admittance_makes_unless_told_the_object():
    from cotransport.diagrams.settings import mpc_settings
    scenario = bench("mpc_only", [])
    adm, m = scenario.robot.arm.admittance, scenario.object.mass
    p = mpc_settings(scenario).params
    assert p.mass == pytest.approx(adm.virtual_mass_kg + m) and p.damping_N_s_per_m == adm.damping_N_s_per_m
    assert p.rotational_damping_N_m_s_per_rad == adm.rotational_damping_N_m_s_per_rad
    J = np.array(scenario.object.inertia_diagonal())
    np.testing.assert_allclose(p.inertia_diagonal, adm.virtual_inertia_kg_m2 + J)
    apply_overrides(scenario, {"controller.mpc.model": "object"})
    p = mpc_settings(scenario).params
    assert p.mass == m and p.damping_N_s_per_m == 0.0
    plain = Scenario()  # no admittance: the object itself whatever the model
    assert mpc_settings(plain).params.mass == plain.object.mass and mpc_settings(plain).params.damping_N_s_per_m == 0.0
    from cotransport.diagrams.scenario import validate
    bad = Scenario()
    apply_overrides(bad, {"controller.mpc.model": "loop"})
    with pytest.raises(ScenarioError, match="controller.mpc.model.*'driven' or 'object'"):
        validate(bad, check_reach=False)
