"""Scenario files: the shipped ones load; every bad input gets one clear message."""

import textwrap

import numpy as np
import pytest

from cotransport.diagrams.scenario import (SCENARIO_DIR, Scenario, ScenarioError, apply_overrides, load_scenario,
                                           save_scenario, shipped_scenario)

SHIPPED = sorted(p.name for p in SCENARIO_DIR.glob("*.yaml"))


def test_the_three_required_scenarios_are_shipped():
    assert {"default.yaml", "fig3_box_known_to_human.yaml", "fig4_wall_unknown_to_human.yaml"} <= set(SHIPPED)


@pytest.mark.parametrize("name", SHIPPED)
def test_shipped_scenarios_load_with_reachability_checked(name):
    scenario = load_scenario(shipped_scenario(name))
    assert scenario.controller.time_step == 0.05 and scenario.controller.mpc.horizon == 20


def test_defaults_are_the_papers_table_one():
    c = Scenario().controller
    a = c.arbiter
    assert (c.time_step, c.mpc.horizon, c.p, a.d_thr, a.v_thr) == (0.05, 20, 0.5, 0.15, 0.05)
    assert (a.K1, a.K2, a.K3) == (1.0, 10.0, 0.005)
    assert a.nu_thr == pytest.approx(np.pi / 6)
    assert c.mpc.Q_s == [20, 20, 20, 1, 1, 1] and c.mpc.Q_i == [10, 10, 10, 100, 100, 100]
    assert Scenario().simulation.duration_s == 100.0


def test_a_saved_scenario_reloads_identically(tmp_path):
    original = load_scenario(shipped_scenario("fig3_box_known_to_human"), check_reach=False)
    save_scenario(original, tmp_path / "copy.yaml")
    again = load_scenario(tmp_path / "copy.yaml", check_reach=False)
    assert again == original


def _write(tmp_path, text):
    path = tmp_path / "bad.yaml"
    path.write_text(textwrap.dedent(text))
    return path


@pytest.mark.parametrize("text, field, words", [
    ("objct: {mass: 2}\n", "objct", "unknown field"),
    ("object: {mas: 2}\n", "object.mas", "unknown field"),
    ("object: {mass: heavy}\n", "object.mass", "expected a number"),
    ("object: {mass: -1.0}\n", "object.mass", "must be > 0"),
    ("object: {size: [0.6, 0.3]}\n", "object.size", "expected 3 numbers"),
    ("""
     obstacles:
       - {name: flat, kind: box, center: [0.5, 0, 1.0], size: [0.2, 0.0, 0.2]}
     """, "obstacles[0].size", "every side > 0"),
    ("""
     obstacles:
       - {name: pillar, kind: box, center: [0.55, 0.35, 0.45], size: [0.1, 0.1, 0.1]}
     """, "start.xyz", "inside obstacle 'pillar'"),
    ("""
     obstacles:
       - {name: on_goal, kind: box, center: [0.55, -0.35, 0.45], size: [0.1, 0.1, 0.1]}
     """, "target.xyz", "inside obstacle 'on_goal'"),
    ("""
     workspace: {lower: [-1.5, -1.5, 0.0], upper: [2.0, 1.5, 2.0]}
     target: {xyz: [-0.3, -0.35, 0.45]}
     """, "target.xyz", "cannot hold the object there"),
    ("""
     obstacles:
       - {name: beside_goal, kind: box, center: [0.55, -0.56, 0.45], size: [0.1, 0.1, 0.1]}
     """, "target.xyz", "closer than controller.mpc.safety_margin_m"),
    ("controller: {policy: bold}\n", "controller.policy", "must be one of"),
    ("obstacles: [{kind: cone}]\n", "obstacles[0].kind", "must be 'box' or 'wall'"),
    ("obstacles: [{kind: wall, normal: [0, 0, 0], point: [0, 0, -1]}]\n", "obstacles[0].normal", "nonzero"),
    ("simulation: {seed: 1.5}\n", "simulation.seed", "expected an integer"),
])
def test_bad_files_name_the_file_the_field_and_the_problem(tmp_path, text, field, words):
    path = _write(tmp_path, text)
    with pytest.raises(ScenarioError) as info:
        load_scenario(path)
    message = str(info.value)
    assert str(path) in message
    assert f"field '{field}'" in message
    assert words in message
    assert "\n" not in message


def test_missing_file_and_malformed_yaml(tmp_path):
    with pytest.raises(ScenarioError, match="no such file"):
        load_scenario(tmp_path / "nope.yaml")
    path = _write(tmp_path, "object: [unclosed\n")
    with pytest.raises(ScenarioError, match="not valid YAML"):
        load_scenario(path)


def test_the_paper_preset_of_the_planner_is_problem_2_without_additions(tmp_path):
    from cotransport.diagrams.scenario import load_scenario, save_scenario, shipped_scenario
    from cotransport.diagrams.settings import transport_task
    scenario = load_scenario(shipped_scenario("default"), check_reach=False, **{"controller.mpc": "paper"})
    mpc = scenario.controller.mpc
    assert mpc.terminal_cost == "none"
    assert mpc.speed_limit_m_per_s is None and mpc.force_rate_limit_N_per_s is None
    settings = mpc.settings(transport_task(scenario))
    assert settings.rate_limit is None and settings.terminal_P is None
    assert settings.speed_limit == float("inf") and settings.angular_speed_limit == float("inf")
    save_scenario(scenario, tmp_path / "paper.yaml")  # null stands for none, and reads back
    again = load_scenario(tmp_path / "paper.yaml", check_reach=False)
    assert again.controller.mpc == mpc


def test_a_number_with_an_exponent_and_no_dot_is_a_number_in_a_file_and_on_the_command_line(tmp_path):
    # YAML 1.1 reads 2e1 as text; a float field takes it as the number it spells.
    path = tmp_path / "s.yaml"
    path.write_text("simulation: {stall_timeout_s: 2e1}\ncontroller: {mpc: {speed_limit_m_per_s: 25e-2}}\n")
    scenario = load_scenario(path, check_reach=False)
    assert scenario.simulation.stall_timeout_s == 20.0 and scenario.controller.mpc.speed_limit_m_per_s == 0.25
    apply_overrides(scenario, {"simulation.stall_timeout_s": "3e0"})
    assert scenario.simulation.stall_timeout_s == 3.0
    with pytest.raises(ScenarioError, match="expected an integer"):
        apply_overrides(scenario, {"simulation.seed": "1e3"})  # not taken for an integer field
