"""Human populations and the paper's scenes: files, draws, and what a study writes of them."""

import csv
import json

import numpy as np
import pytest

from cotransport.cli import main
from cotransport.diagrams.scenario import load_scenario
from cotransport.studies.population import (PopulationError, draw_human, field_value, load_population,
                                            save_population)
from cotransport.studies.random_scenarios import draw_scenarios

GOOD = """
name: test
parameters:
  human.model.max_push_N:
    distribution: lognormal
    median: 50.0
    sigma: 0.3
    range: [20.0, 100.0]
    source: "a paper"
  human.model.reaction_delay_s:
    distribution: uniform
    low: 0.15
    high: 0.30
    source: "another"
  human.model.change_intent:
    distribution: choice
    values: [true, false]
    weights: [0.75, 0.25]
    choice: "a modelling choice"
"""


def _write(tmp_path, text, name="pop.yaml"):
    path = tmp_path / name
    path.write_text(text)
    return path


@pytest.mark.parametrize("old, new, words", [
    ("distribution: lognormal", "distribution: gaussian", "unknown distribution 'gaussian'"),
    ("range: [20.0, 100.0]", "range: [-10.0, 100.0]", "range bound -10.0 is not a valid value of the field"),
    ('    source: "a paper"\n', "", "missing source"),
    ("sigma: 0.3", "sigma: -0.3", "sigma must be > 0"),
    ("low: 0.15", "low: 0.35", "low must be < high"),
    ("human.model.max_push_N:", "human.model.strength:", "not a valid value of the field: unknown field"),
    ("weights: [0.75, 0.25]", "weights: [0.75]", "values and weights must be lists of the same"),
])
def test_a_bad_population_names_the_file_the_parameter_and_the_problem(tmp_path, old, new, words):
    assert old in GOOD
    path = _write(tmp_path, GOOD.replace(old, new))
    with pytest.raises(PopulationError) as info:
        load_population(path)
    message = str(info.value)
    assert str(path) in message and "parameter 'human.model." in message and words in message, message


def test_a_bad_population_on_the_command_line_is_one_line_and_exit_code_2(tmp_path, capsys):
    path = _write(tmp_path, GOOD.replace("distribution: lognormal", "distribution: gaussian"))
    for command in (["study", "--trials", "1"], ["run", "--seed", "1", "--no-html"]):
        assert main([*command, "--population", str(path), "--out", str(tmp_path / "out")]) == 2
        err = capsys.readouterr().err
        assert err.count("\n") == 1 and "unknown distribution" in err and str(path) in err, err


def test_draws_are_reproducible_from_the_seed_within_their_range_and_saved_files_reload(tmp_path):
    population = load_population(_write(tmp_path, GOOD))
    a, b, c = draw_human(population, 7), draw_human(population, 7), draw_human(population, 8)
    assert a == b and a != c
    draws = [draw_human(population, s) for s in range(200)]
    pushes = np.array([d["human.model.max_push_N"] for d in draws])
    assert pushes.min() >= 20.0 and pushes.max() <= 100.0 and abs(np.median(pushes) - 50.0) < 5.0
    assert {d["human.model.change_intent"] for d in draws} == {True, False}
    save_population(population, tmp_path / "again.yaml")
    again = load_population(tmp_path / "again.yaml")
    assert again.digest() == population.digest() and draw_human(again, 7) == a


def test_a_hyper_parameter_moves_every_drawn_value_the_same_way(tmp_path):
    """Common random numbers: the same seed with a larger median draws a
    larger value for every person (what the calibration relies on)."""
    population = load_population(_write(tmp_path, GOOD))
    stronger = population.replaced("human.model.max_push_N", median=70.0)
    for seed in range(30):
        assert draw_human(stronger, seed)["human.model.max_push_N"] >= draw_human(population, seed)["human.model.max_push_N"]


def test_the_shipped_populations_load_and_say_where_every_number_comes_from():
    for name in ("default", "paper_calibrated", "paper", "paper_bench_calibrated"):
        population = load_population(name)
        assert all(p.source or p.choice for p in population.parameters)
        assert all(p.range is not None for p in population.parameters if p.kind != "choice")


@pytest.mark.slow
def test_a_study_writes_each_trials_drawn_human_into_its_scenario_and_results(tmp_path):
    from cotransport.studies.study import run_study
    population = load_population(_write(tmp_path, GOOD))
    run_study(2, seed=3, policies=["mpc_only"], out_dir=tmp_path / "s", workers=1, duration_s=0.3,
              progress=False, scenes="paper", population=population)
    with (tmp_path / "s" / "results.csv").open() as f:
        rows = list(csv.DictReader(f))
    assert len(rows) == 2
    for row in rows:
        scenario = load_scenario(row["scenario_file"], check_reach=False)
        drawn = draw_human(population, scenario.simulation.seed)
        for field, value in drawn.items():
            assert field_value(scenario, field) == value
            assert row[field] == str(value)
    meta = json.loads((tmp_path / "s" / "study.json").read_text())
    assert meta["scenes"] == "paper" and meta["population"]["digest"] == population.digest()


def test_run_draws_one_person_from_the_seed_and_writes_the_scenario_it_ran(tmp_path, capsys):
    out = tmp_path / "run"
    assert main(["run", "--population", "default", "--seed", "5", "--duration", "0.2", "--no-html", "--no-arm",
                 "--out", str(out)]) == 0
    assert "human drawn from default with seed 5" in capsys.readouterr().out
    scenario = load_scenario(out / "scenario.yaml", check_reach=False)
    for field, value in draw_human(load_population("default"), 5).items():
        assert field_value(scenario, field) == pytest.approx(value, rel=1e-12)
    assert scenario.simulation.seed == 5


def test_the_papers_scenes_put_two_obstacles_between_start_and_target():
    scenarios, _, _ = draw_scenarios(12, seed=4, scenes="paper")
    knowers = set()
    for s in scenarios:
        assert len(s.obstacles) == 2
        start, goal = np.array(s.start.xyz), np.array(s.target.xyz)
        for o in s.obstacles:
            knowers.add(o.known_by)
            along = (np.array(o.center) - start) @ (goal - start) / np.sum((goal - start) ** 2)
            assert 0.25 < along < 0.75
    assert knowers == {"human", "robot", "both"}


def test_the_scene_options_change_only_what_they_decide():
    from cotransport.diagrams.scenario import Scenario
    from cotransport.studies.random_scenarios import PaperScenes, _draw_paper
    half, every = (_draw_paper(np.random.default_rng(9), Scenario(), 0, PaperScenes(human_only_probability=q))
                   for q in (0.5, 1.0))
    assert all(o.known_by == "human" for o in every.obstacles)
    assert [(o.center, o.size) for o in half.obstacles] == [(o.center, o.size) for o in every.obstacles]
    assert half.start == every.start and half.target == every.target
    with pytest.raises(ValueError, match="scenes.crowd"):
        draw_scenarios(1, seed=2, scenes="paper", options={"crowd": 1.0})


def test_a_set_up_that_names_the_populations_model_keeps_each_drawn_person():
    from cotransport.studies.paper import PAPER_SETUP
    from cotransport.studies.population import split_for_draws
    population = load_population("paper")
    overrides = {**dict(PAPER_SETUP.overrides), "human.model.hand_period_s": 0.001, "controller.p": 0.4}
    before, after = split_for_draws(overrides, population)
    assert "human.model" in before and "human.model" not in after  # it would replace each person
    assert after["human.model.hand_period_s"] == 0.001 and after["controller.p"] == 0.4
    # A scene already of the population's model keeps the fields it does not draw.
    from cotransport.diagrams.scenario import Scenario, apply_overrides
    from cotransport.studies.population import apply_human
    scene = Scenario()
    apply_overrides(scene, {"human.model": "!ImpedanceHumanConfig {hand_period_s: 0.004}"})
    apply_human(scene, draw_human(population, 11))
    assert scene.human.model.hand_period_s == 0.004
    assert scene.human.model.leadership == draw_human(population, 11)["human.model.leadership"]
    with pytest.raises(ValueError, match=r"--set human.model: the population paper draws its people as the "
                                         r"impedance model"):
        split_for_draws({"human.model": "blended"}, population)


@pytest.mark.slow
def test_a_study_in_the_papers_set_up_runs_the_people_it_draws(tmp_path):
    from cotransport.studies.paper import PAPER_SETUP
    from cotransport.studies.study import run_study
    population = load_population("paper")
    run_study(3, seed=5, policies=["mpc_only"], out_dir=tmp_path / "s", workers=1, duration_s=0.2,
              progress=False, scenes="paper", population=population, overrides=dict(PAPER_SETUP.overrides))
    with (tmp_path / "s" / "results.csv").open() as f:
        rows = list(csv.DictReader(f))
    leaderships = set()
    for row in rows:  # the row reads the scenario as it ran
        scenario = load_scenario(row["scenario_file"], check_reach=False)
        drawn = draw_human(population, scenario.simulation.seed)
        for field in population.fields:
            assert float(row[field]) == pytest.approx(drawn[field], rel=1e-12), field
        leaderships.add(row["human.model.leadership"])
    assert len(leaderships) == 3


@pytest.mark.parametrize("model, words", [("{leadership: 0.5}", "model: must be a human model's name"),
                                          ("impedanc", "model: must be one of")])
def test_a_population_whose_model_is_not_a_models_name_is_refused(tmp_path, model, words):
    path = _write(tmp_path, GOOD.replace("name: test\n", f"name: test\nmodel: {model}\n", 1))
    with pytest.raises(PopulationError) as info:
        load_population(path)
    assert str(path) in str(info.value) and words in str(info.value), str(info.value)
