"""The live mode in a real browser: Debian's chromium driven by Selenium
through chromium-driver opens the page, presses Start, holds W and quits;
the run's log shows the object pushed along +x and the page the gauges."""

import csv
import json
import re
import subprocess
import sys
import time

import pytest

from conftest import chromium_driver


def _line(process, pattern, timeout_s):
    """The first line of the process's output that matches, within timeout_s."""
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        line = process.stdout.readline()
        if not line and process.poll() is not None:
            break
        match = re.search(pattern, line)
        if match:
            return match
    pytest.fail(f"the live run printed no line matching {pattern!r}")


def _press(driver, key, times=1, every_s=0.0):
    from selenium.webdriver.common.action_chains import ActionChains
    for _ in range(times):
        ActionChains(driver).send_keys(key).perform()
        time.sleep(every_s)


def _play(tmp_path, scenario, keys):
    """Run ``cotransport run --live`` on ``scenario``, open it in chromium,
    check the page, press Start, run ``keys(driver)``, Quit; returns (the
    log's rows, the summary, the alpha gauge's value as shown)."""
    from selenium.webdriver.common.keys import Keys
    driver = chromium_driver()
    out = tmp_path / "live"
    process = subprocess.Popen([sys.executable, "-u", "-m", "cotransport.cli", "run", "--live", "--no-arm",
                                "--scenario", scenario, "--out", str(out)],
                               stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    try:
        url = _line(process, r"Meshcat: (http://\S+)", 120).group(1)
        time.sleep(2.0)
        assert process.poll() is None, "the run must wait for a browser, not start without one"
        driver.get(url)
        _line(process, r"^connected", 60)
        page = driver.execute_script("return document.body.innerText")
        for label in ("Start (Enter)", "Pause (P)", "Reset (Backspace)", "Quit (Esc)", "push +x (W)",
                      "gauge: trust alpha"):
            assert label in page, label
        _press(driver, Keys.RETURN)  # the main Enter key (Keys.ENTER is the keypad's)
        time.sleep(1.0)
        keys(driver)
        alpha_shown = driver.execute_script(
            "const rows = [...document.querySelectorAll('.lil-gui .controller, .dg li')];"
            "const row = rows.find(r => r.innerText.includes('gauge: trust alpha'));"
            "const input = row && row.querySelector('input');"
            "return input ? input.value : null;")
        _press(driver, Keys.ESCAPE)
        assert process.wait(timeout=120) == 0
    finally:
        driver.quit()
        if process.poll() is None:
            process.kill()
    with (out / "log.csv").open() as f:
        rows = list(csv.DictReader(f))
    assert (out / "meshcat.html").stat().st_size > 0
    return rows, json.loads((out / "summary.json").read_text()), alpha_shown


def _column(rows, name):
    return [float(r[name]) for r in rows if r[name] != "nan"]


@pytest.mark.slow
def test_a_person_starts_pushes_with_a_key_and_quits_in_a_real_browser(tmp_path):
    rows, summary, alpha_shown = _play(tmp_path, "scenarios/default.yaml",
                                       lambda driver: _press(driver, "w", times=25, every_s=0.1))
    assert alpha_shown is not None and 0.0 <= float(alpha_shown) <= 1.0
    pushed = _column(rows, "uh_Fx")
    assert max(pushed) > 25.0 and min(pushed) > -1.0  # W pushes +x, within U^h, nothing else
    x = _column(rows, "x")
    assert max(x) - x[0] > 0.05  # the object moved the way the key pushes (the target lies along y)
    assert summary["live"]["started"]


@pytest.mark.slow
def test_fig4_by_keyboard_trust_falls_the_safe_stop_fires_and_a_reset_starts_again(tmp_path):
    """The issue's 'done when': a person holds D (push -y) toward the panel only
    the robot knows; trust falls, the safe stop fires, the panel is never
    touched; Pause holds the clock, Reset (Backspace) puts the object back."""
    from selenium.webdriver.common.keys import Keys

    def keys(driver):
        _press(driver, "d", times=40, every_s=0.1)
        _press(driver, "p")  # pause 1.5 s: the clock stands
        time.sleep(1.5)
        _press(driver, "p")
        time.sleep(0.5)
        _press(driver, Keys.BACK_SPACE)
        time.sleep(1.0)

    rows, summary, _ = _play(tmp_path, "scenarios/fig4_wall_unknown_to_human.yaml", keys)
    assert min(_column(rows, "uh_Fy")) < -25.0
    assert min(_column(rows, "alpha")) < 0.5 and 1.0 in _column(rows, "mode")  # trust fell, safe stop fired
    assert summary["collision_free"]
    (reset_at,) = summary["live"]["resets_at_s"]
    after = [r for r in rows if float(r["time"]) > reset_at]
    assert after and abs(float(after[0]["y"]) - 0.35) < 0.01  # back at the start
    # Paused 1.5 s: the clock stood, so the time played exceeds the simulated time by about that.
    assert summary["live"]["played_wall_s"] > summary["simulated_s"] + 1.0
