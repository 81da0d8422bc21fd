"""A study's report on hand-built results: the failures by kind, the denominators,
the paired intervals and the paper's values beside them."""

import csv

import numpy as np
import pytest

from cotransport.studies.study import RESULT_COLUMNS
from cotransport.studies.table import (COLLISION_COLUMNS, PAPER_TABLE_II, make_table, newcombe_paired_interval,
                                       paired_relative, table_markdown)


def _write(path, rows, columns):
    with path.open("w", newline="") as f:
        writer = csv.DictWriter(f, fieldnames=columns, extrasaction="ignore")
        writer.writeheader()
        writer.writerows(rows)


def _row(trial, policy="mpc_only", success=False, collision_free=True, end="at_target", reached=True, error="",
         free_way=""):
    return {"trial": trial, "policy": policy, "success": "" if error and end != "diverged" else str(success),
            "collision_free": "" if error and end != "diverged" else str(collision_free), "end_reason": end,
            "reached_target": str(reached), "stall_free_way": free_way, "error": error,
            "peak_human_force_N": "40.0", "intervening_force_s": "1.0", "time_to_target_s": "5.0"}


# One trial of each kind (trial name -> its row and the knowers of the obstacles it entered).
TRIALS = {
    "trial_000": (_row("trial_000", collision_free=False), ["human"]),
    "trial_001": (_row("trial_001", collision_free=False), ["robot"]),
    "trial_002": (_row("trial_002", collision_free=False), ["both"]),
    # Into two kinds, then stuck: it counts under both kinds and as a stall.
    "trial_003": (_row("trial_003", collision_free=False, end="stalled", reached=False), ["human", "robot"]),
    "trial_004": (_row("trial_004", end="stalled", reached=False, free_way="True"), []),
    "trial_005": (_row("trial_005", end="stalled", reached=False, free_way="False"), []),
    "trial_006": (_row("trial_006", end="time_limit", reached=False), []),
    "trial_007": (_row("trial_007", end="diverged", reached=False,
                       error="diverged: the object left the workspace by more than 1.0 m"), []),
    "trial_008": (_row("trial_008", end="", error="RuntimeError: the trial raised"), []),
    "trial_009": (_row("trial_009", success=True), []),
    # Collided, but a study older than collisions.csv does not say into what.
    "trial_010": (_row("trial_010", collision_free=False), None),
}


def _hand_built(tmp_path):
    results = tmp_path / "results.csv"
    _write(results, [row for row, _ in TRIALS.values()], RESULT_COLUMNS)
    collisions = [{"trial": t, "policy": "mpc_only", "obstacle": f"box_{who}", "known_by": who,
                   "first_time_s": "1.0", "max_penetration_m": "0.01"}
                  for t, (_, knowers) in TRIALS.items() for who in knowers or []]
    collisions.append(dict(collisions[0]))  # a trial rerun after an interruption wrote its collision twice
    _write(tmp_path / "collisions.csv", collisions, COLLISION_COLUMNS)
    return results


def test_failures_are_counted_by_kind_each_trial_under_each_kind_it_shows(tmp_path):
    table = make_table(_hand_built(tmp_path), ["mpc_only"])
    f = table["failures"]["mpc_only"]
    assert f["trials"] == 11 and f["successes"] == 1 and f["failures"] == 10
    assert f["collided"] == 5
    assert (f["into_human_only"], f["into_robot_only"], f["into_both"], f["collision_unrecorded"]) == (2, 2, 1, 1)
    assert (f["stalled"], f["stalled_free_way"], f["time_limit"]) == (3, 1, 1)
    assert (f["diverged"], f["error"]) == (1, 1)
    assert f["share_of_collisions_into_human_only"] == pytest.approx(2 / 5)


def test_rates_state_their_denominators_and_drop_no_failed_trial(tmp_path):
    table = make_table(_hand_built(tmp_path), ["mpc_only"])
    row = table["policies"]["mpc_only"]
    assert row["trials"] == 11 and row["failed"] == 2
    assert row["collision_free_rate"] == pytest.approx(1 / 9)  # the trials without an error
    assert row["collision_free_rate_all"] == pytest.approx(1 / 11)  # every trial, a failed one as no success
    text = table_markdown(table)
    assert "Failures by kind" in text and "a trial counts under each kind it shows" in text.lower()
    assert "| mpc_only | 11 | 10 | 5 | 2 | 2 | 1 | 1 | 3 | 1 | 1 | 1 | 1 | 0.40 |" in text
    assert "| mpc_only | 1 | 11 | 0.09 [" in text


def test_newcombes_paired_interval_matches_the_published_example():
    # Fagerland, Lydersen & Laake, Statistical Analysis of Contingency Tables (2017), ch. 8:
    # Cavo et al. 2012, 59 / 6 / 16 / 80; the square-and-add interval -0.0621 (-0.1186 to -0.0046).
    first = [True] * 59 + [True] * 6 + [False] * 16 + [False] * 80
    second = [True] * 59 + [False] * 6 + [True] * 16 + [False] * 80
    d, (low, high) = newcombe_paired_interval(second, first)
    assert d == pytest.approx(-0.0621, abs=5e-5)
    assert low == pytest.approx(-0.1186, abs=5e-5) and high == pytest.approx(-0.0046, abs=5e-5)
    d, (low, high) = newcombe_paired_interval(first, second)  # the other way round: the mirror image
    assert d == pytest.approx(0.0621, abs=5e-5) and low == pytest.approx(0.0046, abs=5e-5)


def test_newcombes_interval_covers_a_known_difference_about_95_percent_of_the_time():
    rng = np.random.default_rng(7)
    covered, repeats = 0, 1000
    for _ in range(repeats):
        a = rng.random(60) < 0.5
        b = np.where(rng.random(60) < 0.7, a, rng.random(60) < 0.8)  # correlated with a; P(b) = 0.59
        covered += newcombe_paired_interval(a, b)[1][0] <= 0.09 <= newcombe_paired_interval(a, b)[1][1]
    assert 0.92 <= covered / repeats <= 0.98


def test_the_relative_paired_difference_is_the_ratio_of_the_means_less_one():
    a = np.array([10.0, 20.0, 30.0, 40.0])
    result = paired_relative(a, 0.5 * a, np.random.default_rng(0))
    assert result["mean"] == pytest.approx(-0.5) and result["ci95"] == pytest.approx([-0.5, -0.5])
    assert paired_relative(np.zeros(3), a[:3], np.random.default_rng(0))["mean"] is None


def test_the_paired_differences_carry_the_papers_reading(tmp_path):
    rows = [{**_row(f"trial_{i:03d}", policy, success=success), "peak_human_force_N": str(peak)}
            for i in range(20) for policy, success, peak in (("mpc_only", i % 2 == 0, 60.0),
                                                             ("trust_safe_stop", i % 4 != 3, 45.0))]
    results = tmp_path / "results.csv"
    _write(results, rows, RESULT_COLUMNS)
    table = make_table(results, ["mpc_only", "trust_safe_stop"])
    d = table["paired"]["trust_safe_stop - mpc_only"]
    assert d["success"]["mean"] == pytest.approx(0.25) and d["success_all"]["trials"] == 20
    low, high = d["success"]["ci95_newcombe"]
    assert low < 0.25 < high
    assert d["peak_human_force_N"]["relative"]["mean"] == pytest.approx(-0.25)
    paper = d["paper"]
    assert paper["success"]["mean"] == pytest.approx(0.37)
    assert paper["peak_human_force_N"]["relative"] == pytest.approx(-0.149, abs=5e-4)
    assert paper["intervening_force_s"]["relative"] == pytest.approx(-0.618, abs=5e-4)
    text = table_markdown(table)
    for words in ("37 % more successes", "14.9 % lower peak", "61.8 % shorter", "-25.0 %",
                  f"{PAPER_TABLE_II['mpc_only']['peak_human_force_N_mean']:.1f}"):
        assert words in text


@pytest.mark.slow
def test_a_trial_into_a_wall_only_the_robot_knows_is_recorded_as_such(tmp_path):
    # Fig. 4 under the literal trust policy: the robot helps the human into the wall it knows.
    from cotransport.diagrams.scenario import shipped_scenario
    from cotransport.studies.engine import Executor
    from cotransport.studies.study import StudyTrial, run_study_trials
    results = tmp_path / "results.csv"
    trial = StudyTrial(str(shipped_scenario("fig4_wall_unknown_to_human")), "trust", duration_s=3.0)
    with Executor("local", workers=1) as executor:
        run_study_trials(executor, [(results, trial)])
    (entered,) = [r for r in csv.DictReader((tmp_path / "collisions.csv").open())]
    assert entered["obstacle"] == "wall" and entered["known_by"] == "robot"
    assert float(entered["max_penetration_m"]) > 0
    f = make_table(results, ["trust"])["failures"]["trust"]
    assert (f["collided"], f["into_robot_only"], f["into_human_only"], f["into_both"]) == (1, 1, 0, 0)


def test_the_figures_draw_one_configuration_and_a_table_from_before_the_new_sections(tmp_path):
    from cotransport.studies.plots import plot_study
    results = _hand_built(tmp_path)
    written = plot_study(make_table(results, ["mpc_only"]), results, tmp_path / "one")
    assert {p.name for p in written} >= {"study_metrics.png", "failures_by_kind.png"}  # no pair: no pair figure
    table = make_table(results, ["mpc_only", "trust_safe_stop"])
    del table["failures"]
    for pair in table["paired"].values():
        del pair["success"]["ci95_newcombe"]
    assert {p.name for p in plot_study(table, results, tmp_path / "old")} >= {"paired_differences.png"}
