"""The closed-loop adversary (systems/humans/adversary.py), alone on a bare context."""

import numpy as np
import pytest
from pydrake.systems.analysis import Simulator
from pydrake.systems.framework import DiagramBuilder
from pydrake.systems.primitives import ConstantVectorSource, LogVectorOutput

from cotransport.diagrams.scenario import load_scenario, shipped_scenario
from cotransport.diagrams.settings import human_task
from cotransport.systems.humans import AdversaryHumanConfig

U_MAX = np.array([70.0, 70.0, 70.0, 10.0, 10.0, 10.0])


def _make(config, scene="default"):
    scenario = load_scenario(shipped_scenario(scene), check_reach=False)
    return config.make(human_task(scenario)), scenario


def _wrench(human, S, t, context=None):
    """The wrench the human latches at tick t reading state S, and the updated context."""
    context = context or human.CreateDefaultContext()
    human.GetInputPort("object_state").FixValue(context, S)
    context.SetTime(t)
    update = human.EvalUniquePeriodicDiscreteUpdate(context)
    context.SetDiscreteState(update)
    return human.GetOutputPort("human_wrench").Eval(context).copy(), context


def test_it_pushes_at_a_corner_of_U_h_toward_the_nearest_workspace_corner():
    human, scenario = _make(AdversaryHumanConfig(target="corner"))
    S = scenario.start_state  # (0.55, 0.35, 0.45) in [-0.2, 1.2] x [-0.9, 0.9] x [0.05, 1.2]: (1.2, 0.9, 0.05) nearest
    wrench, _ = _wrench(human, S, 0.0)
    np.testing.assert_array_equal(wrench, [70.0, 70.0, -70.0, 0.0, 0.0, 0.0])
    human, _ = _make(AdversaryHumanConfig(target="corner", corner=0b010, force_fraction=0.5, diagonal=False))
    wrench, _ = _wrench(human, S, 0.0)
    d = np.array([-0.2, 0.9, 0.05]) - S[0:3]
    np.testing.assert_allclose(wrench[0:3], 35.0 * d / np.max(np.abs(d)))


def test_it_pushes_toward_the_panel_only_the_robot_knows():
    """Fig. 4: the panel at y = -0.2 is nearer than any face; the push is
    along its separating axis, -y, and `lateral` fills the free axes."""
    human, scenario = _make(AdversaryHumanConfig(target="obstacle", lateral=[0.5, 0.0, -1.0]),
                            "fig4_wall_unknown_to_human")
    wrench, _ = _wrench(human, scenario.start_state, 0.0)
    np.testing.assert_allclose(wrench, [35.0, -70.0, -70.0, 0.0, 0.0, 0.0], atol=1e-9)
    human, _ = _make(AdversaryHumanConfig(target="face"), "fig4_wall_unknown_to_human")
    S = scenario.start_state
    S[2] = 0.12  # now the floor (z = 0.05) is 2 cm under the object, nearer than the panel
    wrench, _ = _wrench(human, S, 0.0)
    np.testing.assert_allclose(wrench, [0.0, 0.0, -70.0, 0.0, 0.0, 0.0], atol=1e-9)


def test_the_torque_flips_between_the_sensors_samples():
    """At a period of Ts / 4 the torque flips every tick; at the wrist
    sensor's ticks (every Ts) it always has the same sign."""
    period = 0.0125
    human, scenario = _make(AdversaryHumanConfig(torque_fraction=[1.0, -0.5, 0.0], flip_torque=True,
                                                 force_fraction=0.0, period_s=period))
    torques = np.array([_wrench(human, scenario.start_state, k * period)[0][3:6] for k in range(12)])
    np.testing.assert_allclose(torques[0], [10.0, -5.0, 0.0])
    assert np.all(torques[1:] * torques[:-1] <= 0) and np.all(torques[::4] == torques[0])


def test_its_output_is_held_at_its_own_period_faster_than_Ts():
    period = 0.0125
    human, scenario = _make(AdversaryHumanConfig(torque_fraction=[0.0, 0.0, 1.0], flip_torque=True, period_s=period))
    builder = DiagramBuilder()
    builder.AddSystem(human)
    state = builder.AddSystem(ConstantVectorSource(scenario.start_state))
    builder.Connect(state.get_output_port(), human.GetInputPort("object_state"))
    logger = LogVectorOutput(human.GetOutputPort("human_wrench"), builder, period / 2)
    diagram = builder.Build()
    simulator = Simulator(diagram)
    simulator.AdvanceTo(0.1)
    data = logger.FindLog(simulator.get_context()).data()[5]  # tz, sampled twice a period
    changes = np.flatnonzero(np.diff(data) != 0)
    assert len(changes) >= 7 and set(np.diff(changes)) == {2}


def test_it_waits_for_its_start_and_lets_go_at_full_speed_for_good():
    human, scenario = _make(AdversaryHumanConfig(start_s=0.5, release_speed_m_per_s=0.8))
    S = scenario.start_state
    wrench, context = _wrench(human, S, 0.25)
    assert not wrench.any()  # holding on, not pushing yet
    wrench, context = _wrench(human, S, 0.5, context)
    assert np.abs(wrench[0:3]).max() == 70.0
    S[6:9] = [0.5, -0.7, 0.0]  # 0.86 m/s
    wrench, context = _wrench(human, S, 0.55, context)
    assert not wrench.any()
    S[6:9] = 0.0
    wrench, _ = _wrench(human, S, 0.6, context)
    assert not wrench.any()  # let go for good


def test_it_stays_within_U_h_whatever_it_is_asked():
    rng = np.random.default_rng(0)
    for _ in range(20):
        config = AdversaryHumanConfig(target=str(rng.choice(["obstacle", "face", "corner"])),
                                      corner=int(rng.integers(-1, 8)), force_fraction=float(rng.uniform()),
                                      diagonal=bool(rng.integers(2)), lateral=list(rng.uniform(-1, 1, 3)),
                                      torque_fraction=list(rng.uniform(-1, 1, 3)), flip_torque=True)
        human, scenario = _make(config, "fig4_wall_unknown_to_human")
        S = scenario.start_state
        S[0:6] += rng.uniform(-0.3, 0.3, 6)
        wrench, _ = _wrench(human, S, 0.0125 * int(rng.integers(10)))
        assert np.all(np.abs(wrench) <= U_MAX + 1e-12)


@pytest.mark.parametrize("field, value, message", [
    ("target", "wall", "must be one of obstacle, face, corner"),
    ("corner", 8, "must be -1 (the nearest) or 0-7"),
    ("force_fraction", 1.5, "must be in [0, 1]"),
    ("lateral", [0.0, 2.0, 0.0], "must be 3 fractions of U^h in [-1, 1]"),
    ("period_s", -0.01, "must be >= 0"),
])
def test_bad_adversaries_are_rejected_naming_the_field(tmp_path, field, value, message):
    from cotransport.diagrams.scenario import ScenarioError
    path = tmp_path / "bad.yaml"
    path.write_text(f"human:\n  model: !AdversaryHumanConfig {{{field}: {value}}}\n")
    with pytest.raises(ScenarioError) as info:
        load_scenario(path, check_reach=False)
    assert f"human.model.{field}" in str(info.value) and message in str(info.value)
