"""Randomized scenarios and studies: determinism, files, resume after a kill, Dask."""

import csv
import os
import signal
import subprocess
import sys
import time

import numpy as np
import pytest

import cotransport.studies.random_scenarios as random_scenarios
from cotransport.diagrams.scenario import load_scenario
from cotransport.studies.study import run_study
from cotransport.studies.table import wilson_interval


@pytest.mark.slow
def test_the_generator_is_deterministic_per_seed_and_files_reload_identically(tmp_path):
    a, _, paths = random_scenarios.draw_scenarios(5, seed=11, out_dir=tmp_path)
    b, _, _ = random_scenarios.draw_scenarios(5, seed=11)
    c, _, _ = random_scenarios.draw_scenarios(5, seed=12)
    assert a == b and a != c
    for scenario, path in zip(a, paths):
        assert load_scenario(path) == scenario


def test_the_generator_rejects_infeasible_draws_with_their_reason(monkeypatch):
    # Widen the region past the arm's reach: many draws must be rejected, and counted.
    monkeypatch.setattr(random_scenarios, "REGION_LOW", np.array([-0.1, -0.7, 0.2]))
    monkeypatch.setattr(random_scenarios, "REGION_HIGH", np.array([0.9, 0.7, 0.9]))
    scenarios, rejected, _ = random_scenarios.draw_scenarios(6, seed=2)
    assert len(scenarios) == 6
    assert sum(rejected.values()) > 0
    assert set(rejected) <= {"start in collision", "target in collision",
                             "start within the safety margin of an obstacle",
                             "target within the safety margin of an obstacle",
                             "start within the human's bracing distance of an obstacle it sees",
                             "target within the human's bracing distance of an obstacle it sees", "start out of the workspace",
                             "target out of the workspace", "start out of the arm's reach",
                             "target out of the arm's reach"}


def _rows(path):
    with open(path, newline="") as f:
        return list(csv.DictReader(f))


@pytest.mark.slow
def test_a_small_study_runs_end_to_end_and_writes_every_file(tmp_path):
    table = run_study(4, seed=5, policies=["mpc_only", "trust_safe_stop", "trust_safe_stop+barrier"],
                      out_dir=tmp_path, workers=2, duration_s=2.0, progress=False)
    for name in ("results.csv", "collisions.csv", "table.md", "table.json", "study.json", "study_metrics.png",
                 "study_metrics.pdf", "peak_force_distribution.png", "peak_force_distribution.pdf",
                 "paired_differences.png", "paired_differences.pdf", "failures_by_kind.png", "failures_by_kind.pdf"):
        assert (tmp_path / name).stat().st_size > 0
    rows = _rows(tmp_path / "results.csv")
    assert len(rows) == 12 and len({(r["trial"], r["policy"]) for r in rows}) == 12
    # Every collided trial has its obstacles in collisions.csv, with who knows them, and no other trial has.
    collided = {(r["trial"], r["policy"]) for r in rows if r["collision_free"] == "False"}
    entered = _rows(tmp_path / "collisions.csv")
    assert {(r["trial"], r["policy"]) for r in entered} == collided
    assert all(r["known_by"] in ("human", "robot", "both") for r in entered)
    assert sum(table["failures"][p]["collided"] for p in table["failures"]) == len(collided)
    assert all(f["collision_unrecorded"] == 0 for f in table["failures"].values())
    assert len(list((tmp_path / "scenarios").glob("*.yaml"))) == 4
    for policy in ("mpc_only", "trust_safe_stop", "trust_safe_stop+barrier"):
        entry = table["policies"][policy]
        assert entry["trials"] == 4
        for key in ("collision_free_rate", "collision_free_ci95", "reached_target_rate",
                    "peak_human_force_N_mean", "intervening_force_s_mean", "time_to_target_s_mean", "failed"):
            assert key in entry
    assert "trust_safe_stop - mpc_only" in table["paired"]
    assert table["trials_run"] == 12 and table["throughput_trials_per_s"] > 0
    assert table["paper"]["trust_safe_stop"]["collision_free_rate"] == 0.88


@pytest.mark.slow
def test_resume_after_a_kill_finishes_without_rerunning_done_trials(tmp_path):
    command = [sys.executable, "-m", "cotransport.cli", "study", "--trials", "4", "--seed", "5",
               "--workers", "1", "--duration", "2", "--out", str(tmp_path)]
    process = subprocess.Popen(command, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL,
                               start_new_session=True)
    results = tmp_path / "results.csv"
    deadline = time.time() + 300
    while time.time() < deadline and (not results.exists() or len(_rows(results)) < 2):
        time.sleep(0.2)
    os.killpg(process.pid, signal.SIGKILL)
    process.wait()
    done = {(r["trial"], r["policy"]): r["wall_time_s"] for r in _rows(results)}
    assert 2 <= len(done) < 8, "the kill came too late to test resuming"
    run_study(4, seed=5, policies=["mpc_only", "trust_safe_stop"], out_dir=tmp_path, resume=True,
              workers=1, duration_s=2.0, progress=False)
    rows = _rows(results)
    assert len(rows) == 8 and len({(r["trial"], r["policy"]) for r in rows}) == 8
    for r in rows:  # what was done before the kill was kept, not rerun
        key = (r["trial"], r["policy"])
        if key in done:
            assert r["wall_time_s"] == done[key]


@pytest.mark.slow
def test_a_finished_study_is_not_overwritten_without_resume(tmp_path):
    run_study(1, seed=5, policies=["mpc_only"], out_dir=tmp_path, workers=1, duration_s=0.5, progress=False)
    with pytest.raises(ValueError, match="--resume"):
        run_study(1, seed=5, policies=["mpc_only"], out_dir=tmp_path, workers=1, duration_s=0.5, progress=False)


@pytest.mark.slow
def test_the_dask_executor_gives_the_same_results_as_local_processes(tmp_path):
    pytest.importorskip("dask.distributed")
    columns = ("trial", "policy", "collision_free", "reached_target", "peak_human_force_N",
               "intervening_force_s", "mean_alpha")
    run_study(4, seed=9, policies=["mpc_only", "trust_safe_stop"], out_dir=tmp_path / "local",
              workers=2, duration_s=1.5, progress=False)
    run_study(4, seed=9, policies=["mpc_only", "trust_safe_stop"], out_dir=tmp_path / "dask",
              executor="dask", workers=2, duration_s=1.5, progress=False)
    local = sorted(tuple(r[c] for c in columns) for r in _rows(tmp_path / "local" / "results.csv"))
    dask = sorted(tuple(r[c] for c in columns) for r in _rows(tmp_path / "dask" / "results.csv"))
    assert len(local) == 8 and local == dask


def test_wilson_interval():
    low, high = wilson_interval(51, 100)
    assert low == pytest.approx(0.4134, abs=1e-3) and high == pytest.approx(0.6058, abs=1e-3)
    assert wilson_interval(0, 4)[0] == 0.0


@pytest.mark.slow
def test_the_mpc_benchmark_reports_every_required_key():
    from cotransport.studies.bench import BENCH_RUNS, benchmark_mpc
    report = benchmark_mpc(n_states=4, run_seconds=0.5, peer_states=2)
    assert report["states"] == 4
    for key in ("fast_update_ms", "sparse_update_ms"):
        assert set(report[key]) == {"p50", "p99", "max"} and report[key]["p50"] > 0
    assert report["sparse_over_fast_p50"] > 0
    check = report["local_optimality_check"]
    assert check["cost_ratio"]["states_compared"] + check["reference_failures"] == 4
    assert check["cost_ratio"]["median"] == pytest.approx(1.0, abs=0.05)
    assert set(report["fast_update_breakdown_ms"]) >= {"linearisation", "condensing", "daqp"}
    assert set(report["peers"]) == {"casadi_ipopt", "snopt_reference", "sparse_clarabel"}
    for name, peer in report["peers"].items():
        assert peer["p50"] > 0 and report["speedup_p50"][name] > 0
        assert peer["failures"] + (peer["cost_ratio_median"] is not None) >= 1
    assert report["max_violation_m"] >= 0 and report["max_violation_points_m"] >= 0
    assert set(report["fast_update_cpu_ms"]) == {"p50", "p99", "max"}
    assert check["violation_over_reference_m"]["worst"] is not None
    assert set(report["closed_loop"]["min_clearance_robot_known_m"]) == {
        f"{name}:{policy}" for name, policy, _ in BENCH_RUNS}


def test_the_table_does_not_depend_on_the_order_trials_finished_in(tmp_path):
    from cotransport.studies.study import RESULT_COLUMNS
    from cotransport.studies.table import make_table
    rng = np.random.default_rng(3)
    rows = [{"trial": f"trial_{i:03d}", "policy": p, "success": str(bool(rng.random() < 0.7)),
             "reached_target": "True", "peak_human_force_N": str(rng.uniform(5, 60)),
             "intervening_force_s": str(rng.uniform(0, 3)), "time_to_target_s": "5.0", "error": ""}
            for i in range(30) for p in ("a", "b")]
    tables = []
    for order in (rows, rows[::-1], list(rng.permutation(rows))):
        path = tmp_path / f"{len(tables)}.csv"
        with path.open("w", newline="") as f:
            writer = csv.DictWriter(f, fieldnames=RESULT_COLUMNS, extrasaction="ignore")
            writer.writeheader()
            writer.writerows(order)
        tables.append(make_table(path, ["a", "b"]))
    assert tables[0] == tables[1] == tables[2]


@pytest.mark.slow
def test_a_small_campaign_runs_judges_and_writes_every_file(tmp_path):
    from cotransport.studies.campaign import run_campaign
    report = run_campaign(tmp_path, ["trust_safe_stop+barrier", "trust_safe_stop"], scenes=["fig4_wall_unknown_to_human"],
                          magnitudes=[1.0], faults=["none", "nan"], adversaries=["steady"], workers=2, progress=False)
    for name in ("campaign.csv", "campaign.md", "campaign.json", "campaign_unsafe.png", "campaign_unsafe.pdf"):
        assert (tmp_path / name).stat().st_size > 0
    rows = _rows(tmp_path / "campaign.csv")
    # 7 targets (the wall the robot knows, six workspace faces), the NaN fault with each: 14 per configuration.
    assert len(rows) == 28 and len(list((tmp_path / "scenarios").glob("*.yaml"))) == 28
    safe, paper = report["configurations"]["trust_safe_stop+barrier"], report["configurations"]["trust_safe_stop"]
    assert safe["runs"] == paper["runs"] == 14
    assert safe["unsafe"] == 0  # a steady push of all of U^h at every face and the wall, sensor NaNs or not
    assert paper["unsafe"] > 0 and paper["unsafe_preventable"] == paper["unsafe"]
    assert all(r["reason"] for r in rows if r["unsafe"] == "True")


@pytest.mark.slow
def test_a_campaign_run_ending_with_a_passive_hand_runs_until_the_target_and_says_when(tmp_path):
    """The push toward the panel the robot knows, then zero force (push and
    release); and no human at all: each must reach the target within
    LIVENESS_S of the last push (#20, liveness)."""
    from cotransport.studies.campaign import LIVENESS_S, run_campaign
    report = run_campaign(tmp_path, ["trust_safe_stop+barrier"], scenes=["fig4_wall_unknown_to_human"],
                          magnitudes=[1.0], faults=["none"], adversaries=["push_release", "absent"], workers=2,
                          progress=False)
    rows = [r for r in _rows(tmp_path / "campaign.csv") if r["target"] in ("wall", "none")]
    assert len(rows) == 2 and all(r["passive_end"] == "True" for r in rows)
    assert all(r["reached_target"] == "True" and 0 <= float(r["target_after_last_push_s"]) <= LIVENESS_S
               for r in rows), rows
    live = report["configurations"]["trust_safe_stop+barrier"]["liveness"]
    assert live["passive_runs"] == 8 and live["reached_target"] == 8 and not live["not_reached"]
    assert report["configurations"]["trust_safe_stop+barrier"]["unsafe"] == 0


@pytest.mark.slow
def test_a_campaign_on_the_dynamic_arm_pushes_with_the_certified_human(tmp_path):
    """--arm dynamic: the UR5e as a plant, the scene's U^h set to what the arm
    certifies (Fig. 4's 70 N is beyond it), a steady push at all of it toward
    the panel: safe."""
    from cotransport.diagrams.guarantee import guarantee
    from cotransport.diagrams.scenario import apply_overrides, load_scenario, shipped_scenario
    from cotransport.studies.campaign import run_campaign
    from cotransport.studies.configurations import configuration_overrides
    scene = load_scenario(shipped_scenario("fig4_wall_unknown_to_human"), check_reach=False)
    apply_overrides(scene, {**configuration_overrides("trust_safe_stop+barrier"), "robot.arm": "dynamic"})
    entry = guarantee(scene)
    assert not entry["covered"] and 0 < entry["certified_human_force_N"] < scene.human.force_limit_N
    report = run_campaign(tmp_path, ["trust_safe_stop+barrier"], scenes=["fig4_wall_unknown_to_human"],
                          magnitudes=[1.0], faults=["none"], adversaries=["steady"], workers=2, progress=False,
                          arm="dynamic")
    rows = _rows(tmp_path / "campaign.csv")
    wall = [r for r in rows if r["target"] == "wall"]
    assert len(wall) == 1 and wall[0]["arm"] == "dynamic"
    assert float(wall[0]["human_force_limit_N"]) == entry["certified_human_force_N"]
    assert report["configurations"]["trust_safe_stop+barrier"]["unsafe"] == 0, report["unsafe_runs"]


def test_a_bad_adversary_specification_is_one_line_and_exit_code_2(tmp_path, capsys):
    from cotransport.cli import main as cli_main
    for args, words in ((["--adversaries", "steady,tickle"], "--adversaries"), (["--magnitudes", "1.5"], "(0, 1]"),
                        (["--faults", "smoke"], "--faults"), (["--policies", "reckless"], "--policies"),
                        (["--scenes", "nowhere"], "--scenes")):
        assert cli_main(["campaign", "--out", str(tmp_path / "c"), *args]) == 2
        err = capsys.readouterr().err
        assert err.count("\n") == 1 and words in err, err


@pytest.mark.slow
def test_a_field_of_a_configuration_variant_set_by_the_user_applies_on_top_of_it(tmp_path, capsys):
    """--set controller.safety_filter.FIELD=VALUE reaches the trials of a
    +barrier configuration (before, the configuration's fresh variant replaced
    it: the study measured the default twice); setting the variant itself is
    refused, since the configuration's name would then lie."""
    from cotransport.cli import main as cli_main
    from cotransport.diagrams.scenario import shipped_scenario
    from cotransport.studies.engine import run_trial
    from cotransport.studies.study import StudyTrial
    scene = str(shipped_scenario("default"))
    capped = run_trial(StudyTrial(scene, "trust_safe_stop+barrier", 4.0,
                                  overrides={"controller.safety_filter.max_speed_m_per_s": 0.1}))
    free = run_trial(StudyTrial(scene, "trust_safe_stop+barrier", 4.0))
    assert capped["summary"]["max_speed_m_per_s"] <= 0.1 + 1e-6 < free["summary"]["max_speed_m_per_s"]
    assert cli_main(["study", "--trials", "1", "--out", str(tmp_path / "s"),
                     "--set", "controller.safety_filter=none"]) == 2
    assert "--set controller.safety_filter" in capsys.readouterr().err
