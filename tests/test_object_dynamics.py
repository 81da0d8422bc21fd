"""ObjectDynamics against Drake's MultibodyPlant, autodiff and finite differences."""

import numpy as np
import pytest
from pydrake.autodiffutils import AutoDiffXd, ExtractGradient, InitializeAutoDiff
from pydrake.math import RigidTransform, RollPitchYaw, RotationMatrix
from pydrake.multibody.math import SpatialForce
from pydrake.multibody.plant import ExternallyAppliedSpatialForce, MultibodyPlant
from pydrake.multibody.tree import SpatialInertia, UnitInertia
from pydrake.common.value import Value
from pydrake.systems.analysis import ResetIntegratorFromFlags, Simulator
from pydrake.systems.framework import DiagramBuilder, LeafSystem

from cotransport.systems.model.object_dynamics import (EulerSingularityError, ObjectDynamics,
                                                 RigidBodyParameters, continuous_dynamics,
                                                 discrete_step, discrete_step_with_jacobians)
from cotransport.systems.model.rotations import rotation_matrix_WB

PARAMS = RigidBodyParameters(mass=4.0, inertia_diagonal=(0.05, 0.11, 0.13))
DT = 0.05
RNG = np.random.default_rng(1)
WRENCHES = RNG.normal(size=(40, 6)) * np.array([3, 3, 3, 0.2, 0.2, 0.2])
S0 = np.array([0.1, -0.2, 0.3, 0.2, -0.3, 0.5, 0.1, -0.05, 0.2, 0.4, -0.3, 0.6])


def wrench_at(t):
    return WRENCHES[min(int(t / DT + 1e-9), len(WRENCHES) - 1)]


class _HeldWrench(LeafSystem):
    """The piecewise-constant wrench sequence, for ObjectDynamics."""

    def __init__(self):
        super().__init__()
        self.DeclareVectorOutputPort("u", 6, lambda c, o: o.SetFromVector(wrench_at(c.get_time())))


class _FreeBodyWrench(LeafSystem):
    """The same wrench for a MultibodyPlant body: force in W at the CoM, torque given in B."""

    def __init__(self, plant, body):
        super().__init__()
        self._plant, self._body = plant, body
        self._pose_port = self.DeclareAbstractInputPort("poses", Value([RigidTransform()]))
        self.DeclareAbstractOutputPort("force", lambda: Value([ExternallyAppliedSpatialForce()]), self._calc)

    def _calc(self, context, output):
        X_WB = self._pose_port.Eval(context)[int(self._body.index())]
        u = wrench_at(context.get_time())
        f = ExternallyAppliedSpatialForce()
        f.body_index = self._body.index()
        f.p_BoBq_B = np.zeros(3)
        f.F_Bq_W = SpatialForce(X_WB.rotation().matrix() @ u[3:6], u[0:3])
        output.set_value([f])


@pytest.mark.slow
def test_matches_multibody_plant_free_body_over_two_seconds():
    # ObjectDynamics with u^h = the sequence and u^r = 0.
    builder = DiagramBuilder()
    obj = builder.AddSystem(ObjectDynamics(PARAMS, S0))
    src = builder.AddSystem(_HeldWrench())

    class _Zero(LeafSystem):
        def __init__(self):
            super().__init__()
            self.DeclareVectorOutputPort("u", 6, lambda c, o: o.SetFromVector(np.zeros(6)))

    zero = builder.AddSystem(_Zero())
    builder.Connect(src.get_output_port(), obj.GetInputPort("human_wrench"))
    builder.Connect(zero.get_output_port(), obj.GetInputPort("robot_wrench"))
    diagram = builder.Build()
    sim = Simulator(diagram)
    ResetIntegratorFromFlags(sim, "runge_kutta5", DT).set_target_accuracy(1e-12)

    # The oracle: a free body in MultibodyPlant, gravity off.
    mb = DiagramBuilder()
    plant = mb.AddSystem(MultibodyPlant(0.0))
    J = np.array(PARAMS.inertia_diagonal)
    body = plant.AddRigidBody("object", SpatialInertia(PARAMS.mass, np.zeros(3),
                                                       UnitInertia(*(J / PARAMS.mass), 0, 0, 0)))
    plant.mutable_gravity_field().set_gravity_vector(np.zeros(3))
    plant.Finalize()
    wrench = mb.AddSystem(_FreeBodyWrench(plant, body))
    mb.Connect(plant.get_body_poses_output_port(), wrench.get_input_port())
    mb.Connect(wrench.get_output_port(), plant.get_applied_spatial_force_input_port())
    mdiagram = mb.Build()
    msim = Simulator(mdiagram)
    ResetIntegratorFromFlags(msim, "runge_kutta5", DT).set_target_accuracy(1e-12)
    pctx = plant.GetMyMutableContextFromRoot(msim.get_mutable_context())
    R0 = rotation_matrix_WB(S0[3:6])
    plant.SetFreeBodyPose(pctx, body, RigidTransform(RotationMatrix(R0), S0[0:3]))
    from pydrake.multibody.math import SpatialVelocity
    plant.SetFreeBodySpatialVelocity(pctx, body, SpatialVelocity(R0 @ S0[9:12], R0 @ S0[6:9]))

    worst_p, worst_R = 0.0, 0.0
    for t in np.arange(0.1, 2.0 + 1e-9, 0.1):
        sim.AdvanceTo(t)
        msim.AdvanceTo(t)
        S = obj.get_output_port().Eval(obj.GetMyContextFromRoot(sim.get_context()))
        X = plant.EvalBodyPoseInWorld(pctx, body)
        worst_p = max(worst_p, np.max(np.abs(S[0:3] - X.translation())))
        worst_R = max(worst_R, np.max(np.abs(rotation_matrix_WB(S[3:6]) - X.rotation().matrix())))
    assert worst_p <= 1e-6
    assert worst_R <= 1e-6
    # The wrench sequence really moved and turned it (the check is not vacuous).
    assert np.linalg.norm(S[0:3] - S0[0:3]) > 0.1
    assert abs(S[5] - S0[5]) > 0.1


def test_matches_roll_pitch_yaw_convention_of_drake():
    rpy = np.array([0.3, -0.4, 1.1])
    np.testing.assert_allclose(rotation_matrix_WB(rpy), RollPitchYaw(rpy).ToRotationMatrix().matrix(), atol=1e-15)


def test_scalar_conversion_gives_the_same_model():
    system = ObjectDynamics(PARAMS, S0)
    u = np.array([1.0, -2.0, 0.5, 0.1, 0.0, -0.2])
    for converted in (system.ToAutoDiffXd(), system.ToSymbolic()):
        context = converted.CreateDefaultContext()
        converted.GetInputPort("human_wrench").FixValue(context, u)
        converted.GetInputPort("robot_wrench").FixValue(context, np.zeros(6))
        xdot = converted.EvalTimeDerivatives(context).CopyToVector()
        if xdot.dtype == object and isinstance(xdot[0], AutoDiffXd):
            xdot = np.array([v.value() for v in xdot])
        elif xdot.dtype == object:
            xdot = np.array([v.Evaluate() for v in xdot])
        np.testing.assert_allclose(xdot, continuous_dynamics(S0, u, PARAMS), atol=1e-12)


def test_leaf_system_adds_the_two_wrenches():
    system = ObjectDynamics(PARAMS, S0)
    context = system.CreateDefaultContext()
    uh, ur = np.array([1.0, 2, 3, 0.1, 0.2, 0.3]), np.array([-0.5, 0, 1, 0, 0.1, 0])
    system.GetInputPort("human_wrench").FixValue(context, uh)
    system.GetInputPort("robot_wrench").FixValue(context, ur)
    np.testing.assert_allclose(system.EvalTimeDerivatives(context).CopyToVector(),
                               continuous_dynamics(S0, uh + ur, PARAMS))
    np.testing.assert_allclose(system.GetOutputPort("object_state").Eval(context), S0)


def test_force_in_world_axes_accelerates_along_world_axes():
    S = np.zeros(12)
    S[3:6] = [0.0, 0.0, np.pi / 2]  # yawed 90 degrees
    xdot = continuous_dynamics(S, np.array([4.0, 0, 0, 0, 0, 0]), PARAMS)
    # v is in body axes: a world +x force is a body -y acceleration when yawed by +90 deg.
    np.testing.assert_allclose(rotation_matrix_WB(S[3:6]) @ xdot[6:9], [1.0, 0, 0], atol=1e-12)


@pytest.mark.parametrize("substeps,damping", [(1, (0.0, 0.0)), (3, (0.0, 0.0)), (1, (40.0, 0.3))])
def test_discrete_jacobians_match_autodiff_and_finite_differences(substeps, damping):
    params = RigidBodyParameters(3.0, (0.04, 0.09, 0.1), (0, 0, -9.81), *damping)
    S = S0 + 0.1
    u = np.array([2.0, -1.0, 30.0, 0.1, -0.2, 0.05])
    f, A, B = discrete_step_with_jacobians(S[None], u[None], DT, params, substeps)
    np.testing.assert_allclose(f[0], discrete_step(S, u, DT, params, substeps), atol=1e-14)
    x = InitializeAutoDiff(np.concatenate([S, u]))
    G = ExtractGradient(discrete_step(x[:12, 0], x[12:, 0], DT, params, substeps))
    np.testing.assert_allclose(A[0], G[:, :12], atol=1e-12)
    np.testing.assert_allclose(B[0], G[:, 12:], atol=1e-12)
    h = 1e-6
    for i in range(12):
        e = np.zeros(12)
        e[i] = h
        fd = (discrete_step(S + e, u, DT, params, substeps) - discrete_step(S - e, u, DT, params, substeps)) / (2 * h)
        np.testing.assert_allclose(A[0][:, i], fd, atol=1e-7)


def test_euler_singularity_is_a_clear_error():
    S = np.zeros(12)
    S[4] = np.pi / 2
    with pytest.raises(EulerSingularityError, match="singular"):
        continuous_dynamics(S, np.zeros(6), PARAMS)
    with pytest.raises(EulerSingularityError):
        discrete_step_with_jacobians(S[None], np.zeros((1, 6)), DT, PARAMS)


def test_a_damped_body_slows_as_its_closed_form():
    """v(t) = v0 exp(-D t / m) and w(t) = w0 exp(-D_r t / J) for a body that
    only translates (or only spins about a principal axis) under its damper."""
    params = RigidBodyParameters(21.25, (0.5, 0.6, 0.7), (0, 0, 0), 400.0, 1.0)
    S = np.zeros(12)
    S[6:9] = [0.1, -0.05, 0.02]
    for _ in range(40):
        S = discrete_step(S, np.zeros(6), 0.005, params)
    np.testing.assert_allclose(S[6:9], np.array([0.1, -0.05, 0.02]) * np.exp(-400.0 * 0.2 / 21.25), rtol=1e-5)  # RK4: (h D/m)^5 / 120 a step
    S = np.zeros(12)
    S[11] = 0.4
    for _ in range(40):
        S = discrete_step(S, np.zeros(6), 0.005, params)
    assert S[11] == pytest.approx(0.4 * np.exp(-1.0 * 0.2 / 0.7), rel=1e-8)
    # A held force reaches the damper's speed F / D.
    S = np.zeros(12)
    for _ in range(200):  # 1 s, 19 time constants
        S = discrete_step(S, np.array([20.0, 0, 0, 0, 0, 0]), 0.005, params)
    assert S[6] == pytest.approx(20.0 / 400.0, rel=1e-7)
