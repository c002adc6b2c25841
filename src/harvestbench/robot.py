"""The Cartesian multi-arm harvester of docs/spec.md section 3: configuration, workspace, homes, move times.

Pure functions on plain floats; nothing here imports anything heavy.
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Sequence
from dataclasses import dataclass

Point = tuple[float, float, float]

# docs/spec.md section 3's robot numbers: the one source of every default (AxisLimits, RobotConfig,
# `records.RobotParams` and so run configs, and the CLI's robot options).
SPEED = 1.0  # per axis, m/s
ACCEL = 2.0  # per axis, m/s^2
DETACH_TIME_S = 1.0
MIN_GAP_M = 0.10  # Delta
PADDING_M = 0.10  # gamma


@dataclass(frozen=True)
class AxisLimits:
    """Speed (m/s) and acceleration (m/s^2) of one axis."""

    speed: float = SPEED
    accel: float = ACCEL

    def __post_init__(self) -> None:
        if not (self.speed > 0 and self.accel > 0 and math.isfinite(self.speed + self.accel)):
            raise ValueError(f"axis speed and acceleration must be positive, got {self}")

    def move_time(self, distance: float) -> float:
        """Trapezoidal move time over `distance` metres (docs/spec.md section 3)."""
        d = abs(distance)
        v, a = self.speed, self.accel
        if d <= v * v / a:
            return 2.0 * math.sqrt(d / a)
        return d / v + v / a


@dataclass(frozen=True)
class RobotConfig:
    """Every number of the robot model; defaults are those of docs/spec.md section 3."""

    num_arms: int = 3
    x_axis: AxisLimits = AxisLimits()
    y_axis: AxisLimits = AxisLimits()
    z_axis: AxisLimits = AxisLimits()
    detach_time_s: float = DETACH_TIME_S
    min_gap_m: float = MIN_GAP_M  # Delta
    padding_m: float = PADDING_M  # gamma

    def __post_init__(self) -> None:
        if self.num_arms < 1:
            raise ValueError(f"num_arms must be at least 1, got {self.num_arms}")
        if self.detach_time_s < 0 or self.min_gap_m < 0 or self.padding_m < 0:
            raise ValueError("detach time, minimum gap and padding must be non-negative")

    @classmethod
    def uniform(
        cls,
        num_arms: int,
        speed: float = SPEED,
        accel: float = ACCEL,
        detach_time_s: float = DETACH_TIME_S,
        min_gap_m: float = MIN_GAP_M,
        padding_m: float = PADDING_M,
    ) -> RobotConfig:
        """A robot whose three axes share one speed and acceleration."""
        axis = AxisLimits(speed, accel)
        return cls(num_arms, axis, axis, axis, detach_time_s, min_gap_m, padding_m)

    def lateral_time(self, dx: float, dz: float) -> float:
        """X and Z move together, each on its own profile; the move ends when both arrive."""
        return max(self.x_axis.move_time(dx), self.z_axis.move_time(dz))

    def reach_time(self, dy: float) -> float:
        """Time of one extension (or one retraction) over `dy` metres."""
        return self.y_axis.move_time(dy)


@dataclass(frozen=True)
class Workspace:
    """Axis-aligned box `[x_min, x_max] x [y_min, y_max] x [z_min, z_max]` in the benchmark frame."""

    x_min: float
    x_max: float
    y_min: float
    y_max: float
    z_min: float
    z_max: float

    @property
    def width(self) -> float:
        return self.x_max - self.x_min

    @property
    def y_retract(self) -> float:
        """The retracted plane: arms travel laterally at this depth."""
        return self.y_min

    @property
    def center(self) -> Point:
        return (
            (self.x_min + self.x_max) / 2.0,
            (self.y_min + self.y_max) / 2.0,
            (self.z_min + self.z_max) / 2.0,
        )


def workspace_from_points(points: Iterable[Sequence[float]], padding_m: float = PADDING_M) -> Workspace:
    """The extent of the (ground-truth) fruit centres padded by gamma on every side."""
    pts = [tuple(float(c) for c in p) for p in points]
    if not pts:
        raise ValueError("a workspace needs at least one fruit centre")
    xs, ys, zs = zip(*pts, strict=True)
    g = padding_m
    return Workspace(min(xs) - g, max(xs) + g, min(ys) - g, max(ys) + g, min(zs) - g, max(zs) + g)


def arm_spacing(workspace: Workspace, robot: RobotConfig) -> float:
    """`d = max((x_max - x_min) / M, Delta)`."""
    return max(workspace.width / robot.num_arms, robot.min_gap_m)


def home_positions(workspace: Workspace, robot: RobotConfig) -> list[Point]:
    """Home of each arm (1..M left to right), at the retracted plane and mid-height."""
    m = robot.num_arms
    d = arm_spacing(workspace, robot)
    xc = (workspace.x_min + workspace.x_max) / 2.0
    zc = (workspace.z_min + workspace.z_max) / 2.0
    return [(xc + (i - (m + 1) / 2.0) * d, workspace.y_retract, zc) for i in range(1, m + 1)]
