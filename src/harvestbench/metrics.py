"""Metrics of docs/spec.md section 5: per-scene scores and dataset aggregates with bootstrap intervals."""

from __future__ import annotations

import functools
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from harvestbench.metric_table import Estimate
from harvestbench.plan import PARSE_STATUSES, ParseResult, ParseStatus, Plan, parse_reply
from harvestbench.robot import Point, RobotConfig
from harvestbench.scene import MIN_PROJECT_DEPTH_M, Scene
from harvestbench.scene_geometry import SceneGeometry, scene_geometry
from harvestbench.verify import (
    Conflict,
    OrderViolation,
    ReachViolation,
    check_timing,
    order_violation,
    reach_violations,
)

DEFAULT_DELTAS: tuple[float, ...] = (1.0, 0.5, 0.25)


@dataclass(frozen=True)
class SceneScore:
    """Every metric of one plan on one scene."""

    scene: str
    parse_status: ParseStatus
    n_gt: int
    n_pred: int
    n_detected: int
    n_harvested: Mapping[float, int]
    order_violation: bool
    kinematic_collision: bool
    trajectory_distance_m: float
    makespan_s: float
    lateral_errors_m: tuple[float, ...] = ()
    depth_errors_m: tuple[float, ...] = ()
    dropped_waypoints: int = 0
    dropped_arms: int = 0
    first_conflict: Conflict | None = None
    violation: OrderViolation | None = None
    extra: Mapping[str, Any] = field(default_factory=dict)
    rows: int = 1  # of the robot (docs/spec.md section 3.1)
    reach: tuple[ReachViolation, ...] = ()  # waypoints out of their arm's row band

    @property
    def reach_violation(self) -> bool:
        return bool(self.reach)

    @property
    def detection_ratio(self) -> float:
        return self.n_detected / self.n_gt

    @property
    def harvested_ratio(self) -> dict[float, float]:
        return {d: k / self.n_gt for d, k in self.n_harvested.items()}

    @property
    def lateral_error_m(self) -> float | None:
        return float(np.mean(self.lateral_errors_m)) if self.lateral_errors_m else None

    @property
    def depth_error_m(self) -> float | None:
        return float(np.mean(self.depth_errors_m)) if self.depth_errors_m else None

    def to_score_json(self) -> dict[str, Any]:
        """Exactly the keys of docs/spec.md section 6 (`reach_violation` only for a robot of
        several rows: with one row no waypoint can be out of reach, and the JSON is as before)."""
        out = {
            "scene": self.scene,
            "parse_status": self.parse_status,
            "n_gt": self.n_gt,
            "n_pred": self.n_pred,
            "detection_ratio": self.detection_ratio,
            "harvested_ratio": {_delta_key(d): r for d, r in self.harvested_ratio.items()},
            "order_violation": self.order_violation,
        }
        if self.rows > 1:
            out["reach_violation"] = self.reach_violation
        out.update(
            kinematic_collision=self.kinematic_collision,
            trajectory_distance_m=self.trajectory_distance_m,
            makespan_s=self.makespan_s,
        )
        return out

    def to_record(self) -> dict[str, Any]:
        """The docs/spec.md section 6 keys plus the extended metrics, for run records."""
        out = self.to_score_json()
        out.update(
            n_detected=self.n_detected,
            n_harvested={_delta_key(d): k for d, k in self.n_harvested.items()},
            lateral_error_m=self.lateral_error_m,
            depth_error_m=self.depth_error_m,
            dropped_waypoints=self.dropped_waypoints,
            dropped_arms=self.dropped_arms,
            first_conflict=None
            if self.first_conflict is None
            else {
                "time_s": self.first_conflict.time_s,
                "arms": [self.first_conflict.left, self.first_conflict.right],
                "gap_m": self.first_conflict.gap_m,
            },
        )
        return out


def _delta_key(d: float) -> str:
    return repr(float(d))


# ---------------------------------------------------------------- matching


@functools.cache
def _lsa() -> Callable[[np.ndarray], tuple[np.ndarray, np.ndarray]]:
    """scipy's linear_sum_assignment, imported once on first use (scipy.optimize loads lazily)."""
    from scipy.optimize import linear_sum_assignment

    return linear_sum_assignment  # type: ignore[no-any-return]


def max_matching(allowed: np.ndarray, cost: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Largest one-to-one matching over allowed pairs, ties broken by least total cost.

    Rows (waypoints) may far outnumber columns (fruit). Some optimal matching uses, for each
    column, only one of its m cheapest allowed rows (m = number of columns: the other columns
    take at most m - 1 of them, so a free one is always at hand to swap in at no higher cost),
    so only the union of those rows goes to the assignment."""
    if allowed.size == 0:
        return np.empty(0, int), np.empty(0, int)
    any_row = allowed.any(axis=1)
    rows_kept = np.flatnonzero(any_row)
    if len(rows_kept) == 0:
        return np.empty(0, int), np.empty(0, int)
    m = allowed.shape[1]
    if len(rows_kept) > m * m:
        c_all = np.where(allowed, cost, np.inf)
        nearest = np.argpartition(c_all, m - 1, axis=0)[:m]
        rows_kept = np.unique(nearest.ravel())
        rows_kept = rows_kept[allowed[rows_kept].any(axis=1)]
    if len(rows_kept) == len(allowed):  # every row kept: no gather (the same matrix goes to the assignment)
        sub_allowed, c = allowed, np.array(cost, float)
    else:
        sub_allowed = allowed[rows_kept]
        c = cost[rows_kept]  # the one float copy: filled in place (waypoints x fruit: 32 MB at 2,000)
    k = min(sub_allowed.shape)
    big = k * (float(c[sub_allowed].max()) + 1.0) + 1.0
    c[~sub_allowed] = big
    rows, cols = _lsa()(c)
    keep = sub_allowed[rows, cols]
    return rows_kept[rows[keep]], cols[keep]


def matching_size(allowed: np.ndarray, seed: tuple[np.ndarray, np.ndarray] | None = None) -> int:
    """Size of a largest one-to-one matching over the allowed pairs (rows x columns).

    The size of a maximum matching is unique. `seed` is a matching of a looser problem (the
    pairs of `max_matching` on a superset of `allowed`): those of its pairs still allowed are a
    matching here, and when they are as many as the rows or the columns that have any allowed
    pair, no matching is larger, so that is the size without an assignment. Otherwise (or with
    no seed) it is `len(max_matching(...)[0])`."""
    any_row, any_col = allowed.any(axis=1), allowed.any(axis=0)
    upper = min(int(np.count_nonzero(any_row)), int(np.count_nonzero(any_col)))
    if upper == 0:
        return 0
    if seed is not None and int(np.count_nonzero(allowed[seed[0], seed[1]])) == upper:
        return upper
    return len(max_matching(allowed, np.broadcast_to(0.0, allowed.shape))[0])


def _distances(waypoints: np.ndarray, centers: np.ndarray) -> np.ndarray:
    """Euclidean distances, waypoints x fruit (no n x m x 3 temporary)."""
    d2 = np.zeros((len(waypoints), len(centers)))
    diff = np.empty_like(d2)
    for k in range(3):
        np.subtract(waypoints[:, k, None], centers[None, :, k], out=diff)
        d2 += np.square(diff, out=diff)
    del diff
    out: np.ndarray = np.sqrt(d2, out=d2)
    return out


def _inside_boxes(p: np.ndarray, boxes: np.ndarray, scene: Scene) -> np.ndarray:
    """Waypoints (n x 3) x fruit: the waypoint projects inside the fruit's grown box."""
    cam = scene.camera
    projects = p[:, 1] > MIN_PROJECT_DEPTH_M
    y = np.where(projects, p[:, 1], 1.0)
    u = cam.fx * p[:, 0] / y + cam.cx
    v = -cam.fy * p[:, 2] / y + cam.cy
    out: np.ndarray = (
        projects[:, None]
        & (np.abs(u[:, None] - boxes[None, :, 0]) <= boxes[None, :, 2])
        & (np.abs(v[:, None] - boxes[None, :, 1]) <= boxes[None, :, 3])
    )
    return out


# ---------------------------------------------------------------- per scene


def trajectory_distance(plan: Plan, homes: Sequence[Point], y_retract: float) -> float:
    """Rectilinear distance from the homes, no return: |dx| + |dz| per move, 2|y - y_r| per pick."""
    total = 0.0
    for k, arm in enumerate(plan.waypoints):
        x, _, z = homes[k]
        for wx, wy, wz in arm:
            total += abs(wx - x) + abs(wz - z) + 2.0 * abs(wy - y_retract)
            x, z = wx, wz
    return total


def detach_times_for(plan: Plan, scene: Scene, robot: RobotConfig) -> list[list[float]]:
    """Per pick: the detach time of the ground-truth fruit nearest to the waypoint."""
    return _detach_times(plan, scene_geometry(scene, robot))


def _detach_times(plan: Plan, geo: SceneGeometry) -> list[list[float]]:
    if geo.uniform_detach_s is not None:
        return [[geo.uniform_detach_s] * len(arm) for arm in plan.waypoints]
    out: list[list[float]] = []
    for arm in plan.waypoints:
        if not arm:
            out.append([])
            continue
        d = _distances(np.asarray(arm, float), geo.centers)
        out.append([geo.detach_s[int(j)] for j in d.argmin(axis=1)])
    return out


def score_plan(
    scene: Scene,
    parsed: ParseResult | Plan,
    robot: RobotConfig,
    deltas: Sequence[float] = DEFAULT_DELTAS,
) -> SceneScore:
    """All docs/spec.md section 5 metrics of one plan on one scene."""
    if isinstance(parsed, Plan):
        parsed = ParseResult(parsed, "ok")
    plan = parsed.plan
    if plan.num_arms != robot.num_arms:
        raise ValueError(f"plan has {plan.num_arms} arms but the robot has {robot.num_arms}")
    geo = scene_geometry(scene, robot)
    pts = plan.all_waypoints
    n_harvested = {float(d): 0 for d in deltas}
    lateral: tuple[float, ...] = ()
    depth: tuple[float, ...] = ()
    n_detected = 0
    if pts:
        wp = np.asarray(pts, float)
        dist = _distances(wp, geo.centers)
        # The loosest delta's pairs give the errors; the others need only the matching's size.
        widest, *tighter = sorted(deltas, reverse=True)
        rows, cols = max_matching(dist <= widest, dist)
        n_harvested[float(widest)] = len(rows)
        if tighter:
            # `matching_size` with the loosest pairs as its seed, its bound from the nearest distances.
            near_row, near_col, seeded = dist.min(axis=1), dist.min(axis=0), dist[rows, cols]
            for d in tighter:
                upper = min(int(np.count_nonzero(near_row <= d)), int(np.count_nonzero(near_col <= d)))
                ok = int(np.count_nonzero(seeded <= d)) == upper
                n_harvested[float(d)] = upper if ok else matching_size(dist <= d)
        diff = wp[rows] - geo.centers[cols]
        lateral = tuple(np.hypot(diff[:, 0], diff[:, 2]).tolist())
        depth = tuple(np.abs(diff[:, 1]).tolist())
        # The loosest matching is a lower bound for the detection test's.
        n_detected = matching_size(_inside_boxes(wp, geo.boxes, scene), (rows, cols))

    ws = geo.workspace
    makespan, conflict = check_timing(plan, geo.homes, robot, ws.y_retract, _detach_times(plan, geo))
    violation = order_violation(plan, robot.cols)
    reach = tuple(reach_violations(plan, robot, geo.bands))
    return SceneScore(
        scene=scene.id,
        parse_status=parsed.status,
        n_gt=len(scene.fruits),
        n_pred=len(pts),
        n_detected=n_detected,
        n_harvested=n_harvested,
        order_violation=violation is not None,
        kinematic_collision=conflict is not None,
        trajectory_distance_m=trajectory_distance(plan, geo.homes, ws.y_retract),
        makespan_s=makespan,
        lateral_errors_m=lateral,
        depth_errors_m=depth,
        dropped_waypoints=parsed.dropped_waypoints,
        dropped_arms=parsed.dropped_arms,
        first_conflict=conflict,
        violation=violation,
        rows=robot.rows,
        reach=reach,
    )


def score_reply(scene: Scene, reply: str, robot: RobotConfig, deltas: Sequence[float] = DEFAULT_DELTAS) -> SceneScore:
    """Parse a raw model reply and score it (never raises on reply content)."""
    return score_plan(scene, parse_reply(reply, robot.num_arms), robot, deltas)


# ---------------------------------------------------------------- aggregates


@dataclass(frozen=True)
class Aggregate:
    """Dataset-level metrics of one set of scene scores."""

    n_scenes: int
    n_fruit: int
    detection: Estimate
    detection_macro: float
    harvested: Mapping[float, Estimate]
    harvested_macro: Mapping[float, float]
    order_violation: Estimate
    kinematic_collision: Estimate
    trajectory_distance_m: Estimate
    makespan_s: Estimate
    parse_failure: Estimate
    lateral_error_m: float | None
    depth_error_m: float | None
    parse_status_counts: Mapping[str, int] = field(default_factory=dict)

    def to_json(self) -> dict[str, Any]:
        return {
            "n_scenes": self.n_scenes,
            "n_fruit": self.n_fruit,
            "detection_ratio": self.detection.to_json(),
            "detection_ratio_macro": self.detection_macro,
            "harvested_ratio": {_delta_key(d): e.to_json() for d, e in self.harvested.items()},
            "harvested_ratio_macro": {_delta_key(d): v for d, v in self.harvested_macro.items()},
            "order_violation_ratio": self.order_violation.to_json(),
            "kinematic_collision_ratio": self.kinematic_collision.to_json(),
            "trajectory_distance_m": self.trajectory_distance_m.to_json(),
            "makespan_s": self.makespan_s.to_json(),
            "parse_failure_ratio": self.parse_failure.to_json(),
            "lateral_error_m": self.lateral_error_m,
            "depth_error_m": self.depth_error_m,
            "parse_status_counts": dict(self.parse_status_counts),
        }


def aggregate(scores: Sequence[SceneScore], n_boot: int = 1000, seed: int = 0) -> Aggregate:
    """Pooled ratios over fruit (macro means beside them), shares and means over scenes, 95 % CIs:
    the metric table's aggregation (`metric_table`) over these scene scores, as the report does it
    over records."""
    from harvestbench.metric_table import boot_index, estimate, harvested_spec, metric

    if not scores:
        raise ValueError("cannot aggregate zero scene scores")
    deltas = list(scores[0].n_harvested)
    ms = [sc.to_record() for sc in scores]
    idx = boot_index(len(ms), n_boot, seed)
    n_gt = np.array([sc.n_gt for sc in scores], float)

    def est(name: str) -> Estimate:
        return estimate(metric(name), ms, idx)

    detected = np.array([sc.n_detected for sc in scores], float)
    lat = [e for sc in scores for e in sc.lateral_errors_m]
    dep = [e for sc in scores for e in sc.depth_errors_m]
    return Aggregate(
        n_scenes=len(scores),
        n_fruit=int(n_gt.sum()),
        detection=est("detection"),
        detection_macro=float(np.mean(detected / n_gt)),
        harvested={d: estimate(harvested_spec(d), ms, idx) for d in deltas},
        harvested_macro={d: float(np.mean(np.array([sc.n_harvested[d] for sc in scores]) / n_gt)) for d in deltas},
        order_violation=est("order_violation"),
        kinematic_collision=est("kinematic_collision"),
        trajectory_distance_m=est("trajectory_distance_m"),
        makespan_s=est("makespan_s"),
        parse_failure=est("parse_failure"),
        lateral_error_m=float(np.mean(lat)) if lat else None,
        depth_error_m=float(np.mean(dep)) if dep else None,
        # Every status its own count ("truncated" is neither a repair nor a failure).
        parse_status_counts={st: sum(sc.parse_status == st for sc in scores) for st in PARSE_STATUSES},
    )
