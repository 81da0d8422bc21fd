"""Replaying a profile: a step profile at its own period, exactly, and always within U^h."""

import logging

import numpy as np
import pytest
from pydrake.systems.analysis import Simulator
from pydrake.systems.framework import DiagramBuilder
from pydrake.systems.primitives import LogVectorOutput

from cotransport.diagrams.scenario import ScenarioError, load_scenario
from cotransport.diagrams.settings import human_task
from cotransport.systems.humans import ReplayHumanConfig


def _write(path, rows):
    path.write_text("t,Fx,Fy,Fz,tx,ty,tz\n" + "\n".join(",".join(repr(float(v)) for v in r) for r in rows) + "\n")
    return path


def _played(human, end, period):
    """The human's wrench at each tick k period (its value over [k period, (k + 1) period))."""
    builder = DiagramBuilder()
    builder.AddSystem(human)
    logger = LogVectorOutput(human.GetOutputPort("human_wrench"), builder, period)
    simulator = Simulator(builder.Build())
    simulator.AdvanceTo(end + 1e-6)
    data = logger.FindLog(simulator.get_context()).data().T
    return data[1:]  # the logger samples at (k + 1) period the value held over the period before


def test_a_step_profile_is_replayed_exactly_at_its_own_period(tmp_path, scenario):
    """Rows every 12.5 ms (a quarter of Ts), with full-precision values: the
    replayed wrench at every tick is the row's, bit for bit."""
    period = 0.0125
    rng = np.random.default_rng(0)
    times = period * np.arange(40)
    rows = np.column_stack([times, rng.uniform(-70, 70, (40, 3)), rng.uniform(-10, 10, (40, 3))])
    config = ReplayHumanConfig(csv=str(_write(tmp_path / "steps.csv", rows)), hold="zero_order", period_s=period)
    played = _played(config.make(human_task(scenario)), times[-1] + period, period)
    np.testing.assert_array_equal(played, rows[:, 1:])


def test_a_profile_beyond_U_h_is_clipped_with_one_warning_line(tmp_path, scenario, caplog):
    rows = [[0.0, 90.0, -10.0, 0.0, 0.0, 0.0, 12.0], [0.05, 20.0, -200.0, 0.0, 0.0, 0.0, 0.0],
            [0.1, 10.0, 0.0, 0.0, 0.0, 0.0, 0.0]]
    path = _write(tmp_path / "strong.csv", rows)
    with caplog.at_level(logging.WARNING, logger="cotransport"):
        human = ReplayHumanConfig(csv=str(path), hold="zero_order").make(human_task(scenario))
    (record,) = [r for r in caplog.records if r.name == "cotransport"]
    assert str(path) in record.getMessage() and "2 of 3 rows exceed U^h" in record.getMessage()
    assert "clipped" in record.getMessage() and "\n" not in record.getMessage()
    played = _played(human, 0.15, 0.05)
    np.testing.assert_array_equal(played, [[70.0, -10.0, 0.0, 0.0, 0.0, 10.0], [20.0, -70.0, 0.0, 0.0, 0.0, 0.0],
                                           [10.0, 0.0, 0.0, 0.0, 0.0, 0.0]])
    caplog.clear()
    with caplog.at_level(logging.WARNING, logger="cotransport"):
        linear = ReplayHumanConfig(csv=str(path)).make(human_task(scenario))
    assert len(caplog.records) == 1
    assert np.all(np.abs(linear.wrench_at(0.025)) <= [70, 70, 70, 10, 10, 10])


def test_a_bad_hold_is_rejected_naming_the_field(tmp_path):
    path = tmp_path / "bad.yaml"
    path.write_text("human:\n  model: !ReplayHumanConfig {csv: x.csv, hold: cubic}\n")
    with pytest.raises(ScenarioError) as info:
        load_scenario(path, check_reach=False)
    assert "human.model.hold" in str(info.value) and "linear, zero_order" in str(info.value)
