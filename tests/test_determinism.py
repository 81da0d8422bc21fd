"""The same seed gives the same run, whatever the machine's load; a study's
trial rerun alone gives the study's result."""

import subprocess
import sys

import numpy as np
import pytest

from cotransport.diagrams.run import simulate
from cotransport.diagrams.scenario import load_scenario, shipped_scenario
from cotransport.studies.configurations import configuration_overrides
from cotransport.studies.random_scenarios import draw_scenarios
from cotransport.studies.engine import run_trial
from cotransport.studies.study import StudyTrial

TIMING_COLUMNS = {"mpc_solve_ms", "mpc_update_ms"}
TIMING_KEYS = {"wall_time_s", "update_ms_p50", "update_ms_p99", "update_ms_max"}


def _fig3_mpc_only():
    scenario = load_scenario(shipped_scenario("fig3_box_known_to_human"), check_reach=False,
                             **{"human.model.obstacle_reaction": "khatib", **configuration_overrides("mpc_only")})
    scenario.robot.simulate_arm = False
    return simulate(scenario, duration_s=6.0).log


@pytest.mark.slow
def test_a_run_does_not_depend_on_the_machines_load():
    quiet = _fig3_mpc_only()
    hogs = [subprocess.Popen([sys.executable, "-c", "while True: pass"]) for _ in range(2)]
    try:
        loaded = _fig3_mpc_only()
    finally:
        for hog in hogs:
            hog.kill()
    assert set(quiet) == set(loaded)
    for column in set(quiet) - TIMING_COLUMNS:
        np.testing.assert_array_equal(quiet[column], loaded[column], err_msg=column)


def _strip(summary):
    if isinstance(summary, dict):
        return {k: _strip(v) for k, v in summary.items() if k not in TIMING_KEYS}
    return summary


@pytest.mark.slow
def test_a_study_trial_rerun_alone_gives_the_studys_result(tmp_path):
    _, _, paths = draw_scenarios(1, seed=0, out_dir=tmp_path)
    for configuration in ("trust_safe_stop", "trust_safe_stop+barrier"):
        row = run_trial(StudyTrial(str(paths[0]), configuration, duration_s=5.0))
        scenario = load_scenario(paths[0], check_reach=False, **configuration_overrides(configuration))
        scenario.robot.simulate_arm = False
        alone = simulate(scenario, duration_s=5.0).summary
        assert _strip(row["summary"]) == _strip(alone)


def test_a_trial_with_a_drawn_person_reruns_alone_from_its_scenario_file(tmp_path):
    """The person a population drew is in the trial's file: run alone, the
    trial gives the study's row."""
    from cotransport.studies.population import load_population
    population = load_population("default")
    _, _, paths = draw_scenarios(1, seed=2, out_dir=tmp_path, scenes="paper", population=population)
    row = run_trial(StudyTrial(str(paths[0]), "trust_safe_stop", duration_s=4.0,
                                record_fields=tuple(population.fields)))
    scenario = load_scenario(paths[0], check_reach=False, **configuration_overrides("trust_safe_stop"))
    scenario.robot.simulate_arm = False
    alone = simulate(scenario, duration_s=4.0).summary
    assert _strip(row["summary"]) == _strip(alone)
    assert row["human.model.max_push_N"] == scenario.human.model.max_push_N != 0.0


def test_a_trial_run_from_the_scenario_in_memory_is_the_trial_its_file_reruns(tmp_path):
    """Calibrations and sweeps hand the workers the scenario they wrote, not
    its file: the file must hold exactly that scenario."""
    import copy
    from cotransport.diagrams.scenario import save_scenario
    from cotransport.studies.population import apply_human, draw_human, load_population
    scenes, _, _ = draw_scenarios(1, seed=5, scenes="paper")
    person = copy.deepcopy(scenes[0])
    apply_human(person, draw_human(load_population("default"), person.simulation.seed))
    person.controller.delta_thr = 23.0
    path = tmp_path / "trial.yaml"
    save_scenario(person, path)
    assert load_scenario(path, check_reach=False) == person
    from_memory = run_trial(StudyTrial(str(path), "trust_safe_stop", duration_s=3.0, loaded=person))
    from_file = run_trial(StudyTrial(str(path), "trust_safe_stop", duration_s=3.0))
    assert _strip(from_memory["summary"]) == _strip(from_file["summary"])
