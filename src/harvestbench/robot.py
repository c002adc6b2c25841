"""The Cartesian multi-arm harvester of docs/spec.md section 3: configuration, workspace, homes, move times,
and its arm arrays (section 3.1: R rows of C arms, each row in its own Z band of the workspace).

Pure functions on plain floats; nothing here imports anything heavy.
"""

from __future__ import annotations

import bisect
import math
from collections.abc import Iterable, Sequence
from dataclasses import dataclass
from typing import Literal, get_args

Point = tuple[float, float, float]
Partition = Literal["equal_load", "equal_height"]
PARTITIONS: tuple[Partition, ...] = get_args(Partition)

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
    rows: int = 1  # R rows of num_arms / R arms each (docs/spec.md section 3.1)
    partition: Partition = "equal_load"  # how the rows' Z bands split the workspace (R > 1 only)

    def __post_init__(self) -> None:
        if self.num_arms < 1:
            raise ValueError(f"num_arms must be at least 1, got {self.num_arms}")
        if self.detach_time_s < 0 or self.min_gap_m < 0 or self.padding_m < 0:
            raise ValueError("detach time, minimum gap and padding must be non-negative")
        if self.rows < 1 or self.num_arms % self.rows:
            raise ValueError(f"{self.num_arms} arms do not make {self.rows} equal rows (rows must divide the arms)")
        if self.partition not in PARTITIONS:
            raise ValueError(f"partition must be one of {', '.join(PARTITIONS)}, got {self.partition!r}")

    @property
    def cols(self) -> int:
        """C: the arms of one row (all arms when R = 1)."""
        return self.num_arms // self.rows

    def row_of(self, arm: int) -> int:
        """The row (0-based, bottom first) of arm `arm` (0-based, numbered row by row)."""
        return arm // self.cols

    def arm_name(self, arm: int) -> str:
        """`Arm_k` (1-based), with its row and column when the robot has several rows."""
        if self.rows == 1:
            return f"Arm_{arm + 1}"
        return f"Arm_{arm + 1} (row {self.row_of(arm) + 1}, col {arm % self.cols + 1})"

    @classmethod
    def uniform(
        cls,
        num_arms: int,
        speed: float = SPEED,
        accel: float = ACCEL,
        detach_time_s: float = DETACH_TIME_S,
        min_gap_m: float = MIN_GAP_M,
        padding_m: float = PADDING_M,
        rows: int = 1,
        partition: Partition = "equal_load",
    ) -> RobotConfig:
        """A robot whose three axes share one speed and acceleration."""
        axis = AxisLimits(speed, accel)
        return cls(num_arms, axis, axis, axis, detach_time_s, min_gap_m, padding_m, rows, partition)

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
    """`d = max((x_max - x_min) / C, Delta)` (C = M with one row)."""
    return max(workspace.width / robot.cols, robot.min_gap_m)


Band = tuple[float, float]


def band_bounds(workspace: Workspace, robot: RobotConfig, fruit_z: Sequence[float] = ()) -> tuple[Band, ...]:
    """The Z band `(lo, hi)` of each row, bottom first (docs/spec.md section 3.1), from the
    ground-truth fruit heights `fruit_z` (needed by `equal_load`; with fewer fruit than rows the
    bands are of equal height). One row: the workspace's own Z extent."""
    lo, hi, r_n = workspace.z_min, workspace.z_max, robot.rows
    if r_n == 1:
        return ((lo, hi),)
    zs = sorted(float(z) for z in fruit_z)
    n = len(zs)
    if robot.partition == "equal_height" or n < r_n:
        h = (hi - lo) / r_n
        cuts = [lo + r * h for r in range(1, r_n)]
    else:
        cuts = [(zs[k - 1] + zs[k]) / 2.0 for k in (r * n // r_n for r in range(1, r_n))]
    edges = [lo, *cuts, hi]
    return tuple((edges[r], edges[r + 1]) for r in range(r_n))


def band_of(z: float, bands: Sequence[Band]) -> int:
    """The row (0-based) whose band holds height z: band r is `(b_{r-1}, b_r]`, the bottom band
    closed below. Heights below the workspace count to the bottom row and above it to the top
    row (the workspace limits no arm's reach, as with one row)."""
    return bisect.bisect_left([b[1] for b in bands[:-1]], z)


def home_positions(workspace: Workspace, robot: RobotConfig, fruit_z: Sequence[float] = ()) -> list[Point]:
    """Home of each arm (numbered row by row, bottom row first, each row left to right), at the
    retracted plane and at the middle height of its row's band (mid-height with one row);
    `fruit_z`: the ground-truth fruit heights (`band_bounds`)."""
    c = robot.cols
    d = arm_spacing(workspace, robot)
    xc = (workspace.x_min + workspace.x_max) / 2.0
    out: list[Point] = []
    for lo, hi in band_bounds(workspace, robot, fruit_z):
        zc = (lo + hi) / 2.0
        out += [(xc + (i - (c + 1) / 2.0) * d, workspace.y_retract, zc) for i in range(1, c + 1)]
    return out
