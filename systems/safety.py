"""The safety layer: the smallest change of the robot's wrench that keeps the
object able to stop before every obstacle the robot knows, and inside the
workspace, whatever the human does within U^h.

It acts after the policy, for every policy (``controller.safety_filter``):
:class:`NoSafetyFilterConfig` (``none``) passes the policy's wrench through
(with ``controller.arbiter: paper``, the paper's literal controller);
:class:`BrakingBarrierConfig` (``barrier``,
the default) filters it through a braking-distance control barrier function
(Ames et al. 2019), in the discrete time the robot acts in: its own period
Ts (``time_step_s``, 12.5 ms, 80 Hz by default), a whole fraction of the
planner's 50 ms, on the object's state sampled at that rate.

Why its own, faster period: against a worst-case human the object can rest
no closer to an obstacle than the distance a full push covers within one
held period plus its braking distance, Fh Ts² / (2 M) + (Fh Ts / M)² / (2
a_b): 2.9 cm at 50 ms (the planner's period, above the planner's own 2 cm
clearance, so the two would hold the pair still in front of a way the plan
takes), 1.3 mm at 12.5 ms. A UR5e's controller runs at 500 Hz (ANCHORS);
the filter's rows are closed-form and its QP has three variables, so 80 Hz
costs little.

What it guarantees, and under which assumptions
-----------------------------------------------
Translation. The object's centre moves as M dv_W/dt = F_r + F_h + M g, with
world-frame forces: exactly, whatever its rotation. For a direction n (unit,
in W, from the object toward an obstacle), the gap g along n and the
approach speed s = n·v_W, the worst human force along n is F_h,n =
sum_i |n_i| Fh_i (the box U^h) and the deceleration the robot can always
impose is a_b = (sum_i |n_i| Fr_i - F_h,n - M g·n) / M (3 m/s² for the
defaults, 100 N against 70 N on a 10 kg object). The barrier is

    h = g - margin - allowance - max(s, 0)² / (2 a_b),

the gap left after the worst-case stop. Over the next period the robot's
force is held; with a constant acceleration a toward the obstacle, the
barrier at the end of the period decreases with a, so the largest a that
keeps it >= 0 has a closed form, and the constraint on the robot is one
linear row n·F_r <= M a* - F_h,n - M g·n. When h >= 0 now, braking as hard as
U^r allows lies exactly on that row (it keeps h where it is), so the row is
feasible and, applied every period:

    if h >= 0 at one tick and the human's force stays in U^h, then h >= 0 at
    every later tick and the gap stays >= margin + allowance between them.

This holds for each constraint alone, and for several at once when their
directions do not compete for the same axis of U^r: the workspace faces are
axis-aligned, and so is a box's constraint when the object's world-aligned
bounding box (which contains it) is kept outside the box along a face
direction; two constraints along one axis have opposite directions, of which
the object approaches at most one. Per box the filter keeps whichever has
the largest barrier of those six face directions and the best separating
axis of the object itself (diagonal for a yawed object, whose bounding box
is centimetres too big: 10 deg of yaw adds 5 cm along y); a diagonal
direction, like an oblique wall, can compete with another row.

Which direction per box. Any one separating direction with h >= 0 keeps the
object out of the box, and the six face directions are candidates at every
tick, so the guarantee needs only that the row enforced for a box belongs to
a candidate with h >= 0: that candidate's h is still >= 0 at the next tick,
which again has one. Among those, the filter enforces the one the policy's
force breaks least (ties: the largest barrier), the smallest change over the
disjunction of the directions rather than of the most separated one alone:
passing under a panel, the object's gap along the panel's face closes while
its gap below the panel stays; enforcing the face's row (the larger barrier
until the object is under it) would hold the pair at the barrier's standoff
in front of a way that is free. With no candidate at h >= 0 (a start inside
the standoff) the largest barrier is enforced. If the rows
then admit no wrench in U^r the filter brakes on every axis as hard as it
can and reports ``feasible = 0``. Where the human is stronger than the robot
along n (a_b <= 0) no robot within U^r can keep the object out; the filter
brakes as hard as it can and reports ``preventable = 0``. A state that starts
with h < 0 (a start closer to what the robot knows than the barrier's
standoff) is outside the guarantee; the filter pushes it out.

Speed. Each world axis of v_W is held within ``max_speed_m_per_s / sqrt(3)``
(so the speed is at most ``max_speed_m_per_s``) by the same one-period rows,
against the worst human force: F_r,i within [M(-c - v_i)/Ts + Fh_i,
M(c - v_i)/Ts - Fh_i] (minus gravity). The interval is non-empty when c >=
Fh_i Ts / M (0.35 m/s for the defaults); the default c is 0.58 m/s.

Rotation, the stated limit. The object's bounding box grows with its
rotation by at most rho |w| per second (rho its half-diagonal). The barrier
subtracts an allowance rho (|w| Ts + |w|² / (2 alpha_b)), the turn until the
rotation could be braked, alpha_b = min_i (taur_i - tauh_i) / J_i. It stays
valid from tick to tick only while the rotation is braked (the allowance used
at one tick then exceeds the growth over the period plus the next tick's
allowance by rho Ts (w - w') / 2 >= 0), so within 2 cm of a boundary the
filter brakes the rotation. It brakes against the measured human torque, so
the error of that measurement turns the object a little each period: the
barrier can then dip below zero by rho sigma_tau Ts² / J per period (0.2 mm
for the default sensor's 0.02 N·m on the roll axis; it does not accumulate,
each tick measures the gap anew), which the 5 mm margin absorbs. The human's
torque, however, cannot be bounded in discrete time: 10 N·m on the 0.083
kg·m² roll axis turns the object by 0.15 rad within one 50 ms period, before
any 20 Hz controller has reacted, which moves a corner by 5 cm. So the angular
speed is capped (``max_angular_speed_rad_per_s`` per body axis) against the
*measured* human torque, and the guarantee above is for the forces of U^h
with the human's torque as measured. The adversarial campaign pushes with
forces.

Sensing. The filter reads only the object's state, which a robot holding it
knows from its own joints; the human's force enters as its worst case, so the
guarantee does not depend on the wrist sensor (a frozen, biased or NaN
reading changes what the policy asks for, not what the filter allows). A
non-finite policy wrench is replaced by zero before filtering; the output is
always finite.
"""

import dataclasses as dc
import math
import typing

import numpy as np
from pydrake.common.containers import namedview
from pydrake.common.value import Value
from pydrake.solvers import MathematicalProgram
from pydrake.systems.framework import LeafSystem, ValueProducer

from cotransport.systems.daqp_qp import DaqpQpSolver
from cotransport.systems.interfaces import FilterInputs, FilterPorts, LoggedOutput, TransportTask, finite_or_none
from cotransport.systems.obstacles import box_corners, box_separation_and_gradient
from cotransport.systems.rotations import rotation_matrices_and_partials, rotation_matrix_WB
from cotransport.systems.sampler import SampleAndHold

# Within this barrier value of a boundary, the filter brakes the rotation, m.
_ROTATION_BRAKE_BAND_M = 0.02
SAFETY_STATUS_NAMES = ("active", "min_barrier_m", "binding_constraint", "feasible", "speed_capped",
                       "correction_N", "preventable")
SafetyStatus = namedview("SafetyStatus", SAFETY_STATUS_NAMES)
"""Named entries of the filter's ``status`` port: active (1 when it changed the
wrench), the smallest barrier value h (m), the index of that constraint (-1
none; see :func:`barrier_constraints`), feasible (0 when no wrench in U^r met
every row), speed_capped (1 when a speed row changed the wrench), the size of
the change (N), preventable (0 when the human is stronger than the robot
along the binding direction)."""


@dc.dataclass
class NoSafetyFilterConfig:
    """``controller.safety_filter: !NoSafetyFilterConfig {}`` (shorthand ``none``):
    no safety layer, the policy's wrench goes to the robot (with
    ``controller.arbiter: paper``, the paper's literal controller)."""

    name: typing.ClassVar[str] = "none"

    def problems(self):
        return ()

    def period_s(self, time_step: float) -> float:
        return time_step

    def add_to(self, builder, task: TransportTask, inputs: FilterInputs) -> FilterPorts:
        return FilterPorts(robot_wrench=inputs.policy_wrench, status=None)

    def logged_outputs(self, task: TransportTask) -> tuple:
        return ()

    def summary(self, log: dict, task: TransportTask) -> dict | None:
        return None

    def active(self, log: dict) -> np.ndarray:
        return np.zeros(len(log["time"]), bool)


@dc.dataclass
class BrakingBarrierConfig:
    """``controller.safety_filter: !BrakingBarrierConfig {...}`` (shorthand
    ``barrier``, the default): the braking-distance barrier of the module doc
    and a speed bound, at its own period on the object's state sampled at it.
    Systems: ``safety_filter`` (SafetyFilter) and ``safety_sampler``."""

    # The filter's period, s: a whole fraction of controller.time_step (the
    # module doc: the standoff it keeps from an obstacle grows with it).
    time_step_s: float = 0.0125
    # The object's speed bound, m/s: each world axis within this / sqrt(3).
    # At most 1 m/s; ISO 10218-1's 250 mm/s is what the planner itself keeps.
    max_speed_m_per_s: float = 1.0
    # The clearance the barrier keeps from every obstacle the robot knows, m
    # (the planner keeps controller.mpc.safety_margin_m, 20 mm, on its own).
    margin_m: float = 0.005
    # Keep the object inside the workspace X too (its six faces).
    guard_workspace: bool = True
    # The angular speed bound per body axis, rad/s (see the module doc).
    max_angular_speed_rad_per_s: float = 1.0

    name: typing.ClassVar[str] = "barrier"

    def problems(self):
        if not 0 < self.max_speed_m_per_s <= 1.0:
            yield "max_speed_m_per_s", f"must be in (0, 1] m/s, got {self.max_speed_m_per_s}"
        if not self.margin_m >= 0:
            yield "margin_m", f"must be >= 0, got {self.margin_m}"
        for key in ("time_step_s", "max_angular_speed_rad_per_s"):
            if not getattr(self, key) > 0:
                yield key, f"must be > 0, got {getattr(self, key)}"

    def period_s(self, time_step: float) -> float:
        return self.time_step_s

    def settings(self, task: TransportTask) -> "BarrierSettings":
        """The filter's settings for a task: C_r's walls and boxes, and the
        workspace's faces if ``guard_workspace``."""
        known = task.obstacles.known_to("robot")
        guard = self.guard_workspace
        return BarrierSettings(
            time_step=self.time_step_s, mass=task.params.mass,
            inertia_diagonal=np.asarray(task.params.inertia_diagonal, float),
            gravity_W=np.asarray(task.params.gravity_W, float), u_r_max=task.u_r_max, u_h_max=task.u_h_max,
            half_size=task.half_size, walls=tuple(o for o in known.all if o.kind == "wall"),
            boxes=tuple(o for o in known.all if o.kind == "box"),
            workspace_lower=task.obstacles.workspace_lower if guard else None,
            workspace_upper=task.obstacles.workspace_upper if guard else None,
            margin=self.margin_m, max_speed=self.max_speed_m_per_s,
            max_angular_speed=self.max_angular_speed_rad_per_s)

    def add_to(self, builder, task: TransportTask, inputs: FilterInputs) -> FilterPorts:
        safety = builder.AddNamedSystem("safety_filter", SafetyFilter(self.settings(task)))
        sampler = builder.AddNamedSystem("safety_sampler", SampleAndHold(self.time_step_s, task.start))
        builder.Connect(inputs.object_state, sampler.get_input_port())
        builder.Connect(sampler.get_output_port(), safety.GetInputPort("object_state"))
        builder.Connect(inputs.policy_wrench, safety.GetInputPort("nominal_robot_wrench"))
        builder.Connect(inputs.measured_human_wrench, safety.GetInputPort("measured_human_wrench"))
        return FilterPorts(robot_wrench=safety.GetOutputPort("robot_wrench"), status=safety.GetOutputPort("status"))

    def logged_outputs(self, task: TransportTask) -> tuple:
        return (LoggedOutput("safety_status", "safety_", SAFETY_STATUS_NAMES),)

    def summary(self, log: dict, task: TransportTask) -> dict | None:
        Ts = task.time_step
        return {
            "filter": self.name,
            "active_s": float(Ts * np.count_nonzero(self.active(log))),
            "speed_capped_s": float(Ts * np.count_nonzero(np.nan_to_num(log["safety_speed_capped"]) > 0.5)),
            "infeasible_steps": int(np.count_nonzero(np.nan_to_num(log["safety_feasible"], nan=1) < 0.5)),
            "min_barrier_m": finite_or_none(np.nanmin(log["safety_min_barrier_m"])),
            "max_correction_N": finite_or_none(np.nanmax(log["safety_correction_N"])),
        }

    def active(self, log: dict) -> np.ndarray:
        return np.nan_to_num(log["safety_active"]) > 0.5


@dc.dataclass(frozen=True)
class BarrierSettings:
    """What the filter needs, SI units, world frame W."""

    time_step: float  # Ts, s
    mass: float  # kg
    inertia_diagonal: np.ndarray  # (3,) kg·m²
    gravity_W: np.ndarray  # (3,) m/s²
    u_r_max: np.ndarray  # (6,) U^r half-widths, N and N·m
    u_h_max: np.ndarray  # (6,) U^h half-widths
    half_size: np.ndarray  # (3,) the object's, m
    walls: tuple  # robot-known walls (Obstacle)
    boxes: tuple  # robot-known boxes (Obstacle)
    workspace_lower: np.ndarray | None  # (3,) or None: the workspace is not guarded
    workspace_upper: np.ndarray | None
    margin: float  # m
    max_speed: float  # m/s (norm)
    max_angular_speed: float  # rad/s per body axis

    @property
    def constraint_count(self) -> int:
        return len(self.walls) + len(self.boxes) + (6 if self.workspace_lower is not None else 0)


@dc.dataclass(frozen=True)
class Constraint:
    """One row n·F_r <= bound of the filter (see the module doc)."""

    label: str
    n: np.ndarray  # (3,) unit, W, toward the obstacle
    gap: float  # m
    barrier: float  # h, m
    bound: float  # N
    preventable: bool  # a_b > 0: U^r can out-brake U^h along n


def _max_acceleration(G0: float, s: float, a_b: float, Ts: float) -> float:
    """The largest constant acceleration toward the obstacle over one period
    after which the barrier is still >= 0 (G0 = gap - margin - allowance)."""
    G = G0 - s * Ts
    at_rest_end = G + 0.5 * s * Ts  # the barrier if the period ends at zero approach speed
    if at_rest_end < 0:
        return 2.0 * G / Ts**2
    x = a_b * (-0.5 * Ts + math.sqrt(0.25 * Ts**2 + 2.0 * at_rest_end / a_b))
    return (x - s) / Ts


def constraint_geometry(settings: BarrierSettings, S: np.ndarray):
    """The candidate directions at state S, by constraint: (label, [(n, gap),
    ...]) for each workspace face, robot-known wall and robot-known box (a
    box's six face directions of the object's bounding box and its best
    separating axis), and the object's velocity in W. The part of the rows
    that does not depend on the rotation allowance."""
    s = settings
    R = rotation_matrix_WB(S[3:6])
    corners = S[0:3] + box_corners(s.half_size) @ R.T
    lo, hi = corners.min(axis=0), corners.max(axis=0)
    eye = np.eye(3)
    groups = []
    if s.workspace_lower is not None:
        for i in range(3):
            groups.append((f"workspace_{'xyz'[i]}+", [(eye[i], float(s.workspace_upper[i] - hi[i]))]))
            groups.append((f"workspace_{'xyz'[i]}-", [(-eye[i], float(lo[i] - s.workspace_lower[i]))]))
    for o in s.walls:
        groups.append((o.name, [(o.normal, -float(np.max((corners - o.point) @ o.normal)))]))
    if s.boxes:
        Rb, dRb = rotation_matrices_and_partials(S[None, 3:6])
    for o in s.boxes:
        box_lo, box_hi = o.center - o.half_size, o.center + o.half_size
        candidates = [(eye[i], float(box_lo[i] - hi[i])) for i in range(3)]
        candidates += [(-eye[i], float(lo[i] - box_hi[i])) for i in range(3)]
        # The best separating axis: the exact gap for the object's own
        # attitude, where the world-aligned box around a yawed object is
        # centimetres too big (10 deg of yaw adds 5 cm along y).
        gap, _, axis = box_separation_and_gradient(S[None], s.half_size, o, dRb, Rb)
        if np.linalg.norm(axis[0]) > 0.5:
            candidates.append((-axis[0] / np.linalg.norm(axis[0]), float(gap[0])))
        groups.append((o.name, candidates))
    return groups, R @ S[6:9]


def rotation_allowance(settings: BarrierSettings, w: float) -> float:
    """The growth of the object's extent until a rotation at |w| rad/s is
    braked, m (module doc)."""
    s = settings
    alpha_b = float(np.min((s.u_r_max[3:6] - s.u_h_max[3:6]) / s.inertia_diagonal))
    rho = float(np.linalg.norm(s.half_size))
    return rho * (w * s.time_step + (w * w / (2 * alpha_b) if alpha_b > 0 else w * s.time_step))


def constraint_rows(settings: BarrierSettings, geometry, allowance: float, nominal_force=None) -> list:
    """The rows for a rotation allowance: per constraint, of its candidates
    with barrier >= 0 the one ``nominal_force`` (N, W) breaks least, ties to
    the largest barrier (without a nominal force, or none >= 0: the largest
    barrier). See the module doc."""
    s = settings
    groups, v_W = geometry

    def row(label, n, gap):
        n_abs = np.abs(n)
        F_h = float(n_abs @ s.u_h_max[0:3])
        F_g = s.mass * float(s.gravity_W @ n)
        a_b = (float(n_abs @ s.u_r_max[0:3]) - F_h - F_g) / s.mass
        approach = float(n @ v_W)
        G0 = gap - s.margin - allowance
        if a_b <= 0:
            return Constraint(label, n, gap, -np.inf if approach > 0 else G0,
                              -float(n_abs @ s.u_r_max[0:3]), False)
        barrier = G0 - max(approach, 0.0) ** 2 / (2 * a_b)
        bound = s.mass * _max_acceleration(G0, approach, a_b, s.time_step) - F_h - F_g
        return Constraint(label, n, gap, barrier, bound, True)

    chosen = []
    for label, candidates in groups:
        rows = [row(label, n, gap) for n, gap in candidates]
        valid = [c for c in rows if c.barrier >= 0]
        if nominal_force is None or not valid:
            chosen.append(max(rows, key=lambda c: c.barrier))
        else:
            chosen.append(min(valid, key=lambda c: (max(0.0, float(c.n @ nominal_force) - c.bound), -c.barrier)))
    return chosen


def barrier_constraints(settings: BarrierSettings, S: np.ndarray, w_next: np.ndarray | None = None,
                        nominal_force=None) -> list:
    """The filter's rows at state S: each workspace face, each robot-known wall,
    and per robot-known box the candidate direction chosen by
    :func:`constraint_rows` for ``nominal_force`` (N, W; None: the largest
    barrier). The
    rotation allowance uses the larger of |w| and |w_next| (the angular
    velocity expected at the next tick), so that it does not grow between ticks."""
    w = float(np.linalg.norm(S[9:12]))
    if w_next is not None:
        w = max(w, float(np.linalg.norm(w_next)))
    return constraint_rows(settings, constraint_geometry(settings, S), rotation_allowance(settings, w), nominal_force)


class SafetyFilter(LeafSystem):
    """The braking-barrier safety layer (see the module doc).

    Input ports:
        object_state (12): S at the tick (held), see object_dynamics.
        nominal_robot_wrench (6): the policy's u^r (force W N, torque O N·m).
        measured_human_wrench (6): the wrist sensor's u^h_{t-Ts}; only its
            torque is used (the angular speed bound), the forces enter as the
            worst case of U^h.
    Output ports:
        robot_wrench (6): the filtered u^r, always in U^r and finite.
        status (7): ``SafetyStatus``.

    Memoryless: both outputs are functions of the inputs at the tick. The
    force part is the projection of the policy's force onto the rows (a
    3-variable QP, a ``MathematicalProgram`` built once, solved by DAQP only
    when the policy's force breaks a row).
    """

    def __init__(self, settings: BarrierSettings):
        super().__init__()
        self._settings = settings
        self._state_port = self.DeclareVectorInputPort("object_state", 12)
        self._nominal_port = self.DeclareVectorInputPort("nominal_robot_wrench", 6)
        self._measured_port = self.DeclareVectorInputPort("measured_human_wrench", 6)
        prog = self._prog = MathematicalProgram()
        self._force = prog.NewContinuousVariables(3, "F_r")
        self._cost = prog.AddQuadraticCost(2 * np.eye(3), np.zeros(3), self._force, is_convex=True)
        self._bounds = prog.AddBoundingBoxConstraint(-settings.u_r_max[0:3], settings.u_r_max[0:3], self._force)
        count = max(settings.constraint_count, 1)
        self._rows = prog.AddLinearConstraint(np.zeros((count, 3)), np.full(count, -np.inf),
                                              np.full(count, np.inf), self._force)
        self._qp = DaqpQpSolver(prog)
        # One filtering per Context, shared by both outputs.
        self._filtered = self.DeclareCacheEntry(
            "filtered", ValueProducer(allocate=Value((np.zeros(6), np.zeros(len(SAFETY_STATUS_NAMES)))).Clone,
                                      calc=lambda c, value: value.set_value(self.filter(c))),
            {self.all_input_ports_ticket()})
        filtered = {self._filtered.ticket()}
        self.DeclareVectorOutputPort("robot_wrench", 6, lambda c, o: o.SetFromVector(self._filtered.Eval(c)[0]),
                                     prerequisites_of_calc=filtered)
        self.DeclareVectorOutputPort("status", len(SAFETY_STATUS_NAMES),
                                     lambda c, o: o.SetFromVector(self._filtered.Eval(c)[1]),
                                     prerequisites_of_calc=filtered)

    @property
    def settings(self) -> BarrierSettings:
        return self._settings

    def filter(self, context):
        """(robot wrench (6), status (7)) for the inputs in ``context``."""
        return filter_wrench(self._settings, self._state_port.Eval(context), self._nominal_port.Eval(context),
                             self._measured_port.Eval(context), self._project)

    def _project(self, nominal_force, lower, upper, rows):
        """The point of {lower <= F <= upper, n_j·F <= b_j} nearest nominal_force, or None."""
        self._cost.evaluator().UpdateCoefficients(2 * np.eye(3), -2 * nominal_force, 0.0, is_convex=True)
        self._bounds.evaluator().set_bounds(lower, upper)
        count = self._rows.evaluator().num_constraints()
        A = np.zeros((count, 3))
        b = np.full(count, np.inf)
        for j, c in enumerate(rows):
            A[j], b[j] = c.n, c.bound
        self._rows.evaluator().UpdateCoefficients(A, np.full(count, -np.inf), b)
        result = self._qp.solve()
        return result.z if result.success else None


def filter_wrench(settings: BarrierSettings, S, nominal, measured, project):
    """The filtered wrench and the status vector (see :class:`SafetyFilter`)."""
    s = settings
    nominal = np.where(np.isfinite(nominal), nominal, 0.0)
    tau_h = np.where(np.isfinite(measured[3:6]), measured[3:6], 0.0)
    Ts, M = s.time_step, s.mass
    v_W = rotation_matrix_WB(S[3:6]) @ S[6:9]
    # Speed: each world axis within c after the period, against the worst human force.
    c = s.max_speed / math.sqrt(3.0)
    gravity = M * s.gravity_W
    box_lower, box_upper = -s.u_r_max[0:3], s.u_r_max[0:3]
    lower = np.maximum(box_lower, M * (-c - v_W) / Ts + s.u_h_max[0:3] - gravity)
    upper = np.minimum(box_upper, M * (c - v_W) / Ts - s.u_h_max[0:3] - gravity)
    to_rest = np.clip(-M * v_W / Ts - gravity, box_lower, box_upper)
    lower, upper = np.where(lower <= upper, lower, to_rest), np.where(lower <= upper, upper, to_rest)
    # Rotation: each body axis within the bound after the period, against the measured torque.
    J, w = s.inertia_diagonal, S[9:12]
    tau_lower = np.maximum(-s.u_r_max[3:6], J * (-s.max_angular_speed - w) / Ts - tau_h)
    tau_upper = np.minimum(s.u_r_max[3:6], J * (s.max_angular_speed - w) / Ts - tau_h)
    tau_brake = np.clip(-J * w / Ts - tau_h, -s.u_r_max[3:6], s.u_r_max[3:6])
    ok = tau_lower <= tau_upper
    torque = np.clip(nominal[3:6], np.where(ok, tau_lower, tau_brake), np.where(ok, tau_upper, tau_brake))

    force = np.clip(nominal[0:3], lower, upper)
    geometry = constraint_geometry(s, S)  # once per tick; the rows twice, for two allowances
    speed_w = float(np.linalg.norm(w))
    rows = constraint_rows(s, geometry, rotation_allowance(s, speed_w), force)
    if rows and min(r.barrier for r in rows) < _ROTATION_BRAKE_BAND_M:
        # Near a boundary the allowance for the rotation holds only while the
        # rotation is braked (module doc): stop it within the period.
        torque = tau_brake
    w_next = float(np.linalg.norm(w + (torque + tau_h) * Ts / J))
    rows = constraint_rows(s, geometry, rotation_allowance(s, max(speed_w, w_next)), force)
    speed_capped = bool(np.any(force != np.clip(nominal[0:3], box_lower, box_upper)))
    feasible = True
    if any(r.n @ force > r.bound + 1e-9 for r in rows):
        # The barrier rows come first: the speed bounds (against a human who
        # might push the other way) must not take the braking force they need.
        projected = project(nominal[0:3], lower, upper, rows)
        if projected is None:
            projected = project(nominal[0:3], box_lower, box_upper, rows)
        if projected is None or not np.all(np.isfinite(projected)):
            feasible = False
            force = to_rest.copy()
            worst = min(rows, key=lambda r: r.barrier)
            away = np.abs(worst.n) > 1e-9
            force[away] = -s.u_r_max[0:3][away] * np.sign(worst.n[away])
        else:
            force = np.clip(projected, box_lower, box_upper)
    u = np.concatenate([force, torque])
    binding = int(np.argmin([r.barrier for r in rows])) if rows else -1
    status = np.array([
        float(np.any(u != np.clip(nominal, -s.u_r_max, s.u_r_max))),
        rows[binding].barrier if rows else np.inf, binding, float(feasible), float(speed_capped),
        float(np.linalg.norm(force - nominal[0:3])),
        float(rows[binding].preventable) if rows else 1.0])
    return u, status
