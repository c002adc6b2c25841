import itertools
import math

import pytest

from harvestbench.robot import AxisLimits, RobotConfig, home_positions, workspace_from_points


def test_move_time_triangular_and_trapezoidal() -> None:
    ax = AxisLimits(speed=1.0, accel=2.0)
    assert ax.move_time(0.0) == 0.0
    # D <= v^2/a = 0.5: T = 2 sqrt(D/a)
    assert ax.move_time(0.5) == pytest.approx(2 * math.sqrt(0.25))
    assert ax.move_time(0.18) == pytest.approx(0.6)
    # D > 0.5: T = D/v + v/a
    assert ax.move_time(2.0) == pytest.approx(2.5)
    assert ax.move_time(-2.0) == pytest.approx(2.5)
    # continuous at the switch point
    assert ax.move_time(0.5 - 1e-9) == pytest.approx(ax.move_time(0.5 + 1e-9), abs=1e-6)


def test_lateral_move_is_max_of_axes() -> None:
    robot = RobotConfig(num_arms=2, x_axis=AxisLimits(1.0, 2.0), z_axis=AxisLimits(0.5, 1.0))
    assert robot.lateral_time(1.0, 0.0) == pytest.approx(1.5)
    assert robot.lateral_time(0.0, 1.0) == pytest.approx(2.5)
    assert robot.lateral_time(1.0, 1.0) == pytest.approx(2.5)


def test_workspace_and_homes_follow_spec() -> None:
    ws = workspace_from_points([(0.0, 3.0, 0.0), (1.0, 2.5, 0.4)], padding_m=0.1)
    assert (ws.x_min, ws.x_max, ws.y_min, ws.y_max) == pytest.approx((-0.1, 1.1, 2.4, 3.1))
    assert ws.y_retract == pytest.approx(2.4)
    homes = home_positions(ws, RobotConfig.uniform(3))
    # x_i = x_min + (i - 0.5)(x_max - x_min)/M when wide enough
    assert [h[0] for h in homes] == pytest.approx([-0.1 + 0.2, -0.1 + 0.6, -0.1 + 1.0])
    assert all(h[1] == pytest.approx(2.4) and h[2] == pytest.approx(0.2) for h in homes)


def test_homes_spread_by_delta_when_workspace_narrow() -> None:
    ws = workspace_from_points([(0.5, 3.0, 0.0)], padding_m=0.1)  # width 0.2
    homes = home_positions(ws, RobotConfig.uniform(4, min_gap_m=0.1))
    xs = [h[0] for h in homes]
    assert [b - a for a, b in itertools.pairwise(xs)] == pytest.approx([0.1] * 3)
    assert sum(xs) / 4 == pytest.approx(0.5)


def test_invalid_robot_parameters_rejected() -> None:
    with pytest.raises(ValueError):
        RobotConfig(num_arms=0)
    with pytest.raises(ValueError):
        AxisLimits(speed=0.0)
