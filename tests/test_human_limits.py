"""Every human model stays within U^h, so that U^h means the same whoever pushes."""

import numpy as np
import pytest

from cotransport.diagrams.run import simulate
from cotransport.diagrams.settings import human_task, human_wrench_limits
from cotransport.systems.humans import BlendedHumanConfig, OracleFollowerConfig


@pytest.mark.slow
def test_the_blended_human_stays_within_U_h_in_a_run(scenario):
    """A leader with a tight U^h (20 N, 1 N·m) and a loud tremor: its
    impedance and noise would exceed the box; every sample is inside."""
    scenario.human.model = BlendedHumanConfig(leadership=1.0, force_noise_N=15.0, torque_noise_Nm=2.0)
    scenario.human.force_limit_N, scenario.human.torque_limit_Nm = 20.0, 1.0
    log = simulate(scenario, duration_s=3.0).fine_log
    wrench = np.column_stack([log[f"uh_{n}"] for n in ("Fx", "Fy", "Fz", "tx", "ty", "tz")])[:-1]
    limits = human_wrench_limits(scenario)
    assert np.all(np.abs(wrench) <= limits + 1e-12)
    assert np.any(np.isclose(np.abs(wrench), limits))  # it does press against the box


def test_the_oracle_fixture_stays_within_U_h(scenario):
    human = OracleFollowerConfig().make(human_task(scenario))
    context = human.CreateDefaultContext()
    human.GetInputPort("u_star").FixValue(context, [1e3, -1e3, 50.0, 100.0, -3.0, 0.0])
    context.SetDiscreteState(human.EvalUniquePeriodicDiscreteUpdate(context))
    np.testing.assert_array_equal(human.GetOutputPort("human_wrench").Eval(context),
                                  [70.0, -70.0, 25.0, 10.0, -1.5, 0.0])
