"""ImpedanceHuman alone: the hand's impedance, the effort that builds while it
disagrees, fatigue, yielding to what it cannot see, and its ports."""

import math

import numpy as np
from pydrake.systems.analysis import Simulator
import pytest

from cotransport.systems.humans import HandCommand, HumanTask, ImpedanceHuman, ImpedanceHumanConfig
from cotransport.systems.humans.impedance import (HAND_NAMES, Mind, capacity_after, hand_wrench, look, think)
from cotransport.systems.humans.route import plan_waypoints
from cotransport.systems.model import Obstacle, ObstacleSet, object_surface_points, rotation_matrix_WB

HALF = np.array([0.3, 0.15, 0.05])


def task(seen=(), goal=(0.55, -0.6, 0.45), start=(0.55, 0.4, 0.45), **load):
    S0 = np.zeros(12)
    S0[0:3] = start
    return HumanTask(time_step_s=0.05, mass=10.0, inertia_diagonal=(0.083, 0.31, 0.38), start=S0,
                     goal_xyz=np.array(goal, float), goal_rpy=np.zeros(3), seen=ObstacleSet(list(seen)),
                     half_size=HALF, force_limit=70.0, torque_limit=10.0, p=0.5, **load)


def state(position, velocity=(0.0, 0.0, 0.0), rpy=(0.0, 0.0, 0.0), w=(0.0, 0.0, 0.0)):
    S = np.zeros(12)
    S[0:3], S[3:6], S[9:12] = position, rpy, w
    S[6:9] = rotation_matrix_WB(np.asarray(rpy, float)).T @ np.asarray(velocity, float)  # body-frame velocity
    return S


def fresh_mind(c, t, delay_steps):
    human = ImpedanceHuman(c, t)
    context = human.CreateDefaultContext()
    get = context.get_discrete_state
    return Mind(memory=get(human._memory_index).CopyToVector(), command=get(human._command_index).CopyToVector(),
                route=plan_waypoints(t), yield_point=t.start[0:3].copy(), felt=[],
                history=np.tile(t.start, (delay_steps + 2, 1)))


def run_intent(c, t, states, steps_per_state=1):
    """think() over a sequence of object states (one per tick), newest first in
    the history; returns the minds after each tick."""
    delay = int(round(c.reaction_delay_s / t.time_step_s))
    mind, minds = fresh_mind(c, t, delay), []
    points = object_surface_points(t.half_size)
    for k, S in enumerate(states):
        mind.history = np.vstack([S, mind.history[:-1]])
        mind = think(c, t, points, delay, mind, k * t.time_step_s, np.zeros(6))
        minds.append(mind)
    return minds


def test_the_hand_is_the_impedance_of_its_command_on_the_present_state():
    command = np.zeros(len(HandCommand(np.zeros(len(HAND_NAMES)))[:]))
    h = HandCommand(command)
    h.x_ref_x, h.x_ref_y, h.x_ref_z = 0.5, 0.1, 0.4
    h.v_ref_x, h.v_ref_y, h.v_ref_z = 0.0, -0.05, 0.0
    h.effort_x, h.effort_y, h.effort_z = 2.0, -3.0, 1.0
    h.stiffness, h.damping, h.weight = 300.0, 40.0, 0.7
    h.wrist_stiffness, h.wrist_damping, h.goal_yaw = 1.0, 0.2, 0.3
    h.tremor_Fx, h.tremor_tz, h.tick_s = 0.1, 0.01, 1.0
    S = state((0.52, 0.08, 0.41), velocity=(0.01, -0.02, 0.0), rpy=(0.05, -0.02, 0.1), w=(0.0, 0.1, -0.2))
    t = 1.02
    u = hand_wrench(command, S, t, np.array([70.0] * 3 + [10.0] * 3))
    x_ref = np.array([0.5, 0.1 - 0.05 * 0.02, 0.4])
    v = rotation_matrix_WB(S[3:6]) @ S[6:9]
    force = np.array([2.0, -3.0, 1.0]) + 0.7 * (300.0 * (x_ref - S[0:3]) + 40.0 * (np.array([0, -0.05, 0]) - v))
    force[0] += 0.1
    torque = 1.0 * (np.array([0.0, 0.0, 0.3]) - S[3:6]) - 0.2 * S[9:12]
    torque[2] += 0.01
    np.testing.assert_allclose(u, np.concatenate([force, torque]), atol=1e-12)
    far = hand_wrench(command, state((0.9, 0.1, 0.4)), t, np.array([70.0] * 3 + [10.0] * 3))
    assert far[0] == -70.0  # clipped to U^h


def test_the_hand_reads_the_state_at_its_tick_and_holds_its_wrench():
    c, t = ImpedanceHumanConfig(leadership=1.0), task()
    human = ImpedanceHuman(c, t)
    simulator = Simulator(human)
    context = simulator.get_mutable_context()
    human.GetInputPort("noise").FixValue(context, np.zeros(6))
    human.GetInputPort("object_state").FixValue(context, t.start)
    simulator.AdvanceTo(0.001)  # the ticks at 0: the intent's and the hand's (on the command before it)
    at_rest = human.GetOutputPort("human_wrench").Eval(context).copy()
    command = human.command(context)[:].copy()
    moved = t.start.copy()
    moved[0] += 0.01
    human.GetInputPort("object_state").FixValue(context, moved)
    np.testing.assert_array_equal(human.GetOutputPort("human_wrench").Eval(context), at_rest)  # held: no feedthrough
    simulator.AdvanceTo(c.hand_period_s + 0.001)  # the hand's next tick, the intent's not yet
    pushed = human.GetOutputPort("human_wrench").Eval(context)
    np.testing.assert_allclose(pushed, hand_wrench(command, moved, c.hand_period_s, t.u_max), atol=1e-12)
    # The command's weight starts at its leadership: its spring pulls the object back.
    assert pushed[0] - hand_wrench(command, t.start, c.hand_period_s, t.u_max)[0] == pytest.approx(
        -c.stiffness_N_per_m * 0.01, rel=1e-9)
    assert not human.HasDirectFeedthrough(human.GetInputPort("object_state").get_index(),
                                          human.GetOutputPort("human_wrench").get_index())


def cruising(v=-0.08, ticks=100):
    """The object carried along -y at ``v`` m/s from rest (one state per tick)."""
    return [state((0.55, 0.4 + v * 0.05 * k, 0.45), velocity=(0, v, 0)) for k in range(ticks)]


def test_a_follower_with_no_share_and_nothing_in_the_way_pushes_nothing():
    c, t = ImpedanceHumanConfig(leadership=0.0, initiative_after_s=0.0, follower_share=0.0), task()
    states = cruising()
    for mind in run_intent(c, t, states):
        h = HandCommand(mind.command)
        assert h.weight == 0.0
        assert math.hypot(h.effort_x, h.effort_y, h.effort_z) < 1e-9
        u = hand_wrench(mind.command, states[-1], 0.0, t.u_max)
        assert np.linalg.norm(u[0:3]) < 1e-9


@pytest.mark.parametrize("share", [0.2, 0.35, 0.45])
def test_a_follower_supplies_its_share_of_what_the_load_it_feels_needs_and_never_resists(share):
    """Assumption 1's follower on the bench's load (the admittance's 22 kg and
    400 N·s/m): at a steady 8 cm/s its hand pushes share x 400 x 0.08 N along
    the motion; while the object gathers speed it pushes along it too."""
    c = ImpedanceHumanConfig(leadership=0.0, initiative_after_s=0.0, follower_share=share)
    t = task(load_mass_kg=22.0, load_damping_N_s_per_m=400.0)
    states = cruising()
    minds = run_intent(c, t, states)
    pushes = np.array([hand_wrench(m.command, S, 0.0, t.u_max)[0:3] for m, S in zip(minds, states)])
    assert np.all(pushes[:, 1] <= 1e-9)  # along the motion (-y) or nothing: it never resists
    np.testing.assert_allclose(pushes[-1], [0.0, -share * 400.0 * 0.08, 0.0], atol=1e-6)
    assert all(HandCommand(m.command).weight == 0.0 for m in minds)
    # Off the bench (the object alone, no damper) a steady motion needs nothing.
    alone = run_intent(c, task(), states)
    assert np.linalg.norm(hand_wrench(alone[-1].command, states[-1], 0.0, t.u_max)[0:3]) < 1e-9


def test_a_leader_does_not_add_a_followers_share():
    c = ImpedanceHumanConfig(leadership=1.0, initiative_after_s=0.0, follower_share=0.45)
    minds = run_intent(c, task(load_mass_kg=22.0, load_damping_N_s_per_m=400.0), cruising())
    h = HandCommand(minds[-1].command)
    assert (h.assist_x, h.assist_y, h.assist_z) == (0.0, 0.0, 0.0)


def test_a_followers_assist_is_within_its_capacity():
    c = ImpedanceHumanConfig(leadership=0.0, initiative_after_s=0.0, follower_share=0.45, max_push_N=5.0)
    minds = run_intent(c, task(load_mass_kg=22.0, load_damping_N_s_per_m=400.0), cruising(v=-0.25))
    magnitudes = [math.hypot(*HandCommand(m.command)[24:27]) for m in minds]
    assert max(magnitudes) == pytest.approx(5.0, rel=1e-9)  # 0.45 x 400 x 0.25 = 45 N wanted


def test_its_effort_builds_while_the_object_is_driven_toward_a_box_it_sees():
    box = Obstacle(name="box", kind="box", known_by="human", center=np.array([0.55, -0.05, 0.45]),
                   half_size=np.array([0.15, 0.05, 0.11]))
    c = ImpedanceHumanConfig(leadership=0.0, ttc_react_s=2.0, max_push_N=60.0, effort_rate_N_per_s=150.0)
    t = task(seen=[box])
    # Driven at 5 cm/s toward the box (touching it with its centre at y = 0.15),
    # then held 6 cm short of it, the robot still pushing.
    ys = [max(0.45 - 0.0025 * k, 0.21) for k in range(200)]
    states = [state((0.55, y, 0.45), velocity=(0, -0.05 if y > 0.21 else 0.0, 0)) for y in ys]
    minds = run_intent(c, t, states)
    effort = np.array([[HandCommand(m.command).effort_x, HandCommand(m.command).effort_y,
                        HandCommand(m.command).effort_z] for m in minds])
    magnitude = np.linalg.norm(effort, axis=1)
    engaged = np.array([m.memory[0] for m in minds]) > 0.5
    assert engaged.any()
    first = int(np.argmax(engaged))
    # It reacts before contact, when the time to contact at 5 cm/s falls under
    # 2 s (10 cm short of the box, y = 0.25 perceived), after its delay.
    assert 0.25 - 0.05 * 0.2 - 0.005 <= ys[first] <= 0.25 - 0.05 * 0.2 + 0.005 + 0.0025
    # From then on it keeps disagreeing: its effort builds (slewed, not a step)
    # and is held, not a burst, down only as it tires toward its sustained push,
    # against the approach (away from the box, +y) or around it (over: +z).
    assert np.all(engaged[first:])
    assert magnitude[first + 2] < magnitude[first + 10] < magnitude[first + 20]
    assert np.all(np.diff(magnitude[first:first + 10]) <= c.effort_rate_N_per_s * 0.05 + 1e-9)
    capacities = np.array([m.memory[2] for m in minds])
    assert np.all(magnitude <= capacities + 1e-9)
    assert np.all(magnitude[first + 20:] >= 0.9 * capacities[first + 20:])
    late = effort[-1]
    assert late[1] > 0 or late[2] > abs(late[1])


def test_fatigue_lowers_its_capacity_toward_its_sustained_push_and_rest_restores_it():
    c = ImpedanceHumanConfig(max_push_N=80.0, sustained_fraction=0.5, fatigue_time_constant_s=5.0)
    capacity = c.max_push_N
    for _ in range(int(15 / 0.05)):
        capacity = capacity_after(c, capacity, True, 0.05)
    assert capacity == pytest.approx(40.0 + 40.0 * math.exp(-3.0), rel=1e-9)
    for _ in range(int(30 / 0.05)):
        capacity = capacity_after(c, capacity, False, 0.05)
    assert capacity > 79.9


def test_a_leader_held_with_no_reason_it_sees_yields_and_remembers_where():
    c = ImpedanceHumanConfig(leadership=1.0, yield_after_s=2.7, replan_after_s=100.0, initiative_after_s=0.0)
    t = task()
    held = [state((0.55, 0.4, 0.45)) for _ in range(120)]
    minds = run_intent(c, t, held)
    resolve = np.array([m.memory[4] for m in minds])
    first_yield = int(np.argmin(resolve))
    assert resolve[-1] == 0.0
    assert 2.7 <= first_yield * t.time_step_s <= 3.5  # held for its yield time, plus its reaction delay
    assert len(minds[-1].felt) == 1
    felt = minds[-1].felt[0]
    assert felt.center[1] < 0.4  # ahead of the object along its push, toward its goal


def test_a_follower_whose_pair_does_not_move_takes_the_lead():
    c = ImpedanceHumanConfig(leadership=0.0, initiative_after_s=2.0)
    minds = run_intent(c, task(), [state((0.55, 0.4, 0.45)) for _ in range(80)])
    weights = [HandCommand(m.command).weight for m in minds]
    assert weights[30] == 0.0 and weights[-1] == 1.0


def test_it_sees_the_time_to_contact():
    box = Obstacle(name="box", kind="box", known_by="human", center=np.array([0.55, 0.0, 0.45]),
                   half_size=np.array([0.15, 0.05, 0.11]))
    t = task(seen=[box])
    S = state((0.55, 0.4, 0.45))
    sight = look(t, object_surface_points(HALF), S, np.array([0.0, -0.1, 0.0]))
    assert sight.gap == pytest.approx(0.4 - 0.15 - 0.05, abs=1e-9)
    assert sight.ttc == pytest.approx(sight.gap / 0.1, rel=1e-9)
    assert look(t, object_surface_points(HALF), S, np.array([0.0, 0.1, 0.0])).ttc == math.inf


def test_bad_values_are_named():
    problems = dict(ImpedanceHumanConfig(leadership=1.5, max_push_N=-1.0, ttc_react_s=0.0,
                                         follower_share=1.0).problems())
    assert set(problems) == {"leadership", "max_push_N", "ttc_react_s", "follower_share"}
