"""Scenes (SPEC 2): types, loading, saving and validation of the scene folder."""

from __future__ import annotations

import json
import math
import zlib
from pathlib import Path, PurePosixPath
from typing import Annotated, Any, Literal

import numpy as np
from pydantic import BaseModel, ConfigDict, Field, Strict, ValidationError, field_validator

from harvestbench.robot import Point, Workspace, workspace_from_points

SCENE_SCHEMA = "harvestbench.scene/1"
SCENE_FILE = "scene.json"
MIN_PROJECT_DEPTH_M = 0.05
MAX_SCENE_RANGE_M = 100.0
"""Plausible scene numbers: fruit centres within 100 m of the camera on every axis, in front of
it (Y > 0.05 m, so they project); depth readings of a .npy file likewise in metres."""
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


class SceneError(ValueError):
    """A scene folder that cannot be used; the message names the file and the field.

    `problems` lists every problem found (one line of the message each)."""

    def __init__(self, message: str, problems: list[str] | None = None) -> None:
        super().__init__(message)
        self.problems = list(problems) if problems else [message]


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


# ---------------------------------------------------------------- file checks and image I/O

_PNG_SIGNATURE = b"\x89PNG\r\n\x1a\n"
_PNG_COLOUR = {0: "grey", 2: "RGB", 3: "palette", 4: "grey+alpha", 6: "RGBA"}
# What each field's PNG must be: (allowed bit depths, colour type).
_PNG_RULE = {"image": ((8,), 2), "depth": ((16,), 0), "masks": ((8, 16), 0)}
_RULE_TEXT = {
    "image": "an 8-bit RGB PNG or JPEG (H x W x 3)",
    "depth": "a 16-bit single-channel PNG of millimetres, or a .npy of floating-point metres",
    "masks": "an 8- or 16-bit single-channel PNG of instance ids",
}


def _file_error(path: Path, field: str | None, problem: str) -> SceneError:
    """The error of a scene's file (`field` of scene.json), or of any other file (None)."""
    return SceneError(f"{path} (scene.json field {field!r}): {problem}" if field else f"{path}: {problem}")


def _read_bytes(path: Path, field: str | None) -> bytes:
    try:
        return path.read_bytes()
    except FileNotFoundError:
        raise _file_error(path, field, "file not found") from None
    except IsADirectoryError:
        raise _file_error(path, field, "is a folder, not a file") from None
    except OSError as exc:
        raise _file_error(path, field, f"cannot read ({exc.strerror})") from None


def _png_header(data: bytes, path: Path, field: str | None) -> tuple[int, int, int, int]:
    """(width, height, bit depth, colour type) from the IHDR chunk alone."""
    if len(data) < 33 or data[12:16] != b"IHDR":
        raise _file_error(path, field, "corrupt PNG: no IHDR chunk after the signature")
    return (int.from_bytes(data[16:20], "big"), int.from_bytes(data[20:24], "big"), data[24], data[25])


def _png_structure(data: bytes, path: Path, field: str | None) -> tuple[int, int, int, int]:
    """(width, height, bit depth, colour type) of a PNG whose every chunk is present and
    passes its CRC, up to IEND (a truncated or bit-rotted file fails here, before decoding)."""
    view = memoryview(data)
    pos = len(_PNG_SIGNATURE)
    header: tuple[int, int, int, int] | None = None
    n_idat = 0
    while True:
        if pos + 8 > len(data):
            raise _file_error(path, field, f"truncated PNG: file ends at byte {len(data)} before the IEND chunk")
        length = int.from_bytes(view[pos : pos + 4], "big")
        ctype = bytes(view[pos + 4 : pos + 8])
        end = pos + 12 + length
        if end > len(data):
            name = ctype.decode("latin-1")
            raise _file_error(path, field, f"truncated PNG: chunk {name!r} at byte {pos} is cut at byte {len(data)}")
        if zlib.crc32(view[pos + 4 : end - 4]) != int.from_bytes(view[end - 4 : end], "big"):
            raise _file_error(
                path, field, f"corrupt PNG: chunk {ctype.decode('latin-1')!r} at byte {pos} fails its CRC"
            )
        if ctype == b"IHDR":
            if length != 13:
                raise _file_error(path, field, "corrupt PNG: bad IHDR chunk")
            w = int.from_bytes(view[pos + 8 : pos + 12], "big")
            h = int.from_bytes(view[pos + 12 : pos + 16], "big")
            header = (w, h, data[pos + 16], data[pos + 17])
        elif ctype == b"IDAT":
            n_idat += 1
        elif ctype == b"IEND":
            break
        pos = end
    if header is None or n_idat == 0:
        raise _file_error(path, field, "corrupt PNG: no IHDR or no image data")
    return header


def _jpeg_structure(data: bytes, path: Path, field: str | None, full: bool) -> tuple[int, int, str]:
    """(width, height, PIL mode) of a JPEG (with `full`: one that ends with its end marker)."""
    if full and b"\xff\xd9" not in data[-64:]:
        raise _file_error(path, field, "truncated JPEG: no end-of-image marker at the end of the file")
    import io

    from PIL import Image

    try:
        with Image.open(io.BytesIO(data)) as im:
            return im.size[0], im.size[1], im.mode
    except Exception as exc:  # Pillow raises several kinds on a broken header
        raise _file_error(path, field, f"not a readable JPEG ({type(exc).__name__})") from None


def _npy_structure(data: bytes, path: Path, field: str | None, full: bool) -> tuple[tuple[int, ...], np.dtype[Any]]:
    """(shape, dtype) of a .npy file (with `full`: whose data is all present); no pickles."""
    import io

    f = io.BytesIO(data)
    try:
        version = np.lib.format.read_magic(f)
        if version == (1, 0):
            shape, _, dtype = np.lib.format.read_array_header_1_0(f)
        elif version == (2, 0):
            shape, _, dtype = np.lib.format.read_array_header_2_0(f)
        else:
            raise ValueError(f"unsupported .npy version {version}")
    except Exception as exc:  # numpy raises ValueError or others on a broken header
        raise _file_error(path, field, f"not a readable .npy file ({exc})") from None
    if dtype.hasobject:
        raise _file_error(path, field, "a .npy of Python objects is refused (no pickles)")
    need = f.tell() + int(np.prod(shape, dtype=np.int64)) * dtype.itemsize
    if full and len(data) < need:
        raise _file_error(path, field, f"truncated .npy: {len(data)} bytes, the header says {need}")
    return tuple(int(n) for n in shape), dtype


def _check_npy_depth(shape: tuple[int, ...], dtype: np.dtype[Any], path: Path, field: str | None) -> None:
    if dtype.kind != "f":
        raise _file_error(
            path,
            field,
            f"a .npy depth must hold floating-point metres (float32 or float64), got {dtype}; "
            "integer millimetres belong in a uint16 depth.png",
        )
    if len(shape) != 2:
        raise _file_error(path, field, f"depth must be a 2-D array (H x W), got shape {shape}")


def _check_size(w: int, h: int, camera: Camera | None, path: Path, field: str | None) -> None:
    if camera is not None and (w, h) != (camera.width, camera.height):
        raise _file_error(
            path,
            field,
            f"size {w}x{h} does not match camera.width x camera.height {camera.width}x{camera.height}",
        )


def check_file(
    path: Path, field: str | None, camera: Camera | None = None, full: bool = True, kind: str | None = None
) -> None:
    """One scene file without decoding pixels: its header gives the type each field needs
    (image 8-bit RGB, depth 16-bit single-channel PNG or float .npy, masks single-channel) and
    its size; with `full`, also its structure: PNG chunks and CRCs up to IEND, a JPEG's end
    marker, a .npy's data length (so truncation fails here, before decoding). `kind` (image,
    depth, masks) gives the rules when `field` is None (a file that is not a scene's)."""
    kind = kind or field or "image"
    if full:
        data = _read_bytes(path, field)
    else:
        try:
            with path.open("rb") as fh:
                data = fh.read(4096)
        except FileNotFoundError:
            raise _file_error(path, field, "file not found") from None
        except IsADirectoryError:
            raise _file_error(path, field, "is a folder, not a file") from None
        except OSError as exc:
            raise _file_error(path, field, f"cannot read ({exc.strerror})") from None
    if kind == "depth" and path.suffix.lower() == ".npy":
        shape, dtype = _npy_structure(data, path, field, full)
        _check_npy_depth(shape, dtype, path, field)
        _check_size(shape[1], shape[0], camera, path, field)
        return
    if data.startswith(_PNG_SIGNATURE):
        w, h, bits, colour = (_png_structure if full else _png_header)(data, path, field)
        depths, want = _PNG_RULE.get(kind, ((8, 16), colour))
        if bits not in depths or colour != want:
            got = f"{bits}-bit {_PNG_COLOUR.get(colour, f'colour type {colour}')}"
            raise _file_error(path, field, f"must be {_RULE_TEXT[kind]}, got a PNG of {got}")
    elif data.startswith(b"\xff\xd8\xff"):
        if kind != "image":
            raise _file_error(path, field, f"must be {_RULE_TEXT[kind]}, got a JPEG")
        w, h, mode = _jpeg_structure(data if full else path.read_bytes(), path, field, full)
        if mode != "RGB":
            raise _file_error(path, field, f"must be {_RULE_TEXT[kind]}, got a JPEG of mode {mode}")
    else:
        raise _file_error(path, field, f"not a PNG or JPEG file (must be {_RULE_TEXT[kind]})")
    _check_size(w, h, camera, path, field)


def _decode(data: bytes, path: Path, field: str | None) -> np.ndarray:
    import cv2

    try:
        img = cv2.imdecode(np.frombuffer(data, np.uint8), cv2.IMREAD_UNCHANGED)
    except Exception as exc:  # cv2.error on some broken streams
        raise _file_error(path, field, f"image data cannot be decoded ({type(exc).__name__})") from None
    if img is None:
        raise _file_error(path, field, "image data cannot be decoded (corrupt compressed data)")
    out: np.ndarray = img
    return out


def read_rgb(path: Path, field: str | None = None, camera: Camera | None = None) -> np.ndarray:
    """A scene's image (`field` given): 8-bit RGB, H x W x 3 uint8 in RGB order, SceneError
    naming the file and field otherwise. Without `field` (an importer's source image) any image
    OpenCV reads is converted to RGB."""
    if field is None:
        import cv2

        try:
            img = cv2.imdecode(np.frombuffer(_read_bytes(path, None), np.uint8), cv2.IMREAD_COLOR)
        except Exception:  # cv2.error on some broken streams
            img = None
        if img is None:
            raise _file_error(path, None, "not a readable image")
        converted: np.ndarray = np.ascontiguousarray(img[:, :, ::-1])
        return converted
    check_file(path, field, camera)
    img = _decode(_read_bytes(path, field), path, field)
    if img.ndim != 3 or img.shape[2] != 3 or img.dtype != np.uint8:
        raise _file_error(path, field, f"must be {_RULE_TEXT['image']}, decoded as {img.dtype} {img.shape}")
    out: np.ndarray = np.ascontiguousarray(img[:, :, ::-1])
    return out


def read_depth(path: Path, field: str | None = None, camera: Camera | None = None) -> np.ndarray:
    """Depth file (uint16 mm PNG or floating-point metres .npy) as float32 metres with NaN holes."""
    check_file(path, field, camera, kind="depth")
    data = _read_bytes(path, field)
    if path.suffix.lower() == ".npy":
        import io

        try:
            arr = np.load(io.BytesIO(data), allow_pickle=False)
        except Exception as exc:  # checked above; any other failure is still the file's
            raise _file_error(path, field, f"not a readable .npy depth file ({exc})") from None
        _check_npy_depth(arr.shape, arr.dtype, path, field)
        with np.errstate(invalid="ignore", over="ignore"):
            d: np.ndarray = np.asarray(arr, dtype=np.float32).copy()
        d[~np.isfinite(d) | (d <= 0)] = np.nan
        valid = d[np.isfinite(d)]
        if valid.size and float(np.median(valid)) > MAX_SCENE_RANGE_M:
            raise _file_error(
                path,
                field,
                f"median depth {float(np.median(valid)):.4g} m is beyond {MAX_SCENE_RANGE_M:g} m: "
                "a .npy depth must be in metres (millimetres belong in a uint16 depth.png)",
            )
        return d
    raw = _decode(data, path, field)
    if raw.ndim != 2 or raw.dtype != np.uint16:
        raise _file_error(path, field, f"must be {_RULE_TEXT['depth']}, decoded as {raw.dtype} {raw.shape}")
    d = raw.astype(np.float32) / 1000.0
    d[raw == 0] = np.nan
    return d


def read_masks(path: Path, field: str | None = None, camera: Camera | None = None) -> np.ndarray:
    check_file(path, field, camera, kind="masks")
    raw = _decode(_read_bytes(path, field), path, field)
    if raw.ndim != 2 or raw.dtype not in (np.uint8, np.uint16):
        raise _file_error(path, field, f"must be {_RULE_TEXT['masks']}, decoded as {raw.dtype} {raw.shape}")
    return raw.astype(np.uint16)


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
    (`check_file(full=False)`, well under a millisecond a file). Each file's full structure is
    checked and its pixels decoded on use (`rgb()`, `depth_m()`, `instance_masks()`), which
    fail as SceneError too; `Scene.check_images` does all of that at once."""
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
    problems: list[str] = []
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
    if "depth_prior_m" in scene.source and not (
        isinstance(prior, list)
        and len(prior) == 2
        and all(isinstance(v, int | float) and not isinstance(v, bool) and math.isfinite(v) for v in prior)
        and 0 < prior[0] < prior[1] <= MAX_SCENE_RANGE_M
    ):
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
