"""The worked examples of docs/architecture.md: a new human model, a new
policy and a new planner, each written outside the package and run."""

import dataclasses as dc
import typing

import numpy as np
from pydrake.systems.primitives import ConstantVectorSource

from cotransport.diagrams.run import simulate
from cotransport.diagrams.settings import mpc_settings
from cotransport.systems.humans import HumanTask
from cotransport.systems.mpc import FastMpc
from cotransport.systems.policies import trust


@dc.dataclass
class SteadyPushConfig:
    """A human who pushes with one constant wrench (a new human model)."""

    force_N: typing.List[float] = dc.field(default_factory=lambda: [0.0, 10.0, 0.0])

    name: typing.ClassVar[str] = "steady_push"

    def make(self, task: HumanTask):
        wrench = np.clip(np.concatenate([self.force_N, np.zeros(3)]), -task.u_max, task.u_max)
        return ConstantVectorSource(wrench)


@dc.dataclass
class HalfTrustConfig:
    """A policy that never trusts more than one half (a new policy)."""

    safe_stop: typing.ClassVar[bool] = True
    inferred_zone: typing.ClassVar[bool] = False
    name: typing.ClassVar[str] = "half_trust"

    def alpha(self, u_hat_h, u_h_measured, delta_thr):
        return min(0.5, trust(u_hat_h, u_h_measured, delta_thr))


class CountingPlanner:
    """A planner that wraps FastMpc and counts its calls (a new planner)."""

    def __init__(self, settings):
        self.settings, self._fast, self.calls = settings, FastMpc(settings), 0

    def solve(self, S, previous=None, inferred_points=None, target=None, u_previous=None):
        self.calls += 1
        return self._fast.solve(S, previous, inferred_points, target, u_previous)


def test_a_new_human_model_plugs_in_by_its_config(scenario):
    from pydrake.systems.framework import DiagramBuilder

    @dc.dataclass
    class SteadyPush(SteadyPushConfig):
        def make(self, task):
            builder = DiagramBuilder()
            source = builder.AddSystem(super().make(task))
            builder.ExportOutput(source.get_output_port(), "human_wrench")
            return builder.Build()

    scenario.human.model = SteadyPush(force_N=[0.0, 0.0, 30.0])
    scenario.controller.policy = HalfTrustConfig()
    result = simulate(scenario, duration_s=1.0)
    assert result.summary["human_model"] == "steady_push" and result.summary["policy"] == "half_trust"
    np.testing.assert_allclose(result.log["uh_Fz"][:-1], 30.0)
    assert result.log["z"][-1] > scenario.start.xyz[2]  # pushed up, the robot shares authority
    assert np.nanmax(result.log["alpha"]) <= 0.5


def test_a_new_planner_plugs_in_through_the_builder(scenario):
    planner = CountingPlanner(mpc_settings(scenario))
    result = simulate(scenario, duration_s=0.5, planner=planner)
    assert result.error is None and planner.calls == 10  # one solve per Ts
