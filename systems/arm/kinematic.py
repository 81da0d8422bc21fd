"""The kinematic arm (``robot.arm: !KinematicArmConfig {}``, the default):
the object as a free rigid body on which the robot's wrench acts directly
(the paper's idealisation), and the UR5e following it by inverse kinematics
(:class:`~cotransport.systems.arm.ur5e.Ur5eArm`), reporting the joint torques the
wrench would need. Systems: ``object`` (DiscreteObjectDynamics, stepped at
the fastest controller's period) and, unless ``robot.simulate_arm`` is
false, ``ur5e`` (Ur5eArm, on S held at the ticks). The safety filter it is
given decides in the object's step (its ``FilterStep``, on the state at
each tick), or, a filter without a step at the object's period, as its own
system after the policy, before both.

With ``admittance`` set, the robot's wrench acts through the hand-guiding
admittance a UR5e runs on a bench (docs/arbiter.md, *The bench's loop*):
the object's model vector gets the controller's virtual mass, inertia and
damping and its state the wrist reading's low-pass (18 states).
"""


import dataclasses as dc
import typing

import numpy as np

from cotransport.systems.arm.ur5e import Ur5eArm, initial_joint_positions, make_standalone_plant
from cotransport.systems.interfaces import ArmLimits, ArmPorts, FilterPorts, TransportTask
from cotransport.systems.model import DiscreteObjectDynamics, RigidBodyParameters, admittance_model, object_model


UR5E_LOOP_PERIOD_S = 0.002  # the e-Series controller's period (500 Hz, URScript manual)


@dc.dataclass
class AdmittanceConfig:
    """``robot.arm: !KinematicArmConfig {admittance: {...}}``: the UR5e's
    hand-guiding admittance between policy (7) and the object, the loop the
    paper's robot ran (its policy "has the properties of joint impedance and
    admittance"). The controller renders ``M_v a = LP(wrist) + u^r - D v``
    (rotation likewise), the wrist reading low-passed with time constant
    ``wrist_lowpass_time_constant_s``. Virtual mass and inertia: UR's own
    admittance example for a UR5e (0.5 x 22.5 kg, 0.5 x 1 kg·m²); its damping
    (12.5 N·s/m) is for a free hand guiding an empty flange: the damping here
    is the experimenter's choice that sets the pace (docs/arbiter.md says how
    it was chosen), rotational damping from the same example (1 N·m·s/rad)."""

    virtual_mass_kg: float = 11.25
    virtual_inertia_kg_m2: float = 0.5
    damping_N_s_per_m: float = 400.0
    rotational_damping_N_m_s_per_rad: float = 1.0
    wrist_lowpass_time_constant_s: float = 0.01  # a choice: the F/T reading's filter, 16 Hz
    inertia_compensation: float = 0.0  # the share of the object's inertia the driver removes from the reading

    def problems(self):
        for name in ("virtual_mass_kg", "virtual_inertia_kg_m2", "wrist_lowpass_time_constant_s"):
            if not getattr(self, name) > 0:
                yield name, f"must be > 0, got {getattr(self, name)}"
        for name in ("damping_N_s_per_m", "rotational_damping_N_m_s_per_rad"):
            if not getattr(self, name) >= 0:
                yield name, f"must be >= 0, got {getattr(self, name)}"
        if not 0.0 <= self.inertia_compensation <= 1.0:
            yield "inertia_compensation", f"must be in [0, 1], got {self.inertia_compensation}"

    def fastest_time_constant_s(self, params) -> float:
        """The loop's fastest time constant for an object of these mass
        properties, s: 1 / the largest eigenvalue modulus of the linear
        (velocity, low-passed reading) loop, for translation
        [[-D/M_v, 1/M_v], [k m D/(M_v tau), -(1 + k m/M_v)/tau]] (k = 1 - c)
        and rotation likewise (J, J_v, D_r). The object's RK4 steps are at
        most half of it, so that any admittance a user sets stays accurate
        (RK4 is stable up to about 2.8 time constants a step)."""
        keep, tau = 1.0 - self.inertia_compensation, self.wrist_lowpass_time_constant_s
        loops = [(params.mass, self.virtual_mass_kg, self.damping_N_s_per_m)]
        loops += [(J, self.virtual_inertia_kg_m2, self.rotational_damping_N_m_s_per_rad) for J in params.inertia_diagonal]
        fastest = 0.0
        for m, M, D in loops:
            A = np.array([[-D / M, 1.0 / M], [keep * m * D / (M * tau), -(1.0 + keep * m / M) / tau]])
            fastest = max(fastest, float(np.max(np.abs(np.linalg.eigvals(A)))))
        return 1.0 / fastest

    def loop_params(self, params: RigidBodyParameters) -> RigidBodyParameters:
        """The object as the robot's wrench moves it through this admittance,
        the wrist's low-pass taken as instant: a rigid body of mass
        M_v + (1 - c) m, inertia J_v + (1 - c) J, the weight m g and the
        dampers D, D_r (ObjectModel's equations with z = r; docs/mpc.md)."""
        keep = 1.0 - self.inertia_compensation
        mass = self.virtual_mass_kg + keep * params.mass
        return RigidBodyParameters(
            mass, tuple(self.virtual_inertia_kg_m2 + keep * J for J in params.inertia_diagonal),
            tuple(params.mass * g / mass for g in params.gravity_W), self.damping_N_s_per_m,
            self.rotational_damping_N_m_s_per_rad)

    def model(self, params) -> np.ndarray:
        """The object's model vector (ObjectModel) with this admittance."""
        return admittance_model(params, self.virtual_mass_kg, (self.virtual_inertia_kg_m2,) * 3,
                                self.damping_N_s_per_m, self.rotational_damping_N_m_s_per_rad,
                                self.wrist_lowpass_time_constant_s, self.inertia_compensation)


@dc.dataclass
class KinematicArmConfig:
    """``robot.arm: !KinematicArmConfig {}`` (the default; shorthand
    ``kinematic``): the paper's idealised arm. The robot's wrench acts on the
    object (:class:`~cotransport.systems.model.DiscreteObjectDynamics`,
    equation (1) stepped with the wrenches held, named ``object``) directly,
    and :class:`Ur5eArm` (``ur5e``, unless ``robot.simulate_arm`` is false)
    follows it by inverse kinematics and reports the torques it would need.
    For the arm as a plant see
    :class:`cotransport.systems.arm.dynamic.DynamicArmConfig`."""

    name: typing.ClassVar[str] = "kinematic"
    admittance: AdmittanceConfig | None = None  # None: the robot's wrench acts on the object directly

    def problems(self):
        return iter(())

    def driven(self, params: RigidBodyParameters) -> RigidBodyParameters:
        """What the robot's wrench moves: the object, or the object under the admittance."""
        return params if self.admittance is None else self.admittance.loop_params(params)

    def task_problems(self, task: TransportTask):
        """(field, problem) of an admittance the UR5e could not render for
        this object: a time constant shorter than its controller's period."""
        if self.admittance is not None:
            fastest = self.admittance.fastest_time_constant_s(task.params)
            if fastest < UR5E_LOOP_PERIOD_S:
                yield "admittance", (f"its fastest time constant is {1000 * fastest:.3g} ms for this object "
                                     f"({task.params.mass:g} kg; the loop of the wrist's low-pass, the object's "
                                     f"inertia in its reading and M_v, D), shorter than the UR5e's "
                                     f"control period ({1000 * UR5E_LOOP_PERIOD_S:.0f} ms, 500 Hz): raise "
                                     f"virtual_mass_kg or wrist_lowpass_time_constant_s, or lower the damping")

    def limits(self, task: TransportTask, capabilities) -> ArmLimits:
        """U^r wherever the object goes, and no loop of its own; with the
        admittance, a loop the filters do not model."""
        if self.admittance is None:
            return ArmLimits()
        return ArmLimits(unmodelled="the arm's admittance (virtual mass, damping, the wrist's low-pass) is not "
                                    "the filter's model of the object, equation (1)")

    def add_to(self, builder, task: TransportTask, safety) -> ArmPorts:
        """The object and the arm, the filter ``safety`` between the policy
        and both: its step in the object's where it decides at the object's
        period, else its system."""
        step = safety.step
        inside = step is not None and abs(step.period_s - task.step_period_s) <= 1e-12 * task.step_period_s
        if self.admittance is None:
            model, start, max_step = object_model(task.params), task.start, task.max_step_s
        else:
            # The wrist's reading at rest, the start of its low-pass: the weight.
            weight = task.params.mass * np.asarray(task.params.gravity_W, float)
            model, start = self.admittance.model(task.params), np.concatenate([task.start, weight, np.zeros(3)])
            max_step = min(task.max_step_s, self.admittance.fastest_time_constant_s(task.params) / 2.0)
        obj = builder.AddNamedSystem("object", DiscreteObjectDynamics(
            model, task.step_period_s, start, decision=step if inside else None, max_step_s=max_step))
        arm, outputs = None, {}
        if task.simulate_arm:
            q0 = initial_joint_positions(task.mount, task.start)
            arm = builder.AddNamedSystem("ur5e", Ur5eArm(make_standalone_plant(task.mount), task.mount,
                                                         task.time_step_s, q0))
            outputs = {"joint_positions": arm.GetOutputPort("joint_positions"),
                       "joint_torques": arm.GetOutputPort("joint_torques"),
                       "arm_tracking": arm.GetOutputPort("tracking")}
        if inside:
            placed = FilterPorts(nominal_robot_wrench=(obj.GetInputPort("robot_wrench"),),
                                 robot_wrench=obj.GetOutputPort("applied_robot_wrench"),
                                 status=obj.GetOutputPort("status"))
            if arm is not None:
                builder.Connect(placed.robot_wrench, arm.GetInputPort("robot_wrench"))
        else:
            acted_on = (obj.GetInputPort("robot_wrench"),) + (() if arm is None else (arm.GetInputPort("robot_wrench"),))
            placed = safety.add_to(builder, obj.GetOutputPort("object_state"), acted_on)
        return ArmPorts(object_state=obj.GetOutputPort("object_state"), human_wrench=obj.GetInputPort("human_wrench"),
                        robot_wrench=placed.nominal_robot_wrench, applied_robot_wrench=placed.robot_wrench,
                        safety_status=placed.status,
                        held_object_state=(arm.GetInputPort("object_state"),) if arm is not None else (),
                        joint_positions=outputs.get("joint_positions"), outputs=outputs)
