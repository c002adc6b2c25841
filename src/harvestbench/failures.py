"""Why a plan fails: every ground-truth fruit and every waypoint of a scored plan in one category.

Fruit: `harvested` (matched one-to-one within 0.25 m, as harvested@0.25), `depth error` (not
harvested, but a waypoint projects inside its detection box: the right pixel at the wrong depth),
`lateral error` (a waypoint projects near it, within three times the box's half-sizes, but not
inside), `missed` (no waypoint near it in the image).

Waypoints: `harvested`, `depth error` and `lateral error` (the waypoint linked to such a fruit,
one-to-one), then for the rest in this order: `wrong arm` (it takes part in an order violation:
an arm left of another reaching right of it), `unreachable` (outside the scene's workspace box),
`duplicate` (near a fruit that another waypoint already took), `hallucinated` (nothing near it in
the image). The fruit categories of a scene add up to its fruit, the waypoint ones to its waypoints.

Arm arrays (docs/spec.md section 3.1): a waypoint outside the Z band of its arm's row is `out of
reach`, whatever else it is (its fruit, if it matched one, stays harvested, as harvested@0.25 counts
it); `wrong arm` is the order violation within a row. With one row no waypoint is out of reach.
"""

from __future__ import annotations

from collections import Counter
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from harvestbench.metrics import max_matching
from harvestbench.plan import Plan
from harvestbench.robot import Band, RobotConfig, band_of
from harvestbench.scene import MIN_PROJECT_DEPTH_M, Scene
from harvestbench.scene_geometry import scene_geometry

FRUIT_CATEGORIES = ("harvested", "depth error", "lateral error", "missed")
WAYPOINT_CATEGORIES = (
    "harvested", "depth error", "lateral error", "wrong arm", "out of reach", "unreachable", "duplicate",
    "hallucinated",
)  # fmt: skip
OUT_OF_REACH = "out of reach"  # shown in tables only where some waypoint is (never with one row)
HARVEST_DELTA_M = 0.25
NEAR_FACTOR = 3.0  # "near in the image": within this many grown half-sizes of the box centre


@dataclass(frozen=True)
class Breakdown:
    fruit: tuple[str, ...]  # one category per ground-truth fruit, in scene order
    waypoints: tuple[tuple[int, str], ...]  # (arm index, category) per waypoint, in plan order

    def fruit_counts(self) -> Counter[str]:
        return Counter(self.fruit)

    def waypoint_counts(self) -> Counter[str]:
        return Counter(c for _, c in self.waypoints)


def _image_tests(points: np.ndarray, scene: Scene, boxes: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(inside the grown box, near the box) for every waypoint x fruit pair (`boxes`: `grown_boxes`)."""
    cam = scene.camera
    projects = points[:, 1] > MIN_PROJECT_DEPTH_M
    y = np.where(projects, points[:, 1], 1.0)
    u = cam.fx * points[:, 0] / y + cam.cx
    v = -cam.fy * points[:, 2] / y + cam.cy
    du = np.abs(u[:, None] - boxes[None, :, 0])
    dv = np.abs(v[:, None] - boxes[None, :, 1])
    inside = projects[:, None] & (du <= boxes[None, :, 2]) & (dv <= boxes[None, :, 3])
    near = projects[:, None] & (du <= NEAR_FACTOR * boxes[None, :, 2]) & (dv <= NEAR_FACTOR * boxes[None, :, 3])
    return inside, near


def _wrong_arm(arms: Sequence[int], xs: np.ndarray, cols: int) -> np.ndarray:
    a = np.asarray(arms)
    same_row = (a[:, None] // cols) == (a[None, :] // cols)
    left_of = same_row & (a[:, None] < a[None, :])  # p's arm is left of q's on the same rail
    crosses = (left_of & (xs[:, None] > xs[None, :])) | (left_of.T & (xs[:, None] < xs[None, :]))
    return np.asarray(crosses.any(axis=1), bool)


def breakdown(scene: Scene, plan: Plan, robot: RobotConfig) -> Breakdown:
    """The categories of every fruit and waypoint of `plan` on `scene`."""
    arms = [i for i, arm in enumerate(plan.waypoints) for _ in arm]
    pts = np.array([p for arm in plan.waypoints for p in arm], float).reshape(-1, 3)
    geo = scene_geometry(scene, robot)
    centers = geo.centers
    n_p, n_g = len(pts), len(centers)
    fruit = ["missed"] * n_g
    wp = [""] * n_p
    if n_p:
        dist = np.linalg.norm(pts[:, None, :] - centers[None, :, :], axis=2)
        inside, near = _image_tests(pts, scene, geo.boxes)
        rows, cols = max_matching(dist <= HARVEST_DELTA_M, dist)
        free_p, free_g = np.ones(n_p, bool), np.ones(n_g, bool)
        for p, g in zip(rows.tolist(), cols.tolist(), strict=True):
            fruit[g], wp[p] = "harvested", "harvested"
        free_p[rows], free_g[cols] = False, False
        for test, name in ((inside, "depth error"), (near, "lateral error")):
            allowed = test & free_p[:, None] & free_g[None, :]
            if not allowed.any():
                continue
            rows, cols = max_matching(allowed, dist)
            for p, g in zip(rows.tolist(), cols.tolist(), strict=True):
                fruit[g], wp[p] = name, name
            free_p[rows], free_g[cols] = False, False
        ws = geo.workspace
        wrong = _wrong_arm(arms, pts[:, 0], robot.cols)
        out_of_reach = _out_of_reach(arms, pts[:, 2], geo.bands, robot)
        outside = (
            (pts[:, 0] < ws.x_min) | (pts[:, 0] > ws.x_max) | (pts[:, 1] < ws.y_min) | (pts[:, 1] > ws.y_max)
            | (pts[:, 2] < ws.z_min) | (pts[:, 2] > ws.z_max)
        )  # fmt: skip
        taken_near = (near | (dist <= HARVEST_DELTA_M)).any(axis=1)
        for p in range(n_p):
            if out_of_reach[p]:
                wp[p] = OUT_OF_REACH
            elif wp[p]:
                continue
            elif wrong[p]:
                wp[p] = "wrong arm"
            elif outside[p]:
                wp[p] = "unreachable"
            elif taken_near[p]:
                wp[p] = "duplicate"
            else:
                wp[p] = "hallucinated"
    return Breakdown(tuple(fruit), tuple(zip(arms, wp, strict=True)))


def _out_of_reach(arms: Sequence[int], zs: np.ndarray, bands: Sequence[Band], robot: RobotConfig) -> np.ndarray:
    """Per waypoint: its height is outside the band of its arm's row (never with one row)."""
    if robot.rows == 1:
        return np.zeros(len(zs), bool)
    return np.array([band_of(float(z), bands) != robot.row_of(a) for a, z in zip(arms, zs, strict=True)], bool)
