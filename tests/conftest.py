"""Shared fixtures: scenarios built in code (never edited shipped files)."""

import logging

import pytest

from cotransport.diagrams.scenario import Scenario, ObstacleConfig, load_scenario, shipped_scenario

logging.getLogger("drake").setLevel(logging.WARNING)


@pytest.fixture
def scenario() -> Scenario:
    """The default scenario, without the arm (faster), validated."""
    sc = load_scenario(shipped_scenario("default"), check_reach=False)
    sc.robot.simulate_arm = False
    return sc


def box(name, center, size, known_by="both"):
    return ObstacleConfig(name=name, kind="box", known_by=known_by, center=list(center), size=list(size))


def wall(name, point, normal, known_by="both"):
    return ObstacleConfig(name=name, kind="wall", known_by=known_by, point=list(point), normal=list(normal))
