"""Variants by type: tags, the earlier schema's names and flat keys, --set, defaults in force."""

import textwrap
import warnings

import numpy as np
import pytest

from cotransport.diagrams.builder import MakeCollaborativeTransportDiagram
from cotransport.diagrams.scenario import (Scenario, ScenarioDeprecationWarning, ScenarioError,
                                           apply_overrides, load_scenario, save_scenario, shipped_scenario)
from cotransport.diagrams.settings import mpc_settings
from cotransport.diagrams.variants import HUMAN_MODELS, PLANNERS, POLICIES, shorthands
from cotransport.systems.humans import BlendedHumanConfig, ReplayHumanConfig
from cotransport.systems.mpc import ReferencePlannerConfig, SparseMpcConfig
from cotransport.systems.policies import MpcOnlyConfig, TrustSafeStopConfig


def _write(tmp_path, text, name="s.yaml"):
    path = tmp_path / name
    path.write_text(textwrap.dedent(text))
    return path


def test_a_file_of_the_earlier_schema_loads_as_the_tagged_one_with_one_warning_per_key(tmp_path):
    csv = _write(tmp_path, "t,Fx,Fy,Fz,tx,ty,tz\n0,1,0,0,0,0,0\n", "push.csv")
    old = _write(tmp_path, """
        human: {model: replay, replay_csv: push.csv, force_limit_N: 60.0}
        controller: {policy: trust_safe_stop_io, planner: sparse}
        """, "old.yaml")
    new = _write(tmp_path, """
        human: {model: !ReplayHumanConfig {csv: push.csv}, force_limit_N: 60.0}
        controller: {policy: !TrustSafeStopConfig {inferred_zone: true}, planner: !SparseMpcConfig {}}
        """, "new.yaml")
    with pytest.warns(ScenarioDeprecationWarning) as record:
        a = load_scenario(old, check_reach=False)
    messages = [str(w.message) for w in record]
    assert len(messages) == 3 and all("\n" not in m and str(old) in m for m in messages)
    assert any("human.model" in m and "replay_csv" in m for m in messages)
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        b = load_scenario(new, check_reach=False)
    assert a == b
    assert a.human.model == ReplayHumanConfig(csv=str(csv.resolve()))
    assert a.controller.policy == TrustSafeStopConfig(inferred_zone=True) and a.controller.policy.name == "trust_safe_stop_io"
    assert isinstance(a.controller.planner, SparseMpcConfig) and a.human.force_limit_N == 60.0


def test_flat_blended_fields_move_into_the_model(tmp_path):
    path = _write(tmp_path, "human: {leadership: 1.0, obstacle_reaction: khatib}\n")
    with pytest.warns(ScenarioDeprecationWarning, match="leadership, obstacle_reaction"):
        scenario = load_scenario(path, check_reach=False)
    assert scenario.human.model == BlendedHumanConfig(leadership=1.0, obstacle_reaction="khatib")


@pytest.mark.parametrize("text, field, words", [
    ("controller: {policy: bold}\n", "controller.policy", "must be one of trust_safe_stop"),
    ("controller: {policy: !Bold {}}\n", "controller.policy", "unknown tag !Bold"),
    ("controller: {planner: !FastMpcConfig {qp_solver: osqp}}\n", "controller.planner.qp_solver", "daqp"),
    ("human: {model: !BlendedHumanConfig {leadership: 2}}\n", "human.model.leadership", "must be in [0, 1]"),
    ("human: {model: !BlendedHumanConfig {lead: 1}}\n", "human.model.lead", "unknown field"),
    ("human: {leadrship: 1}\n", "human.leadrship", "unknown field"),
    ("human: {model: !ReplayHumanConfig {}}\n", "human.model.csv", "needs a CSV file"),
])
def test_bad_variants_name_the_field(tmp_path, text, field, words):
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", ScenarioDeprecationWarning)
        with pytest.raises(ScenarioError) as info:
            load_scenario(_write(tmp_path, text), check_reach=False)
    assert f"field '{field}'" in str(info.value) and words in str(info.value), str(info.value)


def test_set_takes_todays_keys_names_and_tags():
    scenario = Scenario()
    apply_overrides(scenario, {"controller.policy": "mpc_only", "controller.planner": "reference",
                               "human.obstacle_reaction": "khatib", "human.model.leadership": "0.5"})
    assert scenario.controller.policy == MpcOnlyConfig()
    assert scenario.controller.planner == ReferencePlannerConfig()
    assert scenario.human.model.obstacle_reaction == "khatib" and scenario.human.model.leadership == 0.5
    apply_overrides(scenario, {"controller.policy": "!TrustSafeStopConfig {inferred_zone: true}"})
    assert scenario.controller.policy == TrustSafeStopConfig(inferred_zone=True)
    apply_overrides(scenario, {"human.model": "replay", "human.replay_csv": "push.csv"})
    assert scenario.human.model == ReplayHumanConfig(csv="push.csv")
    for bad in ({"controller.policy": "reckless"}, {"human.model.nope": "1"}, {"controller.policy": "!Nope {}"}):
        with pytest.raises(ScenarioError):
            apply_overrides(Scenario(), bad)


def test_every_variant_round_trips_through_a_saved_file(tmp_path):
    for kinds, field in ((HUMAN_MODELS, "human.model"), (POLICIES, "controller.policy"),
                         (PLANNERS, "controller.planner")):
        for name in shorthands(kinds):
            scenario = Scenario()
            apply_overrides(scenario, {field: name})
            if name == "replay":
                scenario.human.model.csv = "/tmp/x.csv"
            save_scenario(scenario, tmp_path / "s.yaml")
            with warnings.catch_warnings():
                warnings.simplefilter("error")
                again = load_scenario(tmp_path / "s.yaml", check_reach=False)
            assert again == scenario, name


def test_the_documented_defaults_are_the_ones_in_force():
    """Each default has one home: the systems built from Scenario() carry the
    values documented on the config dataclasses."""
    scenario = load_scenario(shipped_scenario("default"), check_reach=False)
    scenario.robot.simulate_arm = False
    diagram = MakeCollaborativeTransportDiagram(scenario)
    human = diagram.GetSubsystemByName("human")
    assert human.config == BlendedHumanConfig()  # noise 0.1 N / 0.002 N·m, 200 N/m, ...
    assert (human.config.force_noise_N, human.config.torque_noise_Nm) == (0.1, 0.002)
    mpc = diagram.GetSubsystemByName("mpc").settings
    c = Scenario().controller
    assert mpc.max_tilt == c.max_tilt_rad == 0.5
    assert mpc.speed_limit == c.speed_limit_m_per_s and mpc.safety_margin == c.safety_margin_m
    np.testing.assert_array_equal(mpc.u_max, [170, 170, 170, 25, 25, 25])
    arbiter = diagram.GetSubsystemByName("arbiter").settings
    assert arbiter.policy == TrustSafeStopConfig()
    assert (arbiter.delta_thr, arbiter.K2, arbiter.d_thr) == (c.delta_thr, c.K2, c.d_thr)
    assert mpc_settings(scenario).horizon == mpc.horizon == c.horizon
