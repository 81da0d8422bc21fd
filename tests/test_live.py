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


def test_a_person_starts_pushes_with_a_key_and_quits_in_a_real_browser(tmp_path):
    from selenium.webdriver.common.keys import Keys
    driver = chromium_driver()
    out = tmp_path / "live"
    process = subprocess.Popen([sys.executable, "-u", "-m", "cotransport.cli", "run", "--live", "--no-arm",
                                "--out", str(out)], stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    try:
        url = _line(process, r"Meshcat: (http://\S+)", 120).group(1)
        time.sleep(2.0)
        assert process.poll() is None, "the run must wait for a browser, not start without one"
        driver.get(url)
        _line(process, r"^connected", 60)
        page = driver.execute_script("return document.body.innerText")
        for label in ("Start (Enter)", "Quit (Esc)", "push +x (W)", "gauge: trust alpha"):
            assert label in page, label
        _press(driver, Keys.RETURN)  # the main Enter key (Keys.ENTER is the keypad's)
        time.sleep(1.0)
        _press(driver, "w", times=25, every_s=0.1)  # held: the browser repeats the key-down
        time.sleep(0.5)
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
    assert alpha_shown is not None and 0.0 <= float(alpha_shown) <= 1.0
    with (out / "log.csv").open() as f:
        rows = list(csv.DictReader(f))
    x = [float(r["x"]) for r in rows]
    pushed = [float(r["uh_Fx"]) for r in rows if r["uh_Fx"] != "nan"]
    assert max(pushed) > 25.0 and min(pushed) > -1.0  # W pushes +x, within U^h, nothing else
    assert max(x) - x[0] > 0.05  # the object moved the way the key pushes (the target lies along y)
    summary = json.loads((out / "summary.json").read_text())
    assert summary["live"]["started"] and (out / "meshcat.html").stat().st_size > 0
