"""The summary's clearances, collisions and workspace entries: one measure."""

import numpy as np

from cotransport.diagrams.metrics import summarize
from cotransport.diagrams.settings import half_size, obstacle_set
from cotransport.systems.model.object_dynamics import STATE_NAMES, WRENCH_NAMES
from cotransport.systems.model.obstacles import ObstacleSet, object_box_penetrations, object_surface_points

from conftest import box


def _static_log(S, rows=3, Ts=0.05) -> dict:
    """A run's log in which the object rests at S, the human pushing nothing."""
    log = {"time": Ts * np.arange(rows)}
    for i, name in enumerate(STATE_NAMES):
        log[name] = np.full(rows, S[i])
    for name in WRENCH_NAMES:
        log["uh_" + name] = np.zeros(rows)
    return log


def test_collisions_and_clearances_agree_where_the_old_measures_did_not(scenario):
    """A post the human knows pokes 7 mm into the top of the object between
    the points of the old clearance grid: the separating-axis test listed a
    collision while the grid's clearance read +6 cm (the two disagreed, as on
    trial 39 of a held-out study). The one measure lists the collision and a
    clearance of -7 mm, the same number."""
    scenario.obstacles = [box("post", [0.63, 0.3875, 0.593], [0.02, 0.02, 0.2], known_by="human")]
    S = scenario.start_state  # (0.55, 0.35, 0.45): the top face at z = 0.50, the post's bottom at 0.493
    post = obstacle_set(scenario).all[0]
    half = half_size(scenario)
    old_depth = object_box_penetrations(S[None], half, post)[0]
    points = S[0:3] + object_surface_points(half, per_edge=5)
    old_clearance = ObstacleSet([post]).distances(points)[0].min()
    assert old_depth > 0.0069 and old_clearance > 0.05  # the old measures disagree

    summary = summarize(scenario, _static_log(S))
    assert not summary["collision_free"]
    (collision,) = summary["collisions"]
    assert collision["obstacle"] == "post" and abs(collision["max_penetration_m"] - 0.007) < 1e-9
    assert summary["min_clearance_human_known_m"] == -collision["max_penetration_m"]
    assert summary["min_clearance_robot_known_m"] is None  # the robot knows no obstacle


def test_clear_runs_list_no_collision_and_a_positive_clearance(scenario):
    scenario.obstacles = [box("crate", [0.55, 0.35, 0.60], [0.2, 0.2, 0.1], known_by="robot")]
    S = scenario.start_state
    summary = summarize(scenario, _static_log(S))
    assert summary["collision_free"] and summary["collisions"] == []
    assert abs(summary["min_clearance_robot_known_m"] - (0.55 - 0.5)) < 1e-12
    assert summary["safety_property"]["violated"] == []
