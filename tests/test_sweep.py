"""Sweeps: a 2 x 2 grid of 3-trial cells, locally and on a local Dask cluster, resumed after a kill."""

import csv
import json
import os
import signal
import subprocess
import sys
import time

import pytest

from cotransport.cli import main
from cotransport.diagrams.scenario import load_scenario
from cotransport.studies.sweep import load_sweep, parse_axis, plot_sweep, run_sweep

X = "controller.arbiter.delta_thr=20,40"
Y = "scenes.human_only_probability=0,1"
CONFIGURATIONS = ("mpc_only", "trust_safe_stop")


def _rows(path):
    with open(path, newline="") as f:
        return list(csv.DictReader(f))


def _sweep(out, **kwargs):
    return run_sweep(parse_axis(X, "--x"), parse_axis(Y, "--y"), CONFIGURATIONS, trials=3, seed=4, out_dir=out,
                     duration_s=0.5, progress=False, **kwargs)


@pytest.mark.slow
def test_a_small_sweep_writes_every_cell_and_every_file(tmp_path):
    report = _sweep(tmp_path, workers=2)
    for name in ("sweep.csv", "sweep.json", "sweep.png", "sweep.pdf", "sweep_spec.json"):
        assert (tmp_path / name).stat().st_size > 0
    rows = _rows(tmp_path / "sweep.csv")
    assert len(rows) == 4 and {(r["x"], r["y"]) for r in rows} == {(x, y) for x in ("20.0", "40.0") for y in ("0.0", "1.0")}
    assert report["difference"] == "trust_safe_stop - mpc_only"
    for cell in report["cells"]:
        folder = tmp_path / cell["folder"]
        results = _rows(folder / "results.csv")
        assert len(results) == 6 and {r["policy"] for r in results} == set(CONFIGURATIONS)
        for r in results:  # each trial reruns alone: the cell's settings are in its scenario file
            scenario = load_scenario(r["scenario_file"], check_reach=False)
            assert scenario.controller.arbiter.delta_thr == cell["x"]
            if cell["y"] == 1.0:
                assert all(o.known_by == "human" for o in scenario.obstacles)
        d = cell["difference"]["peak_human_force_N"]
        assert d["contains_zero"] == (d["ci95"][0] <= 0.0 <= d["ci95"][1])
    assert load_sweep(tmp_path) == json.loads((tmp_path / "sweep.json").read_text())
    assert plot_sweep(report) is not None  # the figure, for a notebook


@pytest.mark.slow
def test_the_dask_executor_gives_the_local_result(tmp_path):
    pytest.importorskip("dask.distributed")
    local = _sweep(tmp_path / "local", workers=2)
    dask = _sweep(tmp_path / "dask", executor="dask", workers=2)
    assert [c["difference"] for c in local["cells"]] == [c["difference"] for c in dask["cells"]]


@pytest.mark.slow
def test_resume_after_a_kill_keeps_every_finished_trial(tmp_path):
    command = [sys.executable, "-m", "cotransport.cli", "sweep", "--x", X, "--y", Y, "--trials", "3", "--seed", "4",
               "--configurations", ",".join(CONFIGURATIONS), "--duration", "0.5", "--workers", "1",
               "--out", str(tmp_path)]
    process = subprocess.Popen(command, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, start_new_session=True)
    deadline = time.time() + 300
    done = lambda: sum(len(_rows(p)) for p in tmp_path.glob("cells/*/results.csv"))  # noqa: E731
    while time.time() < deadline and done() < 3:
        time.sleep(0.2)
    os.killpg(process.pid, signal.SIGKILL)
    process.wait()
    before = {(p.parent.name, r["trial"], r["policy"]): r["wall_time_s"]
              for p in tmp_path.glob("cells/*/results.csv") for r in _rows(p)}
    assert 3 <= len(before) < 24, "the kill came too late to test resuming"
    report = _sweep(tmp_path, workers=1, resume=True)
    assert report["trials_run"] == 24 - len(before)
    after = {(p.parent.name, r["trial"], r["policy"]): r["wall_time_s"]
             for p in tmp_path.glob("cells/*/results.csv") for r in _rows(p)}
    assert len(after) == 24 and all(after[k] == v for k, v in before.items())


@pytest.mark.parametrize("args, words", [
    (["--x", "controller.nothing=1,2"], "--x controller.nothing=1: "),
    (["--x", "controller.p=2,3"], "must be in (0, 1)"),
    (["--x", "scenes.crowd=1,2"], "scenes.crowd"),
    (["--x", "population.human.model.max_push_N.median=40,60"], "needs --population"),
    (["--configurations", "mpc_only"], "give two"),
    (["--x", "controller.p"], "expected NAME=v1,v2"),
])
def test_a_bad_sweep_is_one_line_and_exit_code_2(tmp_path, capsys, args, words):
    base = {"--x": "controller.p=0.4,0.5", "--y": "controller.arbiter.delta_thr=20,30"}
    for i in range(0, len(args), 2):
        base[args[i]] = args[i + 1]
    argv = ["sweep", "--out", str(tmp_path / "s"), "--trials", "1", "--duration", "0.1"]
    for key, value in base.items():
        argv += [key, value]
    assert main(argv) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and words in err, err


def test_a_sweeps_overrides_do_not_replace_the_people_it_draws(tmp_path):
    from cotransport.studies.population import draw_human, load_population
    from cotransport.studies.random_scenarios import DrawnScenes
    from cotransport.studies.sweep import Cell, _prepare
    population = load_population("paper")
    cell = Cell(0, 0, 0.0, 0.0, tmp_path / "cell", population,
                overrides={"human.model": "impedance", "controller.p": 0.4})
    jobs = _prepare(cell, ["mpc_only"], 2, 4, "paper", DrawnScenes(), 0.2)
    leaderships = set()
    for _, trial in jobs:
        scenario = load_scenario(trial.scenario_file, check_reach=False)
        drawn = draw_human(population, scenario.simulation.seed)
        assert scenario.human.model.leadership == drawn["human.model.leadership"] and scenario.controller.p == 0.4
        leaderships.add(scenario.human.model.leadership)
    assert len(jobs) == 2 and len(leaderships) == 2
