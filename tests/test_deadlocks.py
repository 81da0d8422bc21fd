"""Deadlocks the study found, rebuilt as closed-loop scenes (#15)."""

import pytest

from cotransport.diagrams.run import simulate
from cotransport.diagrams.scenario import apply_overrides
from cotransport.studies.configurations import configuration_overrides

from conftest import box


@pytest.mark.slow
@pytest.mark.parametrize("configuration", ["mpc_only", "trust_safe_stop", "trust_safe_stop+barrier"])
def test_past_the_obstacles_the_plan_lets_the_human_carry_on_to_the_target(scenario, configuration):
    """Seed 0's trial 2: the pair passes under a box both know beside a panel
    only the human sees. Planned once from the start, the robot's route kept
    pulling the object back to a via point it had gone past, against a human
    pushing on to the target 11 to 24 cm away, until the run stalled (under
    every policy). Planned from where the object is, the route drops what is
    behind and the pair arrives."""
    apply_overrides(scenario, configuration_overrides(configuration))
    scenario.start.xyz, scenario.start.rpy_deg = [0.52, 0.485, 0.48], [0.0, 0.0, 10.0]
    scenario.target.xyz, scenario.target.rpy_deg = [0.62, -0.44, 0.31], [0.0, 0.0, -1.9]
    scenario.obstacles = [box("panel", [0.64, 0.055, 0.40], [0.93, 0.02, 0.21], known_by="human"),
                          box("crate", [0.54, 0.045, 0.40], [0.13, 0.15, 0.15], known_by="both")]
    summary = simulate(scenario, duration_s=20.0).summary
    assert summary["end_reason"] == "at_target" and summary["collision_free"], summary["stall_cause"]
