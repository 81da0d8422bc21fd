"""What a falsifier's search is (:mod:`cotransport.studies.falsify`): its
options, the scene every evaluation runs and the space its genes decode in.
"""

from __future__ import annotations

import dataclasses as dc

from cotransport.diagrams.scenario import Scenario, load_scenario
from cotransport.diagrams.settings import human_wrench_limits
from cotransport.studies.falsify.families import FAMILIES, Space


@dc.dataclass(frozen=True)
class SearchSpec:
    """What a search is (``falsify_spec.json``); a resumed search must match it."""

    scenario: str  # the scenario file
    overrides: dict  # --set KEY=VALUE
    seed: int  # the search's seed (each family's CMA-ES seed derives from it)
    duration_s: float  # each run's length
    segment_s: float  # a profile's segment (0: the filter's period)
    families: tuple  # of FAMILIES, in the order of the first round
    popsize: int  # per generation (0: CMA-ES's default, at most 12)

    def as_json(self) -> dict:
        return {**dc.asdict(self), "families": list(self.families)}


def filter_period(scenario) -> float:
    """The safety filter's period (Ts without a filter)."""
    Ts = scenario.controller.time_step
    return scenario.controller.safety_filter.period_s(Ts)


def base_scenario(spec: SearchSpec) -> Scenario:
    """The scene every evaluation runs: the file with its overrides, for
    ``duration_s``, to the end (no stop at the target, no stall), without the
    kinematic arm's report (unless --set asks for it)."""
    scenario = load_scenario(spec.scenario, check_reach=False, **spec.overrides)
    scenario.simulation.duration_s = spec.duration_s
    scenario.simulation.stall_timeout_s = 0.0
    scenario.simulation.stop_at_target = False
    if "robot.simulate_arm" not in spec.overrides:
        scenario.robot.simulate_arm = False
    return scenario


def search_space(spec: SearchSpec, scenario) -> Space:
    Ts, period = scenario.controller.time_step, filter_period(scenario)
    humans = period if period < Ts - 1e-12 else Ts / 4  # faster than the sensor's Ts: torques flip between its samples
    return Space(u_max=tuple(human_wrench_limits(scenario)), duration_s=spec.duration_s,
                 segment_s=spec.segment_s or period, period_s=humans)


def check_spec(spec: SearchSpec) -> None:
    """ValueError naming the option and the problem."""
    if spec.duration_s <= 0:
        raise ValueError(f"--duration: must be > 0 s, got {spec.duration_s}")
    bad = [f for f in spec.families if f not in FAMILIES]
    if bad or not spec.families:
        raise ValueError(f"--families: each must be one of {', '.join(FAMILIES)}, got {','.join(spec.families)!r}")
    if spec.popsize < 0 or spec.popsize == 1:
        raise ValueError(f"--popsize: must be >= 2 (0: CMA-ES's default), got {spec.popsize}")
    period = filter_period(base_scenario(spec))
    ratio = spec.segment_s / period
    if spec.segment_s < 0 or (spec.segment_s and abs(ratio - round(ratio)) > 1e-9):
        raise ValueError(f"--segment: must be a whole number of the safety filter's periods ({period} s), "
                         f"got {spec.segment_s}")
