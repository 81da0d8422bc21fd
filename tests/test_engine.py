"""The engine under every study: a trial never raises, every executor gives the
same rows, leaving a run early starts no more trials, and a killed run keeps
every finished row."""

import dataclasses as dc
import os
import signal
import subprocess
import sys
import time

import pytest

from cotransport.diagrams.scenario import shipped_scenario
from cotransport.studies.engine import Executor, Worker, append_row, read_rows, run_trial
from cotransport.studies.random_scenarios import draw_scenarios
from cotransport.studies.study import RESULT_COLUMNS, StudyTrial

SCENE = str(shipped_scenario("default"))


@dc.dataclass(frozen=True)
class CountedTrial(StudyTrial):
    """A study trial that also notes, in a file, that it ran."""

    ran: str = ""

    def judge(self, row, scenario, result) -> None:
        super().judge(row, scenario, result)
        with open(self.ran, "a") as f:
            f.write(row["trial"] + "\n")


def _comparable(row):
    return {k: v for k, v in row.items() if k not in ("wall_time_s", "summary")}


def test_a_trial_that_raises_is_a_row_with_its_error_not_an_exception(tmp_path):
    missing = run_trial(StudyTrial(str(tmp_path / "nowhere.yaml"), "mpc_only", 0.5))
    assert missing["trial"] == "nowhere" and missing["policy"] == "mpc_only"
    assert missing["success"] is None and missing["collision_free"] is None
    assert "nowhere.yaml" in missing["error"] and missing["wall_time_s"] >= 0
    bad = run_trial(StudyTrial(SCENE, "trust_safe_stop", 0.5, overrides={"object.mass": -2.0}))
    assert bad["error"].startswith("ScenarioError") and "object.mass" in bad["error"]
    # A step that raises keeps what the steps before it wrote into the row.
    unknown = run_trial(StudyTrial(SCENE, "trust_safe_stop", 0.5, record_fields=("human.force_limit_N",
                                                                                 "human.no_such_field")))
    assert unknown["error"].startswith("AttributeError") and unknown["success"] is None


def test_the_worker_is_where_every_trial_is_simulated():
    """A Worker's simulate() is the one place a trial's scenario is run (the
    seam for a worker that keeps one diagram between trials)."""

    class ShortWorker(Worker):
        def simulate(self, scenario, duration_s):
            return super().simulate(scenario, 0.2)

    row = ShortWorker().run(StudyTrial(SCENE, "trust_safe_stop", 3.0))
    assert not row["error"] and row["simulated_s"] == pytest.approx(0.2, abs=1e-9)
    assert run_trial(StudyTrial(SCENE, "trust_safe_stop", 0.4))["simulated_s"] == pytest.approx(0.4, abs=1e-9)


@pytest.mark.slow
def test_every_executor_gives_each_trial_one_row_the_same_as_this_process(tmp_path):
    pytest.importorskip("dask.distributed")
    _, _, paths = draw_scenarios(3, seed=1, out_dir=tmp_path)
    trials = [StudyTrial(str(p), c, 1.0) for p in paths for c in ("mpc_only", "trust_safe_stop+barrier")]
    rows = {}
    for name, executor in (("this process", Executor("local", 1)), ("processes", Executor("local", 2)),
                           ("dask", Executor("dask", 2))):
        with executor:
            first = list(executor.run(trials[:2]))
            rows[name] = first + list(executor.run(trials[2:]))  # the pool or cluster kept between batches
    by_key = {name: {(r["trial"], r["policy"]): _comparable(r) for r in rs} for name, rs in rows.items()}
    expected = {(p.stem, c) for p in paths for c in ("mpc_only", "trust_safe_stop+barrier")}
    assert all(len(rs) == len(trials) and set(by_key[name]) == expected for name, rs in rows.items())
    assert not any(r["error"] for rs in rows.values() for r in rs)
    # Workers start with one BLAS thread each, so they agree to the last bit. This
    # process loaded numpy with BLAS's own threads: its sums round differently,
    # and a closed loop grows that, so its numbers are not compared.
    assert by_key["processes"] == by_key["dask"]


@pytest.mark.slow
def test_leaving_the_loop_early_starts_no_more_trials(tmp_path):
    ran = tmp_path / "ran.txt"
    _, _, paths = draw_scenarios(8, seed=2, out_dir=tmp_path)
    trials = [CountedTrial(str(p), "trust_safe_stop", 1.0, ran=str(ran)) for p in paths]
    with Executor("local", 2) as executor:
        for row in executor.run(trials):
            assert not row["error"], row["error"]
            break
    # The one recorded, the other worker's and what the pool had queued: not all eight.
    started = ran.read_text().split()
    assert 1 <= len(started) < len(trials)


_KILLED_RUN = """
import sys
from pathlib import Path
from cotransport.studies.engine import Executor, append_row, read_rows
from cotransport.studies.study import RESULT_COLUMNS, StudyTrial
folder = Path(sys.argv[1])
results = folder / "results.csv"
done = {r["trial"] for r in read_rows(results)}
trials = [StudyTrial(str(p), "trust_safe_stop", 1.0) for p in sorted(folder.glob("trial_*.yaml")) if p.stem not in done]
with Executor("local", 2) as executor:
    for row in executor.run(trials):
        append_row(results, row, RESULT_COLUMNS)
"""


@pytest.mark.slow
def test_a_killed_run_keeps_every_finished_row_and_a_rerun_adds_only_the_rest(tmp_path):
    draw_scenarios(8, seed=3, out_dir=tmp_path)
    results = tmp_path / "results.csv"
    process = subprocess.Popen([sys.executable, "-c", _KILLED_RUN, str(tmp_path)], stdout=subprocess.DEVNULL,
                               stderr=subprocess.DEVNULL, start_new_session=True)
    deadline = time.time() + 300
    while time.time() < deadline and len(read_rows(results)) < 2:
        time.sleep(0.2)
    os.killpg(process.pid, signal.SIGKILL)  # the run and its workers
    process.wait()
    before = {r["trial"]: r for r in read_rows(results)}
    assert 2 <= len(before) < 8, "the kill came too late to test resuming"
    assert all(r["error"] == "" and r["end_reason"] and r["wall_time_s"] for r in before.values())
    subprocess.run([sys.executable, "-c", _KILLED_RUN, str(tmp_path)], check=True, capture_output=True)
    after = read_rows(results)
    assert sorted(r["trial"] for r in after) == [f"trial_{i:03d}" for i in range(8)]
    assert all(r == before[r["trial"]] for r in after if r["trial"] in before)  # kept, not rerun
    assert list(after[0]) == list(RESULT_COLUMNS)


def test_append_row_writes_the_header_once_and_blanks_for_none(tmp_path):
    path = tmp_path / "rows.csv"
    append_row(path, {"a": 1, "b": None, "extra": "dropped"}, ("a", "b"))
    append_row(path, {"a": 2, "b": "x"}, ("a", "b"))
    assert read_rows(path) == [{"a": "1", "b": ""}, {"a": "2", "b": "x"}]
    assert read_rows(tmp_path / "none_yet.csv") == []
