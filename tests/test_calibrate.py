"""The calibration, shrunken: 2 parameters, 4 evaluations, 4 trials; it runs, writes its files and resumes."""

import dataclasses as dc
import json

import pytest

from cotransport.cli import main
from cotransport.studies.calibrate import TOLERANCES, CalibrationSpec, loss, range_checks, run_calibration
from cotransport.studies.population import load_population

POPULATION = """
name: small
parameters:
  human.model.max_push_N:
    distribution: lognormal
    median: 50.0
    sigma: 0.3
    range: [20.0, 121.0]
    source: "a paper"
    fit: {median: [30.0, 90.0]}
  human.model.obstacle_influence_m:
    distribution: uniform
    low: 0.10
    high: 0.30
    range: [0.05, 0.50]
    choice: "a choice"
    fit: {high: [0.2, 0.5]}
"""


def test_the_loss_is_zero_at_the_papers_column_and_one_at_a_tolerance():
    paper = {"collision_free_rate": 0.51, "peak_human_force_N_mean": 63.276, "intervening_force_s_mean": 5.934}
    assert loss(paper, paper) == 0.0
    off = {**paper, "peak_human_force_N_mean": paper["peak_human_force_N_mean"] + TOLERANCES["peak_human_force_N_mean"]}
    assert loss(off, paper) == pytest.approx(1.0)
    assert loss({**paper, "collision_free_rate": None}, paper) == float("inf")


def test_a_fitted_value_outside_its_sources_range_is_reported(tmp_path):
    path = tmp_path / "p.yaml"
    path.write_text(POPULATION.replace("fit: {median: [30.0, 90.0]}", "fit: {median: [30.0, 150.0]}"))
    population = load_population(path)
    space = [("human.model.max_push_N", "median", 30.0, 150.0)]
    (check,) = range_checks(population, {"human.model.max_push_N:median": 140.0}, space)
    assert check["outside_source_range"] and check["source_range"] == [20.0, 121.0]
    (check,) = range_checks(population, {"human.model.max_push_N:median": 60.0}, space)
    assert not check["outside_source_range"] and not check["at_search_edge"]


@pytest.mark.slow
def test_a_shrunken_calibration_runs_writes_its_files_and_resumes_without_rerunning(tmp_path):
    path = tmp_path / "small.yaml"
    path.write_text(POPULATION)
    spec = CalibrationSpec(population=str(path), seeds=(3,), rungs=(2, 4), evaluations=4, duration_s=1.0)
    out = tmp_path / "cal"
    report = run_calibration(spec, out, workers=2, progress=False)
    for name in ("calibration.json", "population.yaml", "calibration_progress.png", "calibration_progress.pdf",
                 "calibration.db", "calibration_spec.json"):
        assert (out / name).stat().st_size > 0
    assert len(report["evaluations"]) == 4
    assert report["calibration_seeds"] == [3] and report["best"]["seeds"]["3"]["trials"] == 4
    fitted = load_population(out / "population.yaml")
    assert fitted.calibration["calibration_seeds"] == [3]
    median = fitted.parameter("human.model.max_push_N").args["median"]
    assert median == pytest.approx(report["best"]["params"]["human.model.max_push_N:median"])
    assert 30.0 <= median <= 90.0
    trials_before = report["trials_run"]
    again = run_calibration(spec, out, resume=True, workers=2, progress=False)
    assert again["trials_run"] == trials_before  # nothing was rerun
    more = run_calibration(dc.replace(spec, evaluations=6), out, resume=True, workers=2, progress=False)
    params = [tuple(sorted(e["params"].items())) for e in more["evaluations"]]
    assert len(params) == 6 and len(set(params)) == 6  # a resumed calibration asks new candidates
    with pytest.raises(ValueError, match="--resume"):
        run_calibration(spec, out, workers=2, progress=False)


def test_prediction_seeds_must_be_fresh(tmp_path, capsys):
    path = tmp_path / "small.yaml"
    path.write_text(POPULATION)
    assert main(["calibrate", "--population", str(path), "--seeds", "3,4", "--predict-seeds", "4,5",
                 "--out", str(tmp_path / "c")]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "calibration seeds too" in err


def test_a_population_with_nothing_to_fit_is_refused(tmp_path, capsys):
    path = tmp_path / "none.yaml"
    path.write_text(POPULATION.replace("    fit: {median: [30.0, 90.0]}\n", "").replace("    fit: {high: [0.2, 0.5]}\n", ""))
    assert main(["calibrate", "--population", str(path), "--out", str(tmp_path / "c")]) == 2
    assert "nothing to calibrate" in capsys.readouterr().err


@pytest.mark.slow
def test_the_calibration_json_lists_the_seeds_it_used(tmp_path):
    path = tmp_path / "small.yaml"
    path.write_text(POPULATION)
    spec = CalibrationSpec(population=str(path), seeds=(3,), rungs=(2,), evaluations=1, duration_s=0.5)
    run_calibration(spec, tmp_path / "c", workers=1, progress=False, predict_seeds=(8,))
    report = json.loads((tmp_path / "c" / "calibration.json").read_text())
    assert report["calibration_seeds"] == [3]
    assert report["prediction"]["prediction_seeds"] == [8] and report["prediction"]["calibration_seeds"] == [3]
    assert set(report["prediction"]["seeds"]["8"]["trust_safe_stop_paper_inside"]) == {
        "collision_free_rate", "peak_human_force_N_mean", "intervening_force_s_mean"}
    assert (tmp_path / "c" / report["prediction"]["folder"] / "prediction.md").stat().st_size > 0
