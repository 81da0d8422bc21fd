"""Shared fixtures: scenarios built in code (never edited shipped files)."""

import logging
import os

import pytest

from cotransport.diagrams.scenario import ArbiterConfig, Scenario, ObstacleConfig, load_scenario, shipped_scenario
from cotransport.systems.safety import NoSafetyFilterConfig

logging.getLogger("drake").setLevel(logging.WARNING)


@pytest.fixture(autouse=True, scope="session")
def cold_cache(tmp_path_factory):
    """Every test session starts with an empty cache of fixed costs (the
    guarantee, the UR5e's capability: cotransport/cache.py), its own, which
    the command lines it starts inherit: no test depends on a warm cache or
    writes to the user's."""
    from cotransport.cache import ENVIRONMENT
    saved = os.environ.get(ENVIRONMENT)
    os.environ[ENVIRONMENT] = str(tmp_path_factory.mktemp("cotransport_cache"))
    yield
    if saved is None:
        os.environ.pop(ENVIRONMENT, None)
    else:
        os.environ[ENVIRONMENT] = saved


@pytest.fixture
def scenario() -> Scenario:
    """The default scenario, without the arm (faster), validated."""
    sc = load_scenario(shipped_scenario("default"), check_reach=False)
    sc.robot.simulate_arm = False
    return sc


# The paper's literal controller: no safety layer, the arbiter's paper preset.
PAPER = {"controller.safety_filter": "none", "controller.arbiter": "paper"}


def literal_controller(scenario: Scenario) -> Scenario:
    """The scenario with the paper's literal controller (as PAPER)."""
    scenario.controller.safety_filter = NoSafetyFilterConfig()
    scenario.controller.arbiter = ArbiterConfig(**ArbiterConfig.shorthands["paper"])
    return scenario


def box(name, center, size, known_by="both"):
    return ObstacleConfig(name=name, kind="box", known_by=known_by, center=list(center), size=list(size))


def wall(name, point, normal, known_by="both"):
    return ObstacleConfig(name=name, kind="wall", known_by=known_by, point=list(point), normal=list(normal))


def chromium_driver():
    """A WebDriver for Debian's headless chromium (through chromium-driver);
    skips without them, fails with COTRANSPORT_REQUIRE_BROWSER set."""
    import os
    import shutil
    missing = [name for name in ("chromium", "chromedriver") if not shutil.which(name)]
    try:
        from selenium import webdriver
        from selenium.webdriver.chrome.service import Service
    except ImportError:
        missing.append("selenium (pip install -e '.[test]')")
    if missing:
        if os.environ.get("COTRANSPORT_REQUIRE_BROWSER"):
            pytest.fail(f"COTRANSPORT_REQUIRE_BROWSER is set but {', '.join(missing)} is missing")
        pytest.skip(f"no {', '.join(missing)} (apt-get install chromium chromium-driver)")
    options = webdriver.ChromeOptions()
    for argument in ("--headless=new", "--no-sandbox", "--disable-gpu", "--disable-dev-shm-usage",
                     "--window-size=1024,768"):
        options.add_argument(argument)
    options.binary_location = shutil.which("chromium")
    driver = webdriver.Chrome(service=Service(shutil.which("chromedriver")), options=options)
    driver.set_page_load_timeout(120)
    return driver
