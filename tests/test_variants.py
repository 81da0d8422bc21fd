"""Variants by type: tags and shorthands in files and --set alike, the earlier schema refused, defaults in force."""

import textwrap

import numpy as np
import pytest

from cotransport.diagrams.builder import MakeCollaborativeTransportDiagram
from cotransport.diagrams.scenario import (ArbiterConfig, Scenario, ScenarioError, apply_overrides, load_scenario,
                                           save_scenario, shipped_scenario)
from cotransport.diagrams.settings import mpc_settings
from cotransport.diagrams.variants import ARMS, HUMAN_MODELS, PLANNERS, POLICIES, SAFETY_FILTERS
from cotransport.systems.humans import BlendedHumanConfig, ReplayHumanConfig
from cotransport.systems.mpc import ReferencePlannerConfig, SparseMpcConfig
from cotransport.systems.arbiter.policies import MpcOnlyConfig, TrustSafeStopConfig


def _write(tmp_path, text, name="s.yaml"):
    path = tmp_path / name
    path.write_text(textwrap.dedent(text))
    return path


def test_a_shorthand_in_a_file_loads_as_the_tagged_variant(tmp_path):
    csv = _write(tmp_path, "t,Fx,Fy,Fz,tx,ty,tz\n0,1,0,0,0,0,0\n", "push.csv")
    short = _write(tmp_path, """
        human: {model: replay, force_limit_N: 60.0}
        controller: {policy: trust_safe_stop_io, planner: sparse, arbiter: paper, safety_filter: none}
        """, "short.yaml")
    tagged = _write(tmp_path, """
        human: {model: !ReplayHumanConfig {csv: push.csv}, force_limit_N: 60.0}
        controller:
          policy: !TrustSafeStopConfig {inferred_zone: true}
          planner: !SparseMpcConfig {}
          arbiter: {safe_stop_latch: true, admittance_follower: false, release_detection: false,
                    opposition_memory: false}
          safety_filter: !NoSafetyFilterConfig {}
        """, "tagged.yaml")
    a = load_scenario(short, check_reach=False, **{"human.model.csv": str(csv.resolve())})
    b = load_scenario(tagged, check_reach=False)
    assert a == b
    assert b.human.model == ReplayHumanConfig(csv=str(csv.resolve()))  # relative to the file
    assert a.controller.policy == TrustSafeStopConfig(inferred_zone=True) and a.controller.policy.name == "trust_safe_stop_io"
    assert isinstance(a.controller.planner, SparseMpcConfig) and a.human.force_limit_N == 60.0
    assert a.controller.arbiter == ArbiterConfig(**ArbiterConfig.shorthands["paper"])


@pytest.mark.parametrize("text, field", [
    ("human: {leadership: 1.0}\n", "human.leadership"),  # the earlier, flat human
    ("human: {model: replay, replay_csv: push.csv}\n", "human.replay_csv"),
    ("controller: {delta_thr: 20}\n", "controller.delta_thr"),  # now controller.arbiter.delta_thr
    ("controller: {safety_filter: !BrakingBarrierConfig {release_force_N: 2}}\n",
     "controller.safety_filter.release_force_N"),  # now controller.arbiter.release.force_N
])
def test_the_earlier_schema_is_refused_naming_the_field(tmp_path, text, field):
    with pytest.raises(ScenarioError) as info:
        load_scenario(_write(tmp_path, text), check_reach=False)
    assert f"field '{field}'" in str(info.value) and "unknown field" in str(info.value), str(info.value)


@pytest.mark.parametrize("text, field, words", [
    ("controller: {policy: bold}\n", "controller.policy", "must be one of trust_safe_stop"),
    ("controller: {policy: !Bold {}}\n", "controller.policy", "unknown tag !Bold"),
    ("controller: {planner: !FastMpcConfig {qp_solver: osqp}}\n", "controller.planner.qp_solver", "daqp"),
    ("human: {model: !BlendedHumanConfig {leadership: 2}}\n", "human.model.leadership", "must be in [0, 1]"),
    ("human: {model: !BlendedHumanConfig {lead: 1}}\n", "human.model.lead", "unknown field"),
    ("human: {leadrship: 1}\n", "human.leadrship", "unknown field"),
    ("human: {model: !ReplayHumanConfig {}}\n", "human.model.csv", "needs a CSV file"),
    ("controller: {arbiter: reckless}\n", "controller.arbiter", "must be one of with_safety_layer, paper"),
    ("controller: {arbiter: {release: {after_s: 0}}}\n", "controller.arbiter.release.after_s", "must be > 0"),
    ("controller: {mpc: {horizon: 0}}\n", "controller.mpc.horizon", "must be >= 1"),
    ("controller: {safety_filter: !BrakingBarrierConfig {time_step_s: 0.03}}\n", "controller.safety_filter",
     "must divide controller.time_step"),
])
def test_bad_variants_name_the_field(tmp_path, text, field, words):
    with pytest.raises(ScenarioError) as info:
        load_scenario(_write(tmp_path, text), check_reach=False)
    assert f"field '{field}'" in str(info.value) and words in str(info.value), str(info.value)


def test_set_takes_todays_keys_names_and_tags():
    scenario = Scenario()
    apply_overrides(scenario, {"controller.policy": "mpc_only", "controller.planner": "reference",
                               "human.model.obstacle_reaction": "khatib", "human.model.leadership": "0.5"})
    assert scenario.controller.policy == MpcOnlyConfig()
    assert scenario.controller.planner == ReferencePlannerConfig()
    assert scenario.human.model.obstacle_reaction == "khatib" and scenario.human.model.leadership == 0.5
    apply_overrides(scenario, {"controller.policy": "!TrustSafeStopConfig {inferred_zone: true}"})
    assert scenario.controller.policy == TrustSafeStopConfig(inferred_zone=True)
    apply_overrides(scenario, {"human.model": "replay", "human.model.csv": "push.csv"})
    assert scenario.human.model == ReplayHumanConfig(csv="push.csv")
    apply_overrides(scenario, {"controller.arbiter": "paper", "controller.arbiter.K1": "2"})
    assert scenario.controller.arbiter == ArbiterConfig(**ArbiterConfig.shorthands["paper"], K1=2.0)
    for bad in ({"controller.policy": "reckless"}, {"human.model.nope": "1"}, {"controller.policy": "!Nope {}"},
                {"human.leadership": "1"}, {"human.replay_csv": "push.csv"}):
        with pytest.raises(ScenarioError):
            apply_overrides(Scenario(), bad)


def test_every_variant_round_trips_through_a_saved_file(tmp_path):
    for kinds, field in ((HUMAN_MODELS, "human.model"), (POLICIES, "controller.policy"),
                         (PLANNERS, "controller.planner"), (SAFETY_FILTERS, "controller.safety_filter"),
                         (ARMS, "robot.arm")):
        for name in kinds.shorthands():
            scenario = Scenario()
            apply_overrides(scenario, {field: name})
            if name == "replay":
                scenario.human.model.csv = "/tmp/x.csv"
            save_scenario(scenario, tmp_path / "s.yaml")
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
    assert mpc.max_tilt == c.mpc.max_tilt_rad == 0.5
    assert mpc.speed_limit == c.mpc.speed_limit_m_per_s and mpc.safety_margin == c.mpc.safety_margin_m
    np.testing.assert_array_equal(mpc.u_max, [170, 170, 170, 25, 25, 25])
    arbiter = diagram.GetSubsystemByName("arbiter").settings
    assert arbiter.policy == TrustSafeStopConfig()
    assert (arbiter.delta_thr, arbiter.K2, arbiter.d_thr) == (c.arbiter.delta_thr, c.arbiter.K2, c.arbiter.d_thr)
    # The latch's default is the one in force with the safety layer (no field overrides it).
    assert arbiter.safe_stop_latch is c.arbiter.safe_stop_latch is False
    assert arbiter.release == c.arbiter.release and arbiter.opposition == c.arbiter.opposition
    safety = diagram.GetSubsystemByName("object").decision  # the filter's step, run in the object's update
    assert safety.period_s == c.safety_filter.time_step_s and safety.settings.geometry.margin == c.safety_filter.margin_m
    assert mpc_settings(scenario).horizon == mpc.horizon == c.mpc.horizon
