"""``cotransport bench run`` (studies/bench_run.py): its report on a tiny
case, and how a profile's time is shared among the parts."""

import json

import pytest

from cotransport.cli import main
from cotransport.studies.bench_run import BREAKDOWN, breakdown

CASE = "default:default:kinematic"


def test_the_run_bench_reports_each_cases_numbers(tmp_path, capsys):
    previous = tmp_path / "previous.json"
    previous.write_text(json.dumps({"cases": {CASE: {"cpu_per_sim_s": 2.0}, "other:default:dynamic": {}}}))
    out = tmp_path / "bench.json"
    assert main(["bench", "run", "--scenes", "default", "--configurations", "default", "--arms", "kinematic",
                 "--repeats", "1", "--study-trials", "0", "--command-line", "0", "--duration", "0.3",
                 "--against", str(previous), "--out", str(out)]) == 0
    report = json.loads(out.read_text())
    assert report == json.loads(capsys.readouterr().out)
    assert set(report) == {"cases", "against"} and set(report["cases"]) == {CASE}
    case = report["cases"][CASE]
    assert case["sim_s"] == pytest.approx(0.3) and case["end_reason"] == "time_limit"
    phases = case["phases_cpu_s"]
    assert set(phases) == {"build", "loop", "summary", "files"} and all(v > 0 for v in phases.values())
    whole = phases["build"] + phases["loop"] + phases["summary"]
    # Each number is rounded to 4 decimals from the unrounded phases: 5e-5 s each, over 0.3 s.
    assert case["cpu_per_sim_s"] == pytest.approx(whole / 0.3, abs=3 * 5e-5 / 0.3 + 5e-5)
    assert case["x_real_time"] == pytest.approx(1 / case["cpu_per_sim_s"], rel=1e-2)
    assert case["loop_cpu_per_sim_s"] == pytest.approx(phases["loop"] / 0.3, abs=5e-5 / 0.3 + 5e-5)
    shares = case["breakdown_share"]
    assert set(shares) == set(BREAKDOWN) and sum(shares.values()) == pytest.approx(1.0, abs=1e-3)
    assert shares["mpc"] > 0 and shares["dynamics"] > 0 and shares["filter"] > 0
    # Only the cases both reports have: this one over the previous one.
    assert report["against"] == {CASE: round(case["cpu_per_sim_s"] / 2.0, 3)}


@pytest.mark.parametrize("argument", [["--arms", "hydraulic"], ["--configurations", "fast"], ["--repeats", "0"],
                                      ["--scenes", "no_such_scene"]])
def test_the_run_bench_refuses_bad_input_in_one_line(argument, capsys):
    assert main(["bench", "run", "--study-trials", "0", "--command-line", "0", *argument]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and argument[0] in err, err


def _entry(own, callers=()):
    """A pstats entry: (calls, primitive calls, own time, cumulative time, callers' edges)."""
    return (1, 1, own, own, {caller: (1, 1, 0.0, time) for caller, time in callers})


def test_a_profiles_time_goes_to_the_part_that_spent_it():
    """Each part's own time is its; shared code's goes to its callers' parts
    by the time each call took; the model's kernels are the dynamics only when
    Drake calls them; what is called by nothing is the framework's."""
    advance = ("~", 0, "<method 'AdvanceTo' of 'pydrake.systems.analysis.Simulator_[float]' objects>")
    drake = ("~", 0, "<method 'CalcUnrestrictedUpdate' of 'pydrake' objects>")
    solve = ("/x/cotransport/systems/mpc/fast.py", 10, "solve")
    decide = ("/x/cotransport/systems/safety/filter.py", 20, "decide")
    dot = ("/x/numpy/linalg.py", 30, "dot")
    step = ("/x/cotransport/systems/model/discrete_object.py", 40, "_step")
    jacobians = ("/x/cotransport/systems/model/kernels.py", 50, "rk4_with_jacobians")
    monitor = ("/x/cotransport/diagrams/run.py", 60, "_monitor")
    stats = {advance: _entry(1.0), drake: _entry(0.5, [(advance, 2.0)]), solve: _entry(2.0, [(advance, 3.0)]),
             decide: _entry(1.0, [(drake, 1.0)]), dot: _entry(1.0, [(solve, 0.75), (decide, 0.25)]),
             step: _entry(0.5, [(drake, 0.5)]), jacobians: _entry(0.5, [(solve, 0.5)]),
             monitor: _entry(0.5, [(advance, 0.5)])}
    shares = breakdown(stats)
    whole = 7.0
    expected = dict.fromkeys(BREAKDOWN, 0.0)
    # drake's callback frame has a caller (AdvanceTo), so its own time follows it to the framework.
    expected.update(framework=1.5 / whole, mpc=3.25 / whole, filter=1.25 / whole, dynamics=0.5 / whole,
                    monitor=0.5 / whole)
    assert shares == pytest.approx(expected, abs=1e-4)
