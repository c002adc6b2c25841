"""What scoring needs of a scene and a robot that no plan changes, computed once per (scene, robot).

A run scores each scene once per model, prompt variant and repeat, and the report's failure
breakdown scores it again; the workspace, the arms' homes, the fruit centres, the grown detection
boxes, the rows' bands and the detach times are the same every time. `scene_geometry` keeps them for the last
`CACHED_SCENES` (scene, robot) pairs it was asked for. Scenes and robots are immutable (frozen),
and an entry holds its scene, so a hit is the very object it was made from.
"""

from __future__ import annotations

import threading
from collections import OrderedDict
from dataclasses import dataclass

import numpy as np

from harvestbench.robot import Band, Point, RobotConfig, Workspace, band_bounds, home_positions
from harvestbench.scene import Fruit, Scene

CACHED_SCENES = 64


@dataclass(frozen=True)
class SceneGeometry:
    """The plan-independent parts of scoring one scene with one robot (arrays are read-only)."""

    workspace: Workspace
    homes: tuple[Point, ...]
    bands: tuple[Band, ...]  # each row's Z band (docs/spec.md section 3.1), bottom first
    centers: np.ndarray  # fruit x 3
    boxes: np.ndarray  # fruit x 4: `grown_bbox` of every fruit, NaN where a fruit has none
    detach_s: tuple[float, ...]  # per fruit: its own detach time, else the robot's
    uniform_detach_s: float | None  # the one detach time when every fruit has it, else None


def grown_bbox(fruit: Fruit, scene: Scene) -> tuple[float, float, float, float] | None:
    """Centre and grown half-sizes (bu, bv, gw, gh) of a fruit's bbox for the detection test."""
    box = fruit.bbox
    if box is None:
        box = _projected_sphere_box(fruit, scene)
        if box is None:
            return None
    bu, bv = (box[0] + box[2]) / 2.0, (box[1] + box[3]) / 2.0
    hw, hh = (box[2] - box[0]) / 2.0, (box[3] - box[1]) / 2.0
    return bu, bv, max(1.5 * hw, hw + 12.0), max(1.5 * hh, hh + 12.0)


def _projected_sphere_box(fruit: Fruit, scene: Scene) -> tuple[float, float, float, float] | None:
    uv = scene.camera.project(fruit.center)
    if uv is None:
        return None
    r = fruit.diameter_m / 2.0
    y = fruit.center[1]
    ru, rv = scene.camera.fx * r / y, scene.camera.fy * r / y
    return (uv[0] - ru, uv[1] - rv, uv[0] + ru, uv[1] + rv)


def grown_boxes(scene: Scene) -> np.ndarray:
    """`grown_bbox` of every fruit as a fruit x 4 array (NaN where a fruit has none)."""
    return np.array([grown_bbox(f, scene) or (np.nan,) * 4 for f in scene.fruits], float).reshape(-1, 4)


def _make(scene: Scene, robot: RobotConfig) -> SceneGeometry:
    ws = scene.workspace(robot.padding_m)
    centers = np.asarray(scene.centers, float).reshape(-1, 3)
    boxes = grown_boxes(scene)
    centers.setflags(write=False)
    boxes.setflags(write=False)
    detach = tuple(robot.detach_time_s if f.detach_time_s is None else f.detach_time_s for f in scene.fruits)
    uniform = detach[0] if all(t == detach[0] for t in detach) else None
    fruit_z = [c[2] for c in scene.centers]
    homes, bands = home_positions(ws, robot, fruit_z), band_bounds(ws, robot, fruit_z)
    return SceneGeometry(ws, tuple(homes), bands, centers, boxes, detach, uniform)


_LOCK = threading.Lock()
_CACHE: OrderedDict[tuple[int, RobotConfig], tuple[Scene, SceneGeometry]] = OrderedDict()


def scene_geometry(scene: Scene, robot: RobotConfig) -> SceneGeometry:
    """The scene's `SceneGeometry` for `robot`, from a bounded LRU of recent (scene, robot) pairs."""
    key = (id(scene), robot)
    with _LOCK:
        hit = _CACHE.get(key)
        if hit is not None and hit[0] is scene:
            _CACHE.move_to_end(key)
            return hit[1]
    geo = _make(scene, robot)
    with _LOCK:
        _CACHE[key] = (scene, geo)
        _CACHE.move_to_end(key)
        while len(_CACHE) > CACHED_SCENES:
            _CACHE.popitem(last=False)
    return geo
