"""The whole diagram: building, every shipped scenario, the command line, the Meshcat page."""

import dataclasses as dc
import json

import numpy as np
import pytest
from pydrake.systems.analysis import Simulator

from cotransport.cli import main as cli_main
from cotransport.diagrams.builder import MakeCollaborativeTransportDiagram
from cotransport.diagrams.run import simulate
from cotransport.diagrams.scenario import SCENARIO_DIR, load_scenario, shipped_scenario
from cotransport.systems.humans import ReplayHumanConfig
from cotransport.systems.arbiter.policies import FollowerConfig
from conftest import chromium_driver, literal_controller

SHIPPED = sorted(SCENARIO_DIR.glob("*.yaml"))


def test_the_diagram_builds_without_meshcat_with_named_pieces_and_ports(scenario):
    scenario.robot.simulate_arm = True
    diagram = MakeCollaborativeTransportDiagram(scenario)
    for name in ("object", "object_sampler", "human", "sensor", "mpc", "arbiter", "ur5e"):
        diagram.GetSubsystemByName(name)
    for port in ("object_state", "human_wrench", "robot_wrench", "measured_human_wrench", "u_star",
                 "u_hat_h", "arbiter_status", "mpc_diagnostics", "inferred_obstacle_points",
                 "planned_trajectory", "human_intent", "joint_positions", "joint_torques", "arm_tracking"):
        assert diagram.HasOutputPort(port), port
    simulator = Simulator(diagram)
    simulator.AdvanceTo(0.5)
    S = diagram.GetOutputPort("object_state").Eval(simulator.get_context())
    assert np.all(np.isfinite(S)) and np.linalg.norm(S[6:9]) > 0.01  # it moves


@pytest.mark.slow
@pytest.mark.parametrize("path", SHIPPED, ids=lambda p: p.stem)
def test_every_shipped_scenario_simulates_with_the_arm(path):
    scenario = load_scenario(path)
    result = simulate(scenario, duration_s=1.5)
    assert result.error is None
    assert result.summary["simulated_s"] == pytest.approx(1.5)
    assert np.all(np.isfinite(result.log["x"]))
    assert result.summary["arm"]["peak_torque_fraction"][1] > 0  # the shoulder carries the arm
    assert result.summary["mpc"]["fallback_brake_steps"] == 0


@pytest.mark.slow
def test_cli_run_writes_the_three_files(tmp_path, capsys):
    code = cli_main(["run", "--duration", "2", "--out", str(tmp_path)])
    assert code == 0
    for name in ("meshcat.html", "log.csv", "summary.json"):
        assert (tmp_path / name).stat().st_size > 0
    summary = json.loads((tmp_path / "summary.json").read_text())
    for key in ("policy", "collision_free", "reached_target", "time_to_target_s", "peak_human_force_N",
                "intervening_force_s", "min_clearance_robot_known_m", "min_clearance_human_known_m",
                "safe_stop_s", "mean_alpha", "inferred_points", "arm", "mpc"):
        assert key in summary
    header = (tmp_path / "log.csv").read_text().splitlines()[0].split(",")
    for column in ("time", "x", "yaw", "uh_Fx", "ur_Fz", "alpha", "mode", "q1", "tau6", "human_leadership"):
        assert column in header
    assert "wrote" in capsys.readouterr().out


def test_cli_bad_input_is_one_line_and_exit_code_2(tmp_path, capsys):
    bad = tmp_path / "bad.yaml"
    bad.write_text("object: {mass: -2}\n")
    assert cli_main(["run", "--scenario", str(bad), "--out", str(tmp_path / "o")]) == 2
    err = capsys.readouterr().err.strip()
    assert err.count("\n") == 0 and "object.mass" in err and str(bad) in err
    assert cli_main(["run", "--policy", "reckless", "--out", str(tmp_path / "o")]) == 2
    assert "--policy" in capsys.readouterr().err
    assert cli_main(["run", "--scenario", str(tmp_path / "missing.yaml")]) == 2


def _render(page, drawn=lambda image: image.std() > 10, within_s=60.0):
    """A screenshot (RGB array) of the saved page in headless chromium, taken
    once ``drawn`` holds (or after ``within_s``). Through WebDriver in real
    time: chromium's own --screenshot with --virtual-time-budget hangs now and
    then whatever the page (2 of 4 tries on a 1 s recording here), which is
    what kept long recordings from rendering."""
    import io
    import time
    from PIL import Image
    driver = chromium_driver()
    try:
        driver.get(page.resolve().as_uri())
        deadline = time.monotonic() + within_s
        while True:
            image = np.asarray(Image.open(io.BytesIO(driver.get_screenshot_as_png())).convert("RGB")).astype(int)
            if drawn(image) or time.monotonic() > deadline:
                return image
            time.sleep(0.5)
    finally:
        driver.quit()


def _arm_drawn(image):
    return image.std() > 10 and (image.sum(axis=-1) < 150).sum() > 500


@pytest.mark.slow
@pytest.mark.parametrize("arm", ["kinematic", "dynamic"])
def test_the_saved_meshcat_page_renders_the_arm_and_the_object(tmp_path, arm):
    assert cli_main(["run", "--duration", "1", "--set", f"robot.arm={arm}", "--out", str(tmp_path)]) == 0
    image = _render(tmp_path / "meshcat.html", _arm_drawn)
    r, g, b = image[..., 0], image[..., 1], image[..., 2]
    wood = (np.abs(r - 184) < 40) & (np.abs(g - 133) < 40) & (np.abs(b - 77) < 40) & (r > g + 20) & (g > b + 20)
    dark = image.sum(axis=-1) < 150  # the UR5e's black joint covers and cables
    assert wood.sum() > 300, "the object is not drawn"
    assert dark.sum() > 500, "the arm is not drawn"
    assert image.std() > 10, "a blank page"


@pytest.mark.slow
def test_a_full_length_recording_renders(tmp_path):
    """Fig. 4 to the target (11 s, a 17 MB page) renders, the arm large in the view."""
    assert cli_main(["run", "--scenario", str(shipped_scenario("fig4_wall_unknown_to_human")),
                     "--out", str(tmp_path)]) == 0
    summary = json.loads((tmp_path / "summary.json").read_text())
    assert summary["reached_target"] and summary["simulated_s"] > 8.0
    image = _render(tmp_path / "meshcat.html", _arm_drawn)
    dark = image.sum(axis=-1) < 150
    assert dark.sum() > 1000, "the arm is not drawn, or drawn small"
    assert image.std() > 10, "a blank page"


@pytest.mark.slow
def test_a_run_where_nobody_leads_stops_as_stalled(scenario):
    # A follower robot (alpha = 0) and a follower human: nobody moves the object
    # (the paper's literal controller: the safety layer would take a human
    # this passive for a released object and move it on to the target).
    literal_controller(scenario)
    scenario.controller.policy = FollowerConfig()
    scenario.robot.simulate_arm = False
    scenario.simulation.stall_timeout_s = 2.0
    summary = simulate(scenario, duration_s=20.0).summary
    assert summary["end_reason"] == "stalled" and not summary["reached_target"]
    assert 2.0 <= summary["simulated_s"] <= 3.0
    assert summary["stall_cause"] == "other"  # no obstacle, no route: nobody pushes


@pytest.mark.slow
def test_a_run_that_arrives_ends_at_the_target(scenario):
    scenario.robot.simulate_arm = False
    summary = simulate(scenario, duration_s=20.0).summary
    assert summary["end_reason"] == "at_target" and summary["reached_target"]
    assert summary["simulated_s"] == pytest.approx(summary["time_to_target_s"], abs=0.06)


def test_set_overrides_a_field_and_rejects_a_bad_key_or_value(tmp_path, capsys):
    out = tmp_path / "run"
    assert cli_main(["run", "--no-arm", "--no-html", "--duration", "0.5", "--out", str(out),
                     "--set", "human.model.obstacle_reaction=khatib", "--set", "simulation.stall_timeout_s=3"]) == 0
    for bad, words in (("human.model.obstacle_reactin=khatib", "unknown field"),
                       ("simulation.stall_timeout_s=soon", "expected a number"),
                       ("simulation.seed=1.5", "expected an integer"),
                       ("no_equals_sign", "KEY=VALUE"),
                       ("robot.arm.admittance.damping_N_s_per_m=300",
                        "robot.arm.admittance is not set (null): set the section first"),
                       ("controller.p=2", "--set controller.p (on ")):  # the override's, not the file's
        capsys.readouterr()
        assert cli_main(["run", "--no-arm", "--no-html", "--out", str(out), "--set", bad]) == 2
        err = capsys.readouterr().err
        assert words in err and err.count("\n") == 1, err


@pytest.mark.slow
def test_a_run_that_leaves_the_workspace_stops_as_diverged(scenario, tmp_path):
    # A recorded human pushing 60 N along x forever, and a robot that mirrors it.
    profile = tmp_path / "push.csv"
    profile.write_text("t,Fx,Fy,Fz,tx,ty,tz\n0,60,0,0,0,0,0\n100,60,0,0,0,0,0\n")
    scenario.human.model = ReplayHumanConfig(csv=str(profile))
    scenario.controller.policy = FollowerConfig()
    scenario.robot.simulate_arm = False
    literal = literal_controller(dc.replace(scenario, controller=dc.replace(scenario.controller)))
    summary = simulate(literal, duration_s=30.0).summary
    assert summary["end_reason"] == "diverged" and "left the workspace" in summary["error"]
    assert summary["simulated_s"] < 30.0
    # The default safety layer holds the same push inside the workspace.
    summary = simulate(scenario, duration_s=10.0).summary
    assert summary["end_reason"] != "diverged" and summary["workspace_violation_m"] < 0


def test_meshcat_listens_on_this_machine_only_unless_asked():
    import psutil
    from cotransport.diagrams.run import make_meshcat
    meshcat = make_meshcat()
    port = meshcat.port()
    listening = [c.laddr.ip for c in psutil.net_connections(kind="inet")
                 if c.status == psutil.CONN_LISTEN and c.laddr.port == port]
    assert listening and all(ip in ("127.0.0.1", "::1") for ip in listening), listening
    assert "localhost" in meshcat.web_url()
