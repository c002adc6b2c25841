"""A planning instance: fruit positions and detach times on the docs/spec.md section 3 robot, in integer ticks.

Every planner works on integer time (10 ms ticks by default): each step's duration (lateral
move + extension + detach + retraction) is rounded up to whole ticks, so a schedule of tick
start times is always executable by the real, unrounded motion model.
"""

from __future__ import annotations

import functools
import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from harvestbench.plan import Plan
from harvestbench.robot import (
    AxisLimits,
    Band,
    Point,
    RobotConfig,
    Workspace,
    band_bounds,
    home_positions,
    workspace_from_points,
)
from harvestbench.scene import Scene

TICK_S = 0.01

Sequences = list[list[int]]  # per arm, fruit indices in picking order


def circuit_sequences(arcs: list[list[tuple[int, int, Any]]], chosen: Callable[[Any], bool]) -> Sequences:
    """Per arm, the fruit in order along the chosen arcs (a, b, literal) of its circuit from the
    depot -1, as a CP-SAT solution gives them."""
    seqs: Sequences = []
    for arm_arcs in arcs:
        nxt = {a: b for a, b, lit in arm_arcs if chosen(lit)}
        seq, cur = [], -1
        while cur in nxt:
            cur = nxt[cur]
            seq.append(cur)
        seqs.append(seq)
    return seqs


def _move_times(axis: AxisLimits, d: np.ndarray) -> np.ndarray:
    v, a = axis.speed, axis.accel
    times: np.ndarray = np.where(d <= v * v / a, 2.0 * np.sqrt(d / a), d / v + v / a)
    return times


CHUNK_CELLS = 1 << 18  # cells of a step table computed at once: its temporaries stay a few MB


def _rows_per_chunk(n: int) -> int:
    """Rows of an n-column step table computed at once (the full table would make about six
    temporaries of its own size: 200 MB at 2,000 fruit)."""
    return max(1, CHUNK_CELLS // max(n, 1))


def ceil_ticks(seconds: float, tick: float = TICK_S) -> int:
    return max(0, math.ceil(seconds / tick - 1e-9))


@dataclass(frozen=True)
class Instance:
    """Fruit centres (n x 3), detach times (n), robot, workspace and homes, with step tables;
    for a robot of several rows, the rows' Z bands (`planners.arrays` plans each row alone)."""

    points: np.ndarray
    detach: np.ndarray
    robot: RobotConfig
    workspace: Workspace
    homes: tuple[Point, ...]
    tick: float = TICK_S
    bands: tuple[Band, ...] = ()  # one per row, bottom first (docs/spec.md section 3.1)

    @classmethod
    def build(
        cls,
        points: Sequence[Sequence[float]],
        robot: RobotConfig,
        detach: Sequence[float | None] | None = None,
        workspace: Workspace | None = None,
        tick: float = TICK_S,
        ground_z: Sequence[float] | None = None,
    ) -> Instance:
        """`ground_z`: the ground-truth fruit heights the rows' bands come from (default: the
        points' own, as when they are the ground truth)."""
        pts = np.asarray(points, float).reshape(-1, 3)
        ws = workspace or workspace_from_points(pts.tolist(), robot.padding_m)
        times = np.array(
            [
                robot.detach_time_s if (detach is None or d is None) else float(d)
                for d in (detach if detach is not None else [None] * len(pts))
            ],
            float,
        )
        gz = [float(z) for z in (pts[:, 2] if ground_z is None else ground_z)]
        homes = tuple(home_positions(ws, robot, gz))
        return cls(pts, times, robot, ws, homes, tick, band_bounds(ws, robot, gz))

    @classmethod
    def from_scene(cls, scene: Scene, robot: RobotConfig, points: Sequence[Point] | None = None) -> Instance:
        """Ground truth by default; `points` (e.g. perceived centres) on the scene's workspace."""
        ws = scene.workspace(robot.padding_m)
        if points is None:
            return cls.build(scene.centers, robot, [f.detach_time_s for f in scene.fruits], ws)
        return cls.build(points, robot, None, ws, ground_z=[c[2] for c in scene.centers])

    @property
    def n(self) -> int:
        return len(self.points)

    @property
    def m(self) -> int:
        return self.robot.num_arms

    def xz(self, node: int, arm: int) -> tuple[float, float]:
        """(x, z) of fruit `node`, or of arm `arm`'s home when node < 0."""
        if node < 0:
            h = self.homes[arm]
            return h[0], h[2]
        p = self.points[node]
        return float(p[0]), float(p[2])

    def pick_s(self, f: int) -> float:
        """Extension, detach and retraction at fruit f."""
        return 2.0 * self.robot.reach_time(float(self.points[f, 1]) - self.workspace.y_retract) + float(self.detach[f])

    def step_ticks(self, prev: int, f: int, arm: int) -> int:
        """Ticks from the start of the lateral move towards f to the end of its retraction."""
        return int(self.home_ticks[arm, f]) if prev < 0 else int(self.fruit_ticks[prev, f])

    def _ticks_matrix(self, src_xz: np.ndarray) -> np.ndarray:
        pick = np.array([self.pick_s(f) for f in range(self.n)])
        out = np.empty((len(src_xz), self.n), np.int64)
        for r0 in range(0, len(src_xz), _rows_per_chunk(self.n)):
            src = src_xz[r0 : r0 + _rows_per_chunk(self.n)]
            dx = np.abs(src[:, None, 0] - self.points[None, :, 0])
            dz = np.abs(src[:, None, 1] - self.points[None, :, 2])
            lateral = np.maximum(_move_times(self.robot.x_axis, dx), _move_times(self.robot.z_axis, dz))
            out[r0 : r0 + len(src)] = np.maximum(0, np.ceil((lateral + pick[None, :]) / self.tick - 1e-9))
        return out

    @functools.cached_property
    def fruit_ticks(self) -> np.ndarray:
        """fruit_ticks[i, j]: ticks of the step from fruit i to fruit j."""
        return self._ticks_matrix(self.points[:, [0, 2]])

    @functools.cached_property
    def home_ticks(self) -> np.ndarray:
        """home_ticks[k, j]: ticks of the step from arm k's home to fruit j."""
        return self._ticks_matrix(np.array([[h[0], h[2]] for h in self.homes], float))

    def step_distance(self, prev: int, f: int, arm: int) -> float:
        return float(self.home_dist[arm, f]) if prev < 0 else float(self.fruit_dist[prev, f])

    def _dist_matrix(self, src_xz: np.ndarray) -> np.ndarray:
        reach = 2.0 * np.abs(self.points[:, 1] - self.workspace.y_retract)
        out = np.empty((len(src_xz), self.n), float)
        for r0 in range(0, len(src_xz), _rows_per_chunk(self.n)):
            src = src_xz[r0 : r0 + _rows_per_chunk(self.n)]
            dx = np.abs(src[:, None, 0] - self.points[None, :, 0])
            dz = np.abs(src[:, None, 1] - self.points[None, :, 2])
            out[r0 : r0 + len(src)] = dx + dz + reach[None, :]
        return out

    @functools.cached_property
    def fruit_dist(self) -> np.ndarray:
        """fruit_dist[i, j]: rectilinear distance of the step from fruit i to fruit j."""
        return self._dist_matrix(self.points[:, [0, 2]])

    @functools.cached_property
    def home_dist(self) -> np.ndarray:
        return self._dist_matrix(np.array([[h[0], h[2]] for h in self.homes], float))

    def arm_ticks(self, arm: int, seq: Sequence[int]) -> int:
        """Duration of an arm's sequence run without waits."""
        total, prev = 0, -1
        for f in seq:
            total += self.step_ticks(prev, f, arm)
            prev = f
        return total

    def arm_distance(self, arm: int, seq: Sequence[int]) -> float:
        total, prev = 0.0, -1
        for f in seq:
            total += self.step_distance(prev, f, arm)
            prev = f
        return total

    def to_plan(self, seqs: Sequences, starts_ticks: Sequence[Sequence[int]] | None, extra: dict[str, object]) -> Plan:
        """A plan in the docs/spec.md section 4 schema (with a schedule in seconds when starts are given)."""
        waypoints = tuple(tuple(tuple(float(c) for c in self.points[f]) for f in seq) for seq in seqs)
        schedule = None
        if starts_ticks is not None:
            schedule = tuple(tuple(round(s * self.tick, 6) for s in arm) for arm in starts_ticks)
        return Plan(
            self.m,
            waypoints,  # type: ignore[arg-type]
            schedule,
            picking_order={f"Arm_{k + 1}": [f"fruit_{f + 1}" for f in seq] for k, seq in enumerate(seqs)},
            workspace_metadata={"detected_width_m": round(self.workspace.width, 6), "num_arms": self.m},
            reasoning=str(extra.get("reasoning", "")),
            extra={k: v for k, v in extra.items() if k != "reasoning"},
        )
