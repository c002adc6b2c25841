import math

import pytest

from harvestbench.plan import Plan
from harvestbench.robot import RobotConfig
from harvestbench.verify import execute, order_violation

ROBOT2 = RobotConfig.uniform(2)
ROBOT3 = RobotConfig.uniform(3)


def plan(*arms: list[tuple[float, float, float]], schedule: tuple[tuple[float, ...], ...] | None = None) -> Plan:
    return Plan(len(arms), tuple(tuple(a) for a in arms), schedule)


def test_swapped_arms_are_an_order_violation() -> None:
    p = plan([(1.0, 3.0, 0.0)], [(0.0, 3.0, 0.0)])
    v = order_violation(p)
    assert v is not None and (v.left, v.right, v.left_x, v.right_x) == (1, 2, 1.0, 0.0)
    assert order_violation(plan([(0.0, 3.0, 0.0)], [(1.0, 3.0, 0.0)])) is None


def test_order_violation_ignores_empty_arms_and_spans_non_adjacent_arms() -> None:
    assert order_violation(plan([(0.5, 3, 0)], [], [(0.4, 3, 0)])) is not None
    assert order_violation(plan([], [(0.5, 3, 0)], [])) is None
    # equal X is not a violation (strictly greater is)
    assert order_violation(plan([(0.5, 3, 0)], [(0.5, 3, 0)])) is None


def test_racing_carriages_collide_though_x_sets_are_ordered() -> None:
    # Arm 1 from x=0 to 0.5, arm 2 from x=1.0 to 0.55, both at t=0 (a=2, v=1).
    homes = [(0.0, 2.9, 0.0), (1.0, 2.9, 0.0)]
    p = plan([(0.5, 2.9, 0.0)], [(0.55, 2.9, 0.0)])
    assert order_violation(p) is None
    ex = execute(p, homes, ROBOT2, y_retract=2.9)
    assert ex.collision and ex.conflict is not None
    # Both decelerating: x1 = 0.5 - (1 - t)^2, x2 = 0.55 + (T2 - t)^2 with T2 = 2 sqrt(0.45 / 2).
    t2 = 2 * math.sqrt(0.225)
    b, c = -2 * (t2 + 1.0), t2 * t2 + 1.0 - 0.05
    t_hit = (-b - math.sqrt(b * b - 8 * c)) / 4
    assert ex.conflict.time_s == pytest.approx(t_hit, abs=1e-7)
    assert ex.conflict.gap_m == pytest.approx(0.1, abs=1e-7)
    assert (ex.conflict.left, ex.conflict.right) == (1, 2)


def test_same_paths_staggered_in_time_do_not_collide() -> None:
    homes = [(0.0, 2.9, 0.0), (1.0, 2.9, 0.0)]
    # Arm 2 leaves the area before arm 1 arrives: arm 2 goes right first.
    p = plan([(0.7, 2.9, 0.0)], [(1.2, 2.9, 0.0), (0.85, 2.9, 0.0)])
    ex = execute(p, homes, ROBOT2, y_retract=2.9)
    assert not ex.collision


def test_idle_arm_at_home_blocks_neighbour_that_crosses_it() -> None:
    homes = [(0.0, 3.0, 0.0), (0.5, 3.0, 0.0), (1.0, 3.0, 0.0)]
    p = plan([(0.8, 3.0, 0.0)], [], [])
    assert order_violation(p) is None
    ex = execute(p, homes, ROBOT3, y_retract=3.0)
    assert ex.collision and ex.conflict is not None
    # D = 0.8 > v^2/a: x1 = t^2 until t = 0.5 (x = 0.25), then 0.25 + (t - 0.5); 0.4 at t = 0.65
    assert ex.conflict.time_s == pytest.approx(0.65, abs=1e-7)
    assert (ex.conflict.left, ex.conflict.right) == (1, 2)


def test_makespan_and_timeline_hand_computed() -> None:
    homes = [(0.0, 2.5, 0.0)]
    robot = RobotConfig.uniform(1)
    p = plan([(2.0, 3.0, 0.18), (2.0, 2.5, 0.0)])
    ex = execute(p, homes, robot, y_retract=2.5, detach_times=[[1.5, 0.5]])
    # pick 1: lateral max(T(2.0)=2.5, T(0.18)=0.6) = 2.5, reach T(0.5)=1.0 twice, detach 1.5
    # pick 2: lateral max(T(0)=0, T(0.18)=0.6) = 0.6, reach 0, detach 0.5
    assert ex.picks[0].arrive == pytest.approx(2.5)
    assert ex.picks[0].done == pytest.approx(2.5 + 2.0 + 1.5)
    assert ex.makespan_s == pytest.approx(6.0 + 0.6 + 0.5)


def test_schedule_delays_moves() -> None:
    homes = [(0.0, 3.0, 0.0), (1.0, 3.0, 0.0)]
    p = plan([(0.6, 3.0, 0.0)], [(1.5, 3.0, 0.0)], schedule=((0.0,), (0.0,)))
    assert not execute(p, homes, ROBOT2, 3.0).collision
    # arm 1 waits 5 s before going: makespan = 5 + T(0.6) + detach
    p2 = plan([(0.6, 3.0, 0.0)], [(1.5, 3.0, 0.0)], schedule=((5.0,), (0.0,)))
    ex = execute(p2, homes, ROBOT2, 3.0)
    assert ex.picks[0].move_start == 5.0
    assert ex.makespan_s == pytest.approx(5.0 + 0.6 + 0.5 + 1.0)
    # a schedule entry earlier than the arm is free starts when the arm is free
    p3 = plan([(0.2, 3.0, 0.0), (0.4, 3.0, 0.0)], [], schedule=((0.0, 0.1), ()))
    ex3 = execute(p3, homes, ROBOT2, 3.0)
    assert ex3.picks[1].move_start == pytest.approx(ex3.picks[0].done)


def test_schedule_can_resolve_a_conflict() -> None:
    # Arm 2 first picks at its home (busy until t = 1), then clears the way to the right;
    # arm 1 heads for arm 2's old position and must wait.
    homes = [(0.0, 3.0, 0.0), (0.5, 3.0, 0.0)]
    arm2 = [(0.5, 3.0, 0.0), (1.2, 3.0, 0.0)]
    no_wait = plan([(0.55, 3.0, 0.0)], arm2)
    assert execute(no_wait, homes, ROBOT2, 3.0).collision
    timed = plan([(0.55, 3.0, 0.0)], arm2, schedule=((1.5,), (0.0, 0.0)))
    assert not execute(timed, homes, ROBOT2, 3.0).collision


def test_gap_exactly_delta_is_allowed() -> None:
    homes = [(0.0, 3.0, 0.0), (0.1, 3.0, 0.0)]
    assert not execute(plan([], []), homes, ROBOT2, 3.0).collision
    homes_close = [(0.0, 3.0, 0.0), (0.0999, 3.0, 0.0)]
    ex = execute(plan([], []), homes_close, ROBOT2, 3.0)
    assert ex.collision and ex.conflict is not None and ex.conflict.time_s == 0.0


def test_carriage_positions_follow_the_profile() -> None:
    homes = [(0.0, 3.0, 0.0)]
    ex = execute(plan([(2.0, 3.0, 0.0)]), homes, RobotConfig.uniform(1), 3.0)
    assert ex.carriage_x(1, 0.25) == pytest.approx(0.0625)  # a t^2 / 2
    assert ex.carriage_x(1, 1.0) == pytest.approx(0.25 + 0.5)  # cruise
    assert ex.carriage_x(1, 2.5) == pytest.approx(2.0)
    assert ex.carriage_x(1, 100.0) == pytest.approx(2.0)
