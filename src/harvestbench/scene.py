"""Scenes (SPEC 2): types, loading, saving and validation of the scene folder."""

from __future__ import annotations

import json
import math
from pathlib import Path
from typing import Any, Literal

import numpy as np
from pydantic import BaseModel, ConfigDict, Field, ValidationError, field_validator

from harvestbench.robot import Point, Workspace, workspace_from_points

SCENE_SCHEMA = "harvestbench.scene/1"
SCENE_FILE = "scene.json"
MIN_PROJECT_DEPTH_M = 0.05


class SceneError(ValueError):
    """A scene folder that cannot be used; the message names the file and the field."""


class _Strict(BaseModel):
    model_config = ConfigDict(extra="forbid", allow_inf_nan=False, frozen=True)


class Camera(_Strict):
    """Pinhole intrinsics of the RGB image (depth is registered to it)."""

    fx: float = Field(gt=0)
    fy: float = Field(gt=0)
    cx: float
    cy: float
    width: int = Field(gt=0)
    height: int = Field(gt=0)

    def project(self, point: Point) -> tuple[float, float] | None:
        """Pixel (u, v) of a benchmark-frame point, or None when Y <= 0.05 m (SPEC 1)."""
        x, y, z = point
        if not y > MIN_PROJECT_DEPTH_M:
            return None
        return (self.fx * x / y + self.cx, -self.fy * z / y + self.cy)

    def back_project(self, u: float, v: float, depth_m: float) -> Point:
        """Benchmark-frame point of pixel (u, v) seen at depth `depth_m` (SPEC 1)."""
        x_c = (u - self.cx) * depth_m / self.fx
        y_c = (v - self.cy) * depth_m / self.fy
        return (x_c, depth_m, -y_c)


class Fruit(_Strict):
    """One labelled object: centre in the benchmark frame, visible bbox in pixels."""

    id: str
    center: tuple[float, float, float]
    diameter_m: float = Field(default=0.08, gt=0)
    bbox: tuple[float, float, float, float] | None = None
    visibility: float | None = Field(default=None, ge=0, le=1)
    detach_time_s: float | None = Field(default=None, ge=0)

    @field_validator("bbox")
    @classmethod
    def _ordered_bbox(cls, v: tuple[float, float, float, float] | None) -> tuple[float, float, float, float] | None:
        if v is not None and (v[2] < v[0] or v[3] < v[1]):
            raise ValueError("bbox must be [xmin, ymin, xmax, ymax] with xmax >= xmin, ymax >= ymin")
        return v


class Scene(_Strict):
    """Metadata and ground truth of one scene; `root` is the folder it was loaded from."""

    schema_: Literal["harvestbench.scene/1"] = Field(alias="schema", default="harvestbench.scene/1")
    id: str
    crop: str
    image: str = "rgb.png"
    depth: str | None = "depth.png"
    masks: str | None = None
    camera: Camera
    fruits: tuple[Fruit, ...] = Field(min_length=1)
    distractors: tuple[Fruit, ...] = ()
    source: dict[str, Any] = Field(default_factory=dict)
    root: Path | None = Field(default=None, exclude=True)

    @property
    def centers(self) -> list[Point]:
        return [f.center for f in self.fruits]

    def workspace(self, padding_m: float = 0.10) -> Workspace:
        """The scene's workspace from its ground truth (SPEC 3)."""
        return workspace_from_points(self.centers, padding_m)

    def path(self, name: str) -> Path:
        if self.root is None:
            raise SceneError(f"scene {self.id!r} was not loaded from a folder")
        return self.root / name

    def rgb(self) -> np.ndarray:
        """The colour image, H x W x 3 uint8, RGB order."""
        return read_rgb(self.path(self.image))

    def depth_m(self) -> np.ndarray | None:
        """Depth in metres, float32, NaN where there is no reading."""
        if self.depth is None:
            return None
        return read_depth(self.path(self.depth))

    def instance_masks(self) -> np.ndarray | None:
        """uint16 instance ids (0 = background, k = fruits[k-1]), when the scene has them."""
        if self.masks is None:
            return None
        return read_masks(self.path(self.masks))

    def to_json(self) -> dict[str, Any]:
        return self.model_dump(mode="json", by_alias=True, exclude={"root"}, exclude_none=True)


# ---------------------------------------------------------------- image I/O


def read_rgb(path: Path) -> np.ndarray:
    import cv2

    data = _read_bytes(path)
    img = cv2.imdecode(np.frombuffer(data, np.uint8), cv2.IMREAD_COLOR)
    if img is None:
        raise SceneError(f"{path}: not a readable image")
    out: np.ndarray = np.ascontiguousarray(img[:, :, ::-1])
    return out


def read_depth(path: Path) -> np.ndarray:
    """Depth file (uint16 mm PNG or float32 metres .npy) as float32 metres with NaN holes."""
    if path.suffix == ".npy":
        try:
            arr = np.load(path, allow_pickle=False)
        except (OSError, ValueError) as exc:
            raise SceneError(f"{path}: not a readable .npy depth file ({exc})") from exc
        if arr.ndim != 2:
            raise SceneError(f"{path}: depth must be a 2-D array, got shape {arr.shape}")
        d: np.ndarray = np.asarray(arr, dtype=np.float32).copy()
        d[~np.isfinite(d) | (d <= 0)] = np.nan
        return d
    import cv2

    raw = cv2.imdecode(np.frombuffer(_read_bytes(path), np.uint8), cv2.IMREAD_UNCHANGED)
    if raw is None:
        raise SceneError(f"{path}: not a readable depth image")
    if raw.ndim != 2 or raw.dtype != np.uint16:
        raise SceneError(f"{path}: depth image must be single-channel uint16 millimetres")
    d = raw.astype(np.float32) / 1000.0
    d[raw == 0] = np.nan
    return d


def read_masks(path: Path) -> np.ndarray:
    import cv2

    raw = cv2.imdecode(np.frombuffer(_read_bytes(path), np.uint8), cv2.IMREAD_UNCHANGED)
    if raw is None or raw.ndim != 2:
        raise SceneError(f"{path}: masks must be a readable single-channel image")
    return raw.astype(np.uint16)


def _read_bytes(path: Path) -> bytes:
    try:
        return path.read_bytes()
    except FileNotFoundError as exc:
        raise SceneError(f"{path}: file not found") from exc
    except OSError as exc:
        raise SceneError(f"{path}: cannot read ({exc.strerror})") from exc


def _image_size(path: Path) -> tuple[int, int]:
    """(width, height) from the file header, without decoding the pixels."""
    if not path.is_file():
        raise SceneError(f"{path}: file not found")
    if path.suffix == ".npy":
        try:
            arr = np.load(path, mmap_mode="r", allow_pickle=False)
        except (OSError, ValueError) as exc:
            raise SceneError(f"{path}: not a readable .npy file ({exc})") from exc
        if arr.ndim != 2:
            raise SceneError(f"{path}: depth must be a 2-D array, got shape {arr.shape}")
        return int(arr.shape[1]), int(arr.shape[0])
    from PIL import Image, UnidentifiedImageError

    try:
        with Image.open(path) as im:
            return im.size
    except (UnidentifiedImageError, OSError, ValueError) as exc:
        raise SceneError(f"{path}: not a readable image ({exc})") from exc


# ---------------------------------------------------------------- load / save


def _format_validation(path: Path, exc: ValidationError) -> str:
    lines = []
    for err in exc.errors():
        loc = ""
        for part in err["loc"]:
            loc += f"[{part}]" if isinstance(part, int) else (f".{part}" if loc else str(part))
        value = err.get("input")
        shown = "" if isinstance(value, dict | list) else f" (got {value!r})"
        lines.append(f"{path}: {loc or '<root>'}: {err['msg']}{shown}")
    return "\n".join(lines)


def load_scene(folder: str | Path, check_files: bool = True) -> Scene:
    """Load and validate a scene folder; raises SceneError naming the file and field."""
    root = Path(folder)
    if root.is_file():
        root = root.parent
    meta_path = root / SCENE_FILE
    if not meta_path.is_file():
        raise SceneError(f"{meta_path}: file not found (is {root} a scene folder?)")
    try:
        data = json.loads(meta_path.read_text(encoding="utf-8"))
    except UnicodeDecodeError as exc:
        raise SceneError(f"{meta_path}: not UTF-8 text") from exc
    except json.JSONDecodeError as exc:
        raise SceneError(f"{meta_path}: invalid JSON at line {exc.lineno}: {exc.msg}") from exc
    if not isinstance(data, dict):
        raise SceneError(f"{meta_path}: <root>: must be a JSON object")
    schema = data.get("schema")
    if schema != SCENE_SCHEMA:
        raise SceneError(f"{meta_path}: schema: unknown schema {schema!r} (expected {SCENE_SCHEMA!r})")
    try:
        scene = Scene.model_validate({**data, "root": root})
    except ValidationError as exc:
        raise SceneError(_format_validation(meta_path, exc)) from None
    _check_consistency(scene, meta_path)
    if check_files:
        _check_files(scene, meta_path)
    return scene


def _check_consistency(scene: Scene, meta_path: Path) -> None:
    cam = scene.camera
    if not (0 <= cam.cx <= cam.width and 0 <= cam.cy <= cam.height):
        raise SceneError(
            f"{meta_path}: camera.cx/cy: principal point ({cam.cx}, {cam.cy}) lies outside the "
            f"{cam.width}x{cam.height} image"
        )
    seen: set[str] = set()
    for i, f in enumerate(scene.fruits):
        if f.id in seen:
            raise SceneError(f"{meta_path}: fruits[{i}].id: duplicate id {f.id!r}")
        seen.add(f.id)


def _check_files(scene: Scene, meta_path: Path) -> None:
    cam = scene.camera
    root = meta_path.parent
    for field, name in (("image", scene.image), ("depth", scene.depth), ("masks", scene.masks)):
        if name is None:
            continue
        path = root / name
        if not path.is_file():
            raise SceneError(f"{meta_path}: {field}: file {name!r} not found in {root}")
        w, h = _image_size(path)
        if (w, h) != (cam.width, cam.height):
            raise SceneError(
                f"{path}: size {w}x{h} does not match camera.width x camera.height "
                f"{cam.width}x{cam.height} in {meta_path.name}"
            )


def save_scene(
    scene: Scene,
    folder: str | Path,
    rgb: np.ndarray,
    depth_m: np.ndarray | None = None,
    masks: np.ndarray | None = None,
) -> Path:
    """Write a scene folder (scene.json, rgb.png, depth.png in mm, masks.png) and return it."""
    import cv2

    root = Path(folder)
    root.mkdir(parents=True, exist_ok=True)
    h, w = rgb.shape[:2]
    if (w, h) != (scene.camera.width, scene.camera.height):
        raise SceneError(f"rgb image is {w}x{h} but the camera says {scene.camera.width}x{scene.camera.height}")
    updates: dict[str, Any] = {"image": "rgb.png"}
    # Fast lossless PNG settings (measured in benchmarks/bench_synth.py): "up" filter, RLE deflate.
    png = [
        *(cv2.IMWRITE_PNG_COMPRESSION, 1, cv2.IMWRITE_PNG_FILTER, cv2.IMWRITE_PNG_FILTER_UP),
        *(cv2.IMWRITE_PNG_STRATEGY, cv2.IMWRITE_PNG_STRATEGY_RLE),
    ]
    if not cv2.imwrite(str(root / "rgb.png"), np.ascontiguousarray(rgb[:, :, ::-1]), png):
        raise SceneError(f"{root / 'rgb.png'}: could not write")
    if depth_m is not None:
        mm = np.nan_to_num(depth_m * 1000.0, nan=0.0, posinf=0.0, neginf=0.0)
        cv2.imwrite(str(root / "depth.png"), np.clip(np.rint(mm), 0, 65535).astype(np.uint16), png)
        updates["depth"] = "depth.png"
    else:
        updates["depth"] = None
    if masks is not None:
        cv2.imwrite(str(root / "masks.png"), masks.astype(np.uint16), png)
        updates["masks"] = "masks.png"
    out = scene.model_copy(update={**updates, "root": root})
    (root / SCENE_FILE).write_text(json.dumps(out.to_json(), indent=1) + "\n", encoding="utf-8")
    return root


def is_finite_point(p: Any) -> bool:
    return (
        isinstance(p, list | tuple)
        and len(p) == 3
        and all(isinstance(c, int | float) and not isinstance(c, bool) and math.isfinite(c) for c in p)
    )
