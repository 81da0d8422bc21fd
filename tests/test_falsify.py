"""The falsifier: its property by rtamt, its worst case rerun, its resume, its input checks."""

import csv
import json

import numpy as np
import pytest

from cotransport.cli import main as cli_main
from cotransport.diagrams.clearance import measure_run, property_signals, robustness, violated_terms
from cotransport.diagrams.scenario import shipped_scenario
from cotransport.studies.falsify import SearchSpec, choose_family, run_falsification, stl_robustness
from cotransport.systems.model.obstacles import Obstacle


def _rows(path):
    with open(path, newline="") as f:
        return list(csv.DictReader(f))


def _spec(**fields) -> SearchSpec:
    values = dict(scenario=str(shipped_scenario("default")), overrides={}, seed=3, duration_s=1.0, segment_s=0.5,
                  families=("push", "torque_flip", "profile"), popsize=3)
    values.update(fields)
    return SearchSpec(**values)


def test_rtamts_robustness_is_the_smallest_margin_of_the_one_measure():
    """Oracle: rtamt's dense-time robustness of the STL property equals the
    smallest term of the same signals, on a run that dips 2 mm into a panel
    the robot knows, stays 0.5 mm inside the workspace and reaches 1.03 m/s."""
    half = np.array([0.3, 0.15, 0.05])
    panel = Obstacle("panel", "box", "robot", center=np.array([0.0, 0.0, 0.5]), half_size=np.array([0.6, 0.6, 0.01]))
    t = np.arange(0.0, 1.0, 0.0125)
    S = np.zeros((len(t), 12))
    S[:, 2] = 0.44 + 0.002 * np.sin(np.pi * t)  # the top face 2 mm into the panel's bottom (0.49) at t = 0.5
    S[:, 0] = 0.3 * t
    S[:, 6] = 1.03 * np.sin(np.pi * t) ** 2
    geometry = measure_run([panel], half, [-1.0, -1.0, 0.3895], [2.0, 1.0, 2.0], t, S)
    signals = property_signals(geometry, 0.05)
    assert violated_terms(signals) == ["penetration", "overspeed"]
    assert stl_robustness(geometry, 0.05) == pytest.approx(robustness(signals), abs=1e-12)
    assert robustness(signals) == pytest.approx(-0.001, abs=5e-5)  # 2 mm in, 1 mm allowed
    assert signals["overspeed"].min() == pytest.approx(0.05 * (1.02 - 1.03), abs=1e-6)


def test_the_families_take_turns_then_the_worst_leads():
    families = ("push", "torque_flip", "profile")
    order = [choose_family(g, families, {"push": 0.2, "torque_flip": -0.1, "profile": 0.0}) for g in range(9)]
    assert order[:3] == list(families)
    assert order[3:] == ["torque_flip", "torque_flip", "push", "torque_flip", "torque_flip", "profile"]


@pytest.mark.slow
def test_a_budget_of_10_writes_every_file_and_its_worst_case_reruns_to_the_same_robustness(tmp_path, capsys):
    out = tmp_path / "f"
    assert cli_main(["falsify", "--budget", "10", "--seed", "3", "--duration", "1.5", "--popsize", "3",
                     "--families", "push,torque_flip,profile", "--workers", "1", "--out", str(out)]) == 0
    rows = _rows(out / "evaluations.csv")
    assert sorted(int(r["index"]) for r in rows) == list(range(10))
    assert [r["family"] for r in sorted(rows, key=lambda r: int(r["index"]))][:9] == \
        ["push"] * 3 + ["torque_flip"] * 3 + ["profile"] * 3
    report = json.loads((out / "falsify.json").read_text())
    for name in ("convergence.png", "convergence.pdf", "worst/scenario.yaml", "worst/human_wrench.csv"):
        assert (out / name).stat().st_size > 0
    assert report["failed_evaluations"] == 0 and all(r["robustness_m"] for r in rows), [r["error"] for r in rows]
    smallest = min(float(r["robustness_m"]) for r in rows)
    assert report["smallest_robustness_m"] == smallest and report["worst"]["replay_matches"]
    capsys.readouterr()
    rerun = tmp_path / "rerun"
    assert cli_main(["run", "--scenario", str(out / "worst" / "scenario.yaml"), "--no-html", "--out", str(rerun)]) == 0
    summary = json.loads((rerun / "summary.json").read_text())
    assert summary["safety_property"]["robustness_m"] == smallest
    assert summary["safety_property"]["violated"] == report["worst"]["violated"]


@pytest.mark.slow
def test_a_resumed_search_runs_only_what_is_missing_and_ends_as_an_uninterrupted_one(tmp_path):
    """Interrupted after 4 evaluations (a budget of 4 stops it at the same
    point), resumed to 8: CMA-ES's asks are replayed from the seed with the
    cached results, the 4 finished runs are not run again, and every
    evaluation is the one a search of 8 from the start makes."""
    spec = _spec()
    run_falsification(spec, 4, tmp_path / "a", workers=1, progress=False)
    before = {r["index"]: r["wall_time_s"] for r in _rows(tmp_path / "a" / "evaluations.csv")}
    run_falsification(spec, 8, tmp_path / "a", resume=True, workers=1, progress=False)
    run_falsification(spec, 8, tmp_path / "b", workers=1, progress=False)
    resumed = {r["index"]: r for r in _rows(tmp_path / "a" / "evaluations.csv")}
    fresh = {r["index"]: r for r in _rows(tmp_path / "b" / "evaluations.csv")}
    assert len(resumed) == len(fresh) == 8
    for index, r in resumed.items():
        assert (r["x"], r["robustness_m"], r["family"]) == (fresh[index]["x"], fresh[index]["robustness_m"],
                                                            fresh[index]["family"])
        if index in before:
            assert r["wall_time_s"] == before[index]  # not run again
    with pytest.raises(ValueError, match="seed = 3"):
        run_falsification(_spec(seed=4), 9, tmp_path / "a", resume=True, workers=1, progress=False)


@pytest.mark.slow
def test_the_dask_executor_gives_the_same_evaluations_as_local_processes(tmp_path):
    pytest.importorskip("dask.distributed")
    spec = _spec(families=("push", "profile"), popsize=2)
    run_falsification(spec, 4, tmp_path / "local", workers=1, progress=False)
    run_falsification(spec, 4, tmp_path / "dask", executor="dask", workers=2, progress=False)
    local, dask = ({r["index"]: (r["x"], r["robustness_m"]) for r in _rows(tmp_path / name / "evaluations.csv")}
                   for name in ("local", "dask"))
    assert len(local) == 4 and local == dask


@pytest.mark.parametrize("args, words", [
    (["--budget", "0"], "--budget"),
    (["--families", "push,tickle"], "--families"),
    (["--segment", "0.003"], "--segment: must be a whole number of the safety filter's periods"),
    (["--popsize", "1"], "--popsize"),
    (["--executor", "spark"], "--executor"),
    (["--duration", "-1"], "--duration"),
    (["--set", "human.force_limit_N=-3"], "human.force_limit_N"),
    (["--scenario", "nowhere.yaml"], "nowhere.yaml"),
])
def test_bad_input_is_one_line_and_exit_code_2(tmp_path, capsys, args, words):
    assert cli_main(["falsify", "--out", str(tmp_path / "f"), *args]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and words in err, err
    assert not (tmp_path / "f" / "evaluations.csv").exists()


@pytest.mark.slow
def test_the_campaign_runs_the_falsifier_per_scene_with_its_budget(tmp_path):
    from cotransport.studies.campaign import run_campaign
    report = run_campaign(tmp_path, ["trust_safe_stop+barrier"], scenes=["default"], magnitudes=[1.0],
                          faults=["none"], adversaries=["absent"], workers=1, progress=False, falsify_budget=2)
    (entry,) = report["falsification"].values()
    assert entry["evaluations"] == 2 and entry["smallest_robustness_m"] is not None
    assert (tmp_path / "falsify" / "default__trust_safe_stop-barrier" / "falsify.json").exists()
    assert "Falsification" in (tmp_path / "campaign.md").read_text()
