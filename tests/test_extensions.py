"""The worked examples of docs/architecture.md: one variant of each of the five
kinds (a human model, a policy, a planner, a safety filter, an arm), each
written here, outside the package, registered with one line, loaded from a
scenario file by its YAML tag and run in the real diagram; the arm's own
output is logged by the one line that names its columns."""

import dataclasses as dc
import textwrap
import typing

import numpy as np
import pytest
from pydrake.common.containers import namedview
from pydrake.systems.framework import BasicVector, DiagramBuilder, LeafSystem
from pydrake.systems.primitives import ConstantVectorSource

from cotransport.diagrams.builder import MakeCollaborativeTransportDiagram
from cotransport.diagrams.run import LOGGED_OUTPUTS, LoggedOutput, simulate
from cotransport.diagrams.scenario import ScenarioError, load_scenario, validate
from cotransport.diagrams.variants import ARMS, HUMAN_MODELS, PLANNERS, POLICIES, SAFETY_FILTERS, VariantError
from cotransport.systems.arbiter import trust
from cotransport.systems.humans import HumanTask
from cotransport.systems.interfaces import ArmLimits, ArmPorts, FilterPorts
from cotransport.systems.model import ObjectDynamics
from cotransport.systems.mpc import FastMpc
from cotransport.systems.safety import SafetyStatus


@dc.dataclass
class SteadyPushConfig:
    """A human who pushes with one constant wrench (a new human model)."""

    force_N: typing.List[float] = dc.field(default_factory=lambda: [0.0, 10.0, 0.0])

    name: typing.ClassVar[str] = "steady_push"
    bracing_distance_m: typing.ClassVar[float] = 0.0

    def problems(self):
        return ()

    def make(self, task: HumanTask):
        builder = DiagramBuilder()
        wrench = np.clip(np.concatenate([self.force_N, np.zeros(3)]), -task.u_max, task.u_max)
        source = builder.AddSystem(ConstantVectorSource(wrench))
        builder.ExportOutput(source.get_output_port(), "human_wrench")
        return builder.Build()


@dc.dataclass
class HalfTrustConfig:
    """A policy that never trusts more than one half (a new policy)."""

    safe_stop: typing.ClassVar[bool] = True
    inferred_zone: typing.ClassVar[bool] = False
    uses_trust: typing.ClassVar[bool] = True
    name: typing.ClassVar[str] = "half_trust"

    def problems(self):
        return ()

    def alpha(self, u_hat_h, u_h_measured, delta_thr):
        return min(0.5, trust(u_hat_h, u_h_measured, delta_thr))


SOLVES = []  # the states CountingPlanner was asked to plan from (a test's instrument)


class CountingPlanner(FastMpc):
    """FastMpc, noting every state it plans from."""

    def solve(self, S, *args, **kwargs):
        SOLVES.append(np.array(S))
        return super().solve(S, *args, **kwargs)


@dc.dataclass
class CountingPlannerConfig:
    """A planner that wraps FastMpc (a new planner)."""

    name: typing.ClassVar[str] = "counting"

    def problems(self):
        return ()

    def make(self, settings):
        return CountingPlanner(settings)


class ForceCap(LeafSystem):
    """Clips each axis of the policy's force to +-cap_N (a new safety filter).
    Input: nominal_robot_wrench (6). Outputs: robot_wrench (6), status
    (SafetyStatus: active when it capped, and the correction; no certificate)."""

    def __init__(self, cap_N: float):
        super().__init__()
        self._cap = np.array([cap_N] * 3 + [np.inf] * 3)
        self._nominal = self.DeclareVectorInputPort("nominal_robot_wrench", 6)
        self.DeclareVectorOutputPort("robot_wrench", 6, lambda c, o: o.SetFromVector(
            np.clip(self._nominal.Eval(c), -self._cap, self._cap)), prerequisites_of_calc={self._nominal.ticket()})
        self.DeclareVectorOutputPort("status", len(SafetyStatus.get_fields()), self._status,
                                     prerequisites_of_calc={self._nominal.ticket()})

    def _status(self, context, output):
        nominal = self._nominal.Eval(context)
        status = SafetyStatus(np.zeros(len(SafetyStatus.get_fields())))
        status.active = float(np.any(np.abs(nominal) > self._cap))
        status.correction_N = np.linalg.norm(nominal[0:3] - np.clip(nominal[0:3], -self._cap[0:3], self._cap[0:3]))
        status.binding_constraint, status.min_barrier_m = -1, np.inf
        output.SetFromVector(status[:])


class ForceCapFilter:
    """ForceCap made for a task (ForceCapConfig.make): a system after the
    policy, never inside an arm's loop."""

    workspace = None
    step = None

    def __init__(self, cap_N: float):
        self._cap_N = cap_N

    def add_to(self, builder, object_state, robot_wrench):
        cap = builder.AddNamedSystem("safety_filter", ForceCap(self._cap_N))
        for port in robot_wrench:
            builder.Connect(cap.GetOutputPort("robot_wrench"), port)
        return FilterPorts(nominal_robot_wrench=(cap.GetInputPort("nominal_robot_wrench"),),
                           robot_wrench=cap.GetOutputPort("robot_wrench"), status=cap.GetOutputPort("status"))


@dc.dataclass
class ForceCapConfig:
    force_cap_N: float = 20.0

    name: typing.ClassVar[str] = "force_cap"

    def problems(self):
        if not self.force_cap_N > 0:
            yield "force_cap_N", f"must be > 0, got {self.force_cap_N}"

    def task_problems(self, task):
        return ()

    def certified_scale(self, task, limits):
        return 0.0  # a cap guarantees nothing against U^h

    def period_s(self, time_step):
        return time_step  # memoryless on the policy's held wrench: at the ticks

    def make(self, task, limits):
        return ForceCapFilter(self.force_cap_N)


ObjectSpeed = namedview("ObjectSpeed", ("speed_m_per_s",))


class Speedometer(LeafSystem):
    """|v| of the object, m/s. Input: object_state (12). Output: speed (1, ObjectSpeed)."""

    def __init__(self):
        super().__init__()
        state = self.DeclareVectorInputPort("object_state", 12)
        self.DeclareVectorOutputPort("speed", BasicVector(len(ObjectSpeed.get_fields())), lambda c, o: o.SetFromVector(
            [np.linalg.norm(state.Eval(c)[6:9])]), prerequisites_of_calc={state.ticket()})


@dc.dataclass
class FreeObjectArmConfig:
    """No arm at all: the free object, with a speedometer (a new arm)."""

    name: typing.ClassVar[str] = "free_object"

    def problems(self):
        return ()

    def limits(self, task, capabilities):
        return ArmLimits()  # the task's U^r wherever the object goes

    def add_to(self, builder, task, safety):
        obj = builder.AddNamedSystem("object", ObjectDynamics(task.params, task.start))
        speed = builder.AddNamedSystem("speedometer", Speedometer())
        builder.Connect(obj.GetOutputPort("object_state"), speed.get_input_port())
        placed = safety.add_to(builder, obj.GetOutputPort("object_state"), (obj.GetInputPort("robot_wrench"),))
        return ArmPorts(object_state=obj.GetOutputPort("object_state"), human_wrench=obj.GetInputPort("human_wrench"),
                        robot_wrench=placed.nominal_robot_wrench, applied_robot_wrench=placed.robot_wrench,
                        safety_status=placed.status, outputs={"object_speed": speed.get_output_port()})


# The one line that logs the arm's own output (its columns: arm_speed_m_per_s).
SPEED_LOGGED = LoggedOutput("object_speed", "arm_", ObjectSpeed)


EXTENSIONS = ((HUMAN_MODELS, SteadyPushConfig), (POLICIES, HalfTrustConfig), (PLANNERS, CountingPlannerConfig),
              (SAFETY_FILTERS, ForceCapConfig), (ARMS, FreeObjectArmConfig))


@pytest.fixture
def registered():
    """The five registered, as a user's package would (one line each), and the
    arm's output logged, for this test only."""
    for kind, cls in EXTENSIONS:
        kind.register(cls)
    LOGGED_OUTPUTS.append(SPEED_LOGGED)
    yield
    LOGGED_OUTPUTS.remove(SPEED_LOGGED)
    for kind, cls in EXTENSIONS:
        kind.unregister(cls)


def test_the_five_new_variants_load_by_tag_and_run_in_the_real_diagram(registered, tmp_path):
    path = tmp_path / "extended.yaml"
    path.write_text(textwrap.dedent("""
        human: {model: !SteadyPushConfig {force_N: [0.0, 0.0, 30.0]}}
        robot: {arm: !FreeObjectArmConfig {}}
        controller:
          policy: !HalfTrustConfig {}
          planner: counting
          safety_filter: !ForceCapConfig {force_cap_N: 20.0}
        """))
    scenario = load_scenario(path, check_reach=False)
    SOLVES.clear()
    result = simulate(scenario, duration_s=1.0)
    s = result.summary
    assert result.error is None
    assert (s["human_model"], s["policy"], s["planner"]) == ("steady_push", "half_trust", "counting")
    assert len(SOLVES) == 20  # one plan per Ts
    np.testing.assert_allclose(result.log["uh_Fz"][:-1], 30.0)
    assert np.nanmax(result.log["alpha"]) <= 0.5
    assert np.nanmax(np.abs(result.log["ur_Fz"])) <= 20.0 + 1e-12  # the filter's cap on the wrench applied
    assert s["safety"]["filter"] == "force_cap" and s["safety"]["active_s"] > 0  # the policy's asked for more
    assert s["safety"]["infeasible_steps"] == s["steps"]  # a cap holds no certificate
    speed = np.linalg.norm(np.column_stack([result.log[n] for n in ("vx", "vy", "vz")]), axis=1)
    np.testing.assert_allclose(result.log["arm_speed_m_per_s"][:-1], speed[1:], atol=1e-12)  # held over each row
    assert "arm" not in s  # the summary's arm entry is made from joints, and a free object has none
    assert result.log["z"][-1] > scenario.start.xyz[2]  # pushed up, the robot sharing authority


def test_an_unregistered_variant_is_an_error_naming_it(scenario):
    scenario.controller.safety_filter = ForceCapConfig()
    with pytest.raises(VariantError, match="controller.safety_filter: ForceCapConfig is not a registered safety"):
        MakeCollaborativeTransportDiagram(scenario)
    with pytest.raises(ScenarioError, match="field 'controller.safety_filter': ForceCapConfig is not a registered"):
        validate(scenario, check_reach=False)


def test_an_unregistered_tag_in_a_file_names_the_known_ones(tmp_path):
    path = tmp_path / "s.yaml"
    path.write_text("robot: {arm: !FreeObjectArmConfig {}}\n")
    with pytest.raises(ScenarioError, match="robot.arm.*unknown tag !FreeObjectArmConfig.*!KinematicArmConfig"):
        load_scenario(path, check_reach=False)


def test_a_class_that_lacks_its_kinds_interface_is_refused():
    with pytest.raises(VariantError, match="HalfTrustConfig cannot be an arm: it lacks limits, add_to"):
        ARMS.register(HalfTrustConfig)
