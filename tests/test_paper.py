"""cotransport paper: the figures and a Table II study beside the paper's numbers, resumable; bad input is one line."""

import csv
import json

import pytest

from cotransport.cli import main
from cotransport.diagrams.run import simulate
from cotransport.studies.paper import FIGURES, PAPER_SETUP, figure_scenario, timeline


@pytest.mark.parametrize("args, words", [
    (["--trials", "0"], "--trials"),
    (["--workers", "0"], "--workers"),
    (["--seed", "-1"], "--seed"),
    (["--population", "no_such_population"], "--population"),
    (["--set", "controller.policy=trust"], "controller.policy"),
    (["--set", "controller.no_such_field=1"], "no_such_field"),
    (["--set", "simulation.duration_s=-1"], "simulation.duration_s"),
])
def test_bad_input_is_one_line_and_exit_code_2_before_any_run(tmp_path, capsys, args, words):
    assert main(["paper", *args, "--out", str(tmp_path / "p")]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and words in err and "Traceback" not in err, err
    assert not (tmp_path / "p" / "fig3_mpc_only").exists()


@pytest.mark.slow
def test_the_timeline_of_fig4_without_safe_stop_shows_the_robot_pushing_toward_the_wall_it_knows():
    run = next(f for f in FIGURES if f.name == "fig4_trust")
    measured = timeline(simulate(figure_scenario(run, dict(PAPER_SETUP.overrides), {"simulation.duration_s": 14.0})))
    (wall,) = measured["collisions"]
    assert wall["obstacle"] == "wall" and wall["known_by"] == "robot"
    assert measured["robot_toward_robot_known_s"]
    pushed = measured["robot_toward_robot_known_s"]
    for start, end in measured["assisting_toward_robot_known_s"]:  # with the human: within the robot's own
        assert any(a <= start and end <= b for a, b in pushed)
    assert measured["nearest_human_only"] is None  # Fig. 4 has no obstacle only the human knows


@pytest.mark.slow
def test_a_tiny_run_writes_the_figures_the_study_and_both_sides_of_every_number(tmp_path, capsys):
    out = tmp_path / "paper"
    args = ["paper", "--trials", "1", "--workers", "1", "--seed", "3", "--set", "simulation.duration_s=1.5",
            "--out", str(out)]
    assert main(args) == 0
    for run in FIGURES:
        for name in ("scenario.yaml", "log.csv", "summary.json", "timeline.json", "path.png", "alpha.png",
                     "forces.png"):
            assert (out / run.name / name).stat().st_size > 0, (run.name, name)
    for name in ("results.csv", "table.md", "study_metrics.png", "paired_differences.png", "failures_by_kind.png"):
        assert (out / "table_ii" / name).stat().st_size > 0, name
    with (out / "table_ii" / "results.csv").open() as f:
        assert sorted(r["policy"] for r in csv.DictReader(f)) == ["mpc_only", "trust_safe_stop"]
    report = json.loads((out / "paper.json").read_text())
    text = (out / "paper.md").read_text()
    # The paper's values ...
    for words in ("around 30 s", "α ≈ 0.3", "from 8.5 s to 11.2 s", "from 8.8 s to 11.9 s", "| 0.51 |", "| 63.3 |",
                  "| 5.93 |", "| 0.88 |", "| 53.8 |", "| 2.27 |", "37 % more successes", "14.9 % lower peak",
                  "61.8 % shorter"):
        assert words in text, words
    # ... and the measured ones beside them.
    table = report["table_ii"]["policies"]
    for policy in ("mpc_only", "trust_safe_stop"):
        assert f"| {table[policy]['peak_human_force_N_mean']:.1f} [" in text
    near = report["figures"]["fig3_trust_safe_stop"]["nearest_human_only"]
    assert f"nearest at {near['time_s']:.2f} s" in text and f"α = {near['alpha']:.2f} there" in text
    for claim in report["claims"]:
        assert f"| {claim['paper']} | {claim['measured']} |" in text
    assert report["setup"]["overrides"] == json.loads(json.dumps(
        [*[[k, v] for k, v in PAPER_SETUP.overrides if k != "simulation.duration_s"], ["simulation.duration_s", "1.5"]]))

    # Resumable: without --resume it refuses; with it nothing finished is run again.
    capsys.readouterr()
    assert main(args) == 2 and "--resume" in capsys.readouterr().err
    stamps = {run.name: (out / run.name / "timeline.json").stat().st_mtime_ns for run in FIGURES}
    assert main([*args, "--resume"]) == 0
    assert stamps == {run.name: (out / run.name / "timeline.json").stat().st_mtime_ns for run in FIGURES}
    with (out / "table_ii" / "results.csv").open() as f:
        assert len(list(csv.DictReader(f))) == 2
    assert main([*args[:-2], "--trials", "2", "--out", str(out), "--resume"]) == 2  # another study in that folder


def test_the_callers_fields_follow_the_set_ups_in_the_order_given():
    from cotransport.studies.paper import then
    caller = {"robot.arm": "kinematic", "robot.arm.admittance": {"damping_N_s_per_m": 200.0}}
    scenario = figure_scenario(FIGURES[0], dict(PAPER_SETUP.overrides), caller)
    assert scenario.robot.arm.admittance.damping_N_s_per_m == 200.0  # not dropped by the section set after it
    scenario = figure_scenario(FIGURES[0], dict(PAPER_SETUP.overrides),
                               {"human.model.leadership": 0.3, "human.model": "impedance"})
    assert scenario.human.model.leadership == 0.0  # the later whole section resets it, as --set in order does
    assert list(then({"a": 1, "b": 2}, {"a": 3})) == ["b", "a"]
