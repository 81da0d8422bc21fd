"""The calibration, shrunken: 2 parameters, 4 evaluations, 4 trials; it runs, writes its files and resumes."""

import csv
import dataclasses as dc
import json

import pytest

from cotransport.cli import main
from cotransport.diagrams.scenario import load_scenario
from cotransport.studies.calibrate import (METRICS, TOLERANCES, CalibrationSpec, fit_space, loss, range_checks,
                                           run_calibration)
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
    assert fitted.calibration["setup"] == report["setup"] == []  # this spec sets nothing on its trials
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


def test_more_fitted_parameters_than_targets_are_refused_naming_the_file_and_the_entries(tmp_path, capsys):
    path = tmp_path / "four.yaml"
    path.write_text(POPULATION.replace("    fit: {high: [0.2, 0.5]}\n", "    fit: {low: [0.06, 0.15], high: [0.2, 0.5]}\n")
                    + """  human.model.hold_s:
    distribution: lognormal
    median: 2.0
    sigma: 0.5
    range: [0.1, 8.0]
    choice: "a choice"
    fit: {median: [0.1, 8.0]}
""")
    load_population(path)  # the file itself is a good population
    assert main(["calibrate", "--population", str(path), "--out", str(tmp_path / "c")]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and str(path) in err and "4 fit: entries" in err and "3 targets" in err, err
    for entry in ("human.model.max_push_N.median", "human.model.obstacle_influence_m.low",
                  "human.model.obstacle_influence_m.high", "human.model.hold_s.median"):
        assert entry in err
    assert not (tmp_path / "c" / "calibration_spec.json").exists()  # refused before any work


def test_the_shipped_default_population_can_be_calibrated():
    population = load_population("default")
    assert 1 <= len(fit_space(population)) <= len(METRICS)


def test_only_a_column_of_table_ii_can_be_fitted(tmp_path, capsys):
    path = tmp_path / "small.yaml"
    path.write_text(POPULATION)
    assert main(["calibrate", "--population", str(path), "--configuration", "trust",
                 "--out", str(tmp_path / "c")]) == 2
    assert "--configuration" in capsys.readouterr().err


@pytest.mark.slow
def test_a_tiny_calibration_writes_a_population_that_loads_and_predicts_the_other_column(tmp_path):
    path = tmp_path / "small.yaml"
    path.write_text(POPULATION)
    spec = CalibrationSpec(population=str(path), seeds=(3,), rungs=(2,), evaluations=1, duration_s=0.5)
    run_calibration(spec, tmp_path / "c", workers=1, progress=False, predict_seeds=(8,))
    fitted = load_population(tmp_path / "c" / "population.yaml")
    assert fitted.calibration["fitted_to"]["configuration"] == "mpc_only"
    assert all(not p.fit for p in fitted.parameters)
    report = json.loads((tmp_path / "c" / "calibration.json").read_text())
    assert report["calibration_seeds"] == [3]
    prediction = report["prediction"]
    assert prediction["prediction_seeds"] == [8] and prediction["calibration_seeds"] == [3]
    assert prediction["fitted_configuration"] == "mpc_only"
    assert prediction["predicted_configurations"] == ["trust_safe_stop"]
    assert set(prediction["seeds"]["8"]["trust_safe_stop_paper_inside"]) == {
        "collision_free_rate", "peak_human_force_N_mean", "intervening_force_s_mean"}
    predicted = prediction["seeds"]["8"]["against_paper"]["trust_safe_stop"]["peak_human_force_N_mean"]
    assert predicted["paper"] == 53.835 and predicted["miss"] == pytest.approx(predicted["value"] - 53.835)
    text = (tmp_path / "c" / prediction["folder"] / "prediction.md").read_text()
    for words in ("trust_safe_stop (predicted)", "| miss |", "Failures by kind", "Paired differences",
                  "trust_safe_stop - mpc_only"):
        assert words in text


@pytest.mark.slow
def test_a_calibration_in_the_papers_set_up_runs_the_people_it_draws(tmp_path):
    from cotransport.studies.calibrate import Measuring, measure
    from cotransport.studies.engine import executor_for
    from cotransport.studies.paper import PAPER_SETUP
    from cotransport.studies.population import draw_human, field_value
    population = load_population("paper")
    with executor_for("local", 1) as pool:
        measure(population, (6,), 2, ["mpc_only"], tmp_path, Measuring(pool), duration_s=0.2,
                overrides=PAPER_SETUP.overrides)
    with (tmp_path / "seed_6" / "results.csv").open() as f:
        rows = list(csv.DictReader(f))
    assert len(rows) == 2 and len({r["human.model.leadership"] for r in rows}) == 2
    for row in rows:
        scenario = load_scenario(row["scenario_file"], check_reach=False)
        drawn = draw_human(population, scenario.simulation.seed)
        for field in population.fields:
            assert float(row[field]) == pytest.approx(drawn[field], rel=1e-12)
            assert field_value(scenario, field) == pytest.approx(drawn[field], rel=1e-12)
