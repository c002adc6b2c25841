"""Scenes (docs/spec.md section 2): types, loading, saving and validation of the scene folder."""

from __future__ import annotations

import json
import math
from pathlib import Path, PurePosixPath
from typing import Annotated, Any, Literal

import numpy as np
from pydantic import BaseModel, ConfigDict, Field, Strict, ValidationError, field_validator

from harvestbench.robot import PADDING_M, Point, Workspace, workspace_from_points
from harvestbench.scene_files import (
    MAX_SCENE_RANGE_M,
    SceneError,
    check_file,
    max_fruit,
    pixel_problem,
    read_depth,
    read_masks,
    read_rgb,
)

SCENE_SCHEMA = "harvestbench.scene/1"
SCENE_FILE = "scene.json"
MIN_PROJECT_DEPTH_M = 0.05
DEPTH_PRIOR_M = (2.5, 3.5)  # the paper's camera-to-fruit depth range, where a dataset states none
MAX_FRUIT_DIAMETER_M = 1.0
MAX_DETACH_TIME_S = 600.0
MAX_FOCAL_PX = 1e6
MAX_IMAGE_SIDE_PX = 32768
BBOX_TOLERANCE_PX = 1.0
IMAGE_SUFFIXES = (".png", ".jpg", ".jpeg")
DEPTH_SUFFIXES = (".png", ".npy")
MASK_SUFFIXES = (".png",)

# Numbers in scene.json are JSON numbers: strings and booleans are refused, not coerced.
SFloat = Annotated[float, Strict()]
SInt = Annotated[int, Strict()]


class _Strict(BaseModel):
    model_config = ConfigDict(extra="forbid", allow_inf_nan=False, frozen=True)


class Camera(_Strict):
    """Pinhole intrinsics of the RGB image (depth is registered to it)."""

    fx: SFloat = Field(gt=0, le=MAX_FOCAL_PX)
    fy: SFloat = Field(gt=0, le=MAX_FOCAL_PX)
    cx: SFloat
    cy: SFloat
    width: SInt = Field(gt=0, le=MAX_IMAGE_SIDE_PX)
    height: SInt = Field(gt=0, le=MAX_IMAGE_SIDE_PX)

    def project(self, point: Point) -> tuple[float, float] | None:
        """Pixel (u, v) of a benchmark-frame point, or None when Y <= 0.05 m (docs/spec.md section 1)."""
        x, y, z = point
        if not y > MIN_PROJECT_DEPTH_M:
            return None
        return (self.fx * x / y + self.cx, -self.fy * z / y + self.cy)

    def back_project(self, u: float, v: float, depth_m: float) -> Point:
        """Benchmark-frame point of pixel (u, v) seen at depth `depth_m` (docs/spec.md section 1)."""
        x_c = (u - self.cx) * depth_m / self.fx
        y_c = (v - self.cy) * depth_m / self.fy
        return (x_c, depth_m, -y_c)


class Fruit(_Strict):
    """One labelled object: centre in the benchmark frame, visible bbox in pixels."""

    id: str
    center: tuple[SFloat, SFloat, SFloat]
    diameter_m: SFloat = Field(default=0.08, gt=0, le=MAX_FRUIT_DIAMETER_M)
    bbox: tuple[SFloat, SFloat, SFloat, SFloat] | None = None
    visibility: SFloat | None = Field(default=None, ge=0, le=1)
    detach_time_s: SFloat | None = Field(default=None, ge=0, le=MAX_DETACH_TIME_S)

    @field_validator("center")
    @classmethod
    def _plausible_center(cls, v: tuple[float, float, float]) -> tuple[float, float, float]:
        x, y, z = v
        if not y > MIN_PROJECT_DEPTH_M:
            raise ValueError(
                f"centre must be in front of the camera: depth Y = {y!r} m is not above {MIN_PROJECT_DEPTH_M} m"
            )
        if max(abs(x), abs(y), abs(z)) > MAX_SCENE_RANGE_M:
            raise ValueError(f"centre {list(v)!r} lies more than {MAX_SCENE_RANGE_M:g} m from the camera on an axis")
        return v

    @field_validator("bbox")
    @classmethod
    def _ordered_bbox(cls, v: tuple[float, float, float, float] | None) -> tuple[float, float, float, float] | None:
        if v is not None and (v[2] < v[0] or v[3] < v[1]):
            raise ValueError("bbox must be [xmin, ymin, xmax, ymax] with xmax >= xmin, ymax >= ymin")
        return v


def metres_range(value: object, upper: float = math.inf) -> tuple[float, float] | None:
    """A range prior `[near, far]` (0 < near < far <= upper, finite numbers) as floats, else None:
    the one parser of a scene's `depth_prior_m` and `diameter_prior_m`."""
    if (
        isinstance(value, list | tuple)
        and len(value) == 2
        and all(isinstance(v, int | float) and not isinstance(v, bool) and math.isfinite(v) for v in value)
        and 0 < value[0] < value[1] <= upper
    ):
        return float(value[0]), float(value[1])
    return None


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

    def depth_prior(self) -> tuple[float, float]:
        """The dataset's depth prior (`source.depth_prior_m`), else the paper's `DEPTH_PRIOR_M`."""
        return metres_range(self.source.get("depth_prior_m"), MAX_SCENE_RANGE_M) or DEPTH_PRIOR_M

    def workspace(self, padding_m: float = PADDING_M) -> Workspace:
        """The scene's workspace from its ground truth (docs/spec.md section 3)."""
        return workspace_from_points(self.centers, padding_m)

    def path(self, name: str) -> Path:
        if self.root is None:
            raise SceneError(f"scene {self.id!r} was not loaded from a folder")
        return self.root / name

    def rgb(self) -> np.ndarray:
        """The colour image, H x W x 3 uint8, RGB order (SceneError if it cannot be decoded)."""
        return read_rgb(self.path(self.image), "image", self.camera)

    def depth_m(self) -> np.ndarray | None:
        """Depth in metres, float32, NaN where there is no reading (SceneError if unusable)."""
        if self.depth is None:
            return None
        return read_depth(self.path(self.depth), "depth", self.camera)

    def instance_masks(self) -> np.ndarray | None:
        """uint16 instance ids (0 = background, k = fruits[k-1]), when the scene has them."""
        if self.masks is None:
            return None
        return read_masks(self.path(self.masks), "masks", self.camera)

    def check_images(self) -> None:
        """Check and decode every file of the scene (SceneError naming the file and field).

        `load_scene` reads only the headers (cheap enough for runs of thousands of scenes);
        the commands call this before they print or send anything (15-70 ms for a 640x480
        scene); a run decodes lazily, inside each sample's own error handling."""
        self.rgb()
        self.depth_m()
        self.instance_masks()

    def to_json(self) -> dict[str, Any]:
        return self.model_dump(mode="json", by_alias=True, exclude={"root"}, exclude_none=True)


# ---------------------------------------------------------------- load / save


def _format_validation(path: Path, exc: ValidationError) -> list[str]:
    lines = []
    for err in exc.errors():
        loc = ""
        for part in err["loc"]:
            loc += f"[{part}]" if isinstance(part, int) else (f".{part}" if loc else str(part))
        value = err.get("input")
        shown = ""
        if not isinstance(value, dict | list):
            r = repr(value)
            shown = f" (got {r[:60] + '...' if len(r) > 60 else r})"
        lines.append(f"{path}: {loc or '<root>'}: {err['msg']}{shown}")
    return lines


def _json_int(digits: str) -> int | float:
    # Python refuses integers of more than 4300 digits; a long one is a (likely infinite) float,
    # which validation then names as out of range.
    return int(digits) if len(digits) <= 30 else float(digits)


def load_scene(folder: str | Path, check_files: bool = True) -> Scene:
    """Load and validate a scene folder; raises SceneError naming the file and field.

    Every problem found gets its own line of the message (and `SceneError.problems`). Paths in
    scene.json must stay inside the folder (always checked). With `check_files` (the default)
    every file's header is read: present, the type its field needs, the camera's size
    (`check_file(full=False)`, well under a millisecond a file). The budgets hold always: at
    most `max_fruit()` fruits (and distractors), a camera and files of at most
    `max_megapixels()` each (docs/spec.md section 2), so no command decodes or plans past
    them. Each file's full structure is checked and its pixels decoded on use (`rgb()`,
    `depth_m()`, `instance_masks()`), which fail as SceneError too; `Scene.check_images` does all of that at once."""
    root = Path(folder)
    if root.is_file():
        root = root.parent
    meta_path = root / SCENE_FILE
    if not meta_path.is_file():
        raise SceneError(f"{meta_path}: file not found (is {root} a scene folder?)")
    try:
        data = json.loads(meta_path.read_bytes().decode("utf-8"), parse_int=_json_int)
    except UnicodeDecodeError:
        raise SceneError(f"{meta_path}: <root>: not UTF-8 text") from None
    except json.JSONDecodeError as exc:
        raise SceneError(f"{meta_path}: <root>: invalid JSON at line {exc.lineno}: {exc.msg}") from None
    except (ValueError, RecursionError) as exc:
        raise SceneError(f"{meta_path}: <root>: invalid JSON ({type(exc).__name__})") from None
    except OSError as exc:
        raise SceneError(f"{meta_path}: cannot read ({exc.strerror})") from None
    if not isinstance(data, dict):
        raise SceneError(f"{meta_path}: <root>: must be a JSON object")
    schema = data.get("schema")
    if schema != SCENE_SCHEMA:
        shown = repr(schema) if isinstance(schema, str | None) else f"a {type(schema).__name__}"
        raise SceneError(f"{meta_path}: schema: unknown schema {shown} (expected {SCENE_SCHEMA!r})")
    problems = _count_problems(meta_path, data)
    if problems:  # before validating thousands of fruits
        raise SceneError("\n".join(problems), problems)
    for field in ("image", "depth", "masks"):
        name = data.get(field)
        if isinstance(name, str):
            problems += _path_problems(root, meta_path, field, name)
    try:
        scene = Scene.model_validate({**data, "root": root})
    except ValidationError as exc:
        problems += _format_validation(meta_path, exc)
        raise SceneError("\n".join(problems), problems) from None
    problems += _consistency_problems(scene, meta_path)
    if problems:
        raise SceneError("\n".join(problems), problems)
    if check_files:
        problems = []
        for field, name in (("image", scene.image), ("depth", scene.depth), ("masks", scene.masks)):
            if name is None:
                continue
            try:
                check_file(root / name, field, scene.camera, full=False)
            except SceneError as exc:
                problems.append(str(exc))
        if problems:
            raise SceneError("\n".join(problems), problems)
    return scene


def _count_problems(meta_path: Path, data: dict[str, Any]) -> list[str]:
    """Lists of fruits past the fruit budget (`max_fruit`: $HARVESTBENCH_MAX_FRUIT, else 2,000)."""
    budget, problems = max_fruit(), []
    for group in ("fruits", "distractors"):
        items = data.get(group)
        if isinstance(items, list) and len(items) > budget:
            problems.append(
                f"{meta_path}: {group}: {len(items)} entries are past the fruit budget of {budget} "
                "a scene (set $HARVESTBENCH_MAX_FRUIT for larger scenes)"
            )
    return problems


def _path_problems(root: Path, meta_path: Path, field: str, name: str) -> list[str]:
    """A file name of scene.json must be a relative path that stays inside the scene folder."""
    suffixes = {"image": IMAGE_SUFFIXES, "depth": DEPTH_SUFFIXES, "masks": MASK_SUFFIXES}[field]
    pure = PurePosixPath(name)
    where = f"{meta_path}: {field}: path {name!r}"
    if not name or "\x00" in name or "\\" in name:
        return [f"{where} is not a usable relative file name"]
    if pure.is_absolute() or ".." in pure.parts or (len(name) > 1 and name[1] == ":"):
        return [f"{where} leaves the scene folder (paths must be relative, without '..')"]
    if pure.suffix.lower() not in suffixes:
        return [f"{where} must end with {' or '.join(suffixes)}"]
    try:
        inside = (root / name).resolve().is_relative_to(root.resolve())
    except (OSError, RuntimeError):
        inside = False
    if not inside:
        return [f"{where} resolves outside the scene folder (a link?)"]
    return []


def _consistency_problems(scene: Scene, meta_path: Path) -> list[str]:
    problems: list[str] = []
    cam = scene.camera
    if (too_big := pixel_problem(cam.width, cam.height)) is not None:
        problems.append(f"{meta_path}: camera.width/height: {too_big}")
    if not (0 <= cam.cx <= cam.width and 0 <= cam.cy <= cam.height):
        problems.append(
            f"{meta_path}: camera.cx/cy: principal point ({cam.cx}, {cam.cy}) lies outside the "
            f"{cam.width}x{cam.height} image"
        )
    seen: set[str] = set()
    for group, fruits in (("fruits", scene.fruits), ("distractors", scene.distractors)):
        for i, f in enumerate(fruits):
            if group == "fruits":
                if f.id in seen:
                    problems.append(f"{meta_path}: fruits[{i}].id: duplicate id {f.id!r}")
                seen.add(f.id)
            if f.bbox is not None:
                t = BBOX_TOLERANCE_PX
                x0, y0, x1, y1 = f.bbox
                if not (-t <= x0 and -t <= y0 and x1 <= cam.width + t and y1 <= cam.height + t):
                    problems.append(
                        f"{meta_path}: {group}[{i}].bbox: {list(f.bbox)} lies outside the "
                        f"{cam.width}x{cam.height} image"
                    )
    prior = scene.source.get("depth_prior_m")
    if "depth_prior_m" in scene.source and metres_range(prior, MAX_SCENE_RANGE_M) is None:
        problems.append(
            f"{meta_path}: source.depth_prior_m: must be [near, far] in metres with "
            f"0 < near < far <= {MAX_SCENE_RANGE_M:g} (got {prior!r})"
        )
    return problems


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


__all__ = [
    "MAX_SCENE_RANGE_M", "MIN_PROJECT_DEPTH_M", "Camera", "Fruit", "Scene", "SceneError", "check_file", "load_scene",
    "read_depth", "read_masks", "read_rgb", "save_scene",
]  # fmt: skip
