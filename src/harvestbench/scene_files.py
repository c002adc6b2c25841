"""The files of a scene folder (docs/spec.md section 2): header checks at load, full structure checks and decoding
on use; every problem a `SceneError` naming the file and its scene.json field."""

from __future__ import annotations

import math
import os
import zlib
from pathlib import Path
from typing import Any, Protocol

import numpy as np

MAX_SCENE_RANGE_M = 100.0
"""Plausible scene numbers: fruit centres within 100 m of the camera on every axis, in front of
it (Y > 0.05 m, so they project); depth readings of a .npy file likewise in metres."""


DEFAULT_MAX_MEGAPIXELS = 50.0
"""The pixel budget of one image (docs/spec.md section 2), megapixels; `$HARVESTBENCH_MAX_MEGAPIXELS` sets another."""
DEFAULT_MAX_FRUIT = 2000
"""The fruit budget of one scene (fruits, and distractors, each); `$HARVESTBENCH_MAX_FRUIT` sets another."""


def _budget(name: str, default: float) -> float:
    text = os.environ.get(name)
    if text is None or not text.strip():
        return default
    try:
        value = float(text)
    except ValueError:
        value = math.nan
    if not (math.isfinite(value) and value > 0):
        raise ValueError(f"${name} must be a positive number, got {text!r}")
    return value


def max_megapixels() -> float:
    """The pixel budget of one image in megapixels: `$HARVESTBENCH_MAX_MEGAPIXELS`, else 50."""
    return _budget("HARVESTBENCH_MAX_MEGAPIXELS", DEFAULT_MAX_MEGAPIXELS)


def max_fruit() -> int:
    """The fruit budget of one scene: `$HARVESTBENCH_MAX_FRUIT`, else 2,000."""
    return int(_budget("HARVESTBENCH_MAX_FRUIT", DEFAULT_MAX_FRUIT))


def pixel_problem(w: int, h: int) -> str | None:
    """Why a w x h image is past the pixel budget, or None within it."""
    budget = max_megapixels()
    if w * h <= budget * 1e6:
        return None
    return (
        f"{w}x{h} = {w * h / 1e6:.1f} megapixels is past the pixel budget of {budget:g} megapixels "
        "(set $HARVESTBENCH_MAX_MEGAPIXELS for larger images)"
    )


def _check_pixels(w: int, h: int, path: Path, field: str | None) -> None:
    problem = pixel_problem(w, h)
    if problem is not None:
        raise _file_error(path, field, f"image of {problem}")


class _Size(Protocol):
    @property
    def width(self) -> int: ...

    @property
    def height(self) -> int: ...


class SceneError(ValueError):
    """A scene folder that cannot be used; the message names the file and the field.

    `problems` lists every problem found (one line of the message each)."""

    def __init__(self, message: str, problems: list[str] | None = None) -> None:
        super().__init__(message)
        self.problems = list(problems) if problems else [message]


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


def _read_bytes(path: Path, field: str | None, size: int = -1) -> bytes:
    """The file's bytes (the first `size` of them when given), or an error naming file and field."""
    try:
        with path.open("rb") as fh:
            return fh.read(size)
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


def _check_size(w: int, h: int, camera: _Size | None, path: Path, field: str | None) -> None:
    if camera is not None and (w, h) != (camera.width, camera.height):
        raise _file_error(
            path,
            field,
            f"size {w}x{h} does not match camera.width x camera.height {camera.width}x{camera.height}",
        )


def check_file(
    path: Path, field: str | None, camera: _Size | None = None, full: bool = True, kind: str | None = None
) -> None:
    """One scene file without decoding pixels: its header gives the type each field needs
    (image 8-bit RGB, depth 16-bit single-channel PNG or float .npy, masks single-channel) and
    its size, within the pixel budget (`max_megapixels`); with `full`, also its structure: PNG
    chunks and CRCs up to IEND, a JPEG's end marker, a .npy's data length (so truncation fails
    here, before decoding). `kind` (image, depth, masks) gives the rules when `field` is None (a
    file that is not a scene's)."""
    kind = kind or field or "image"
    data = _read_bytes(path, field, -1 if full else 4096)  # without `full`, the header only
    if kind == "depth" and path.suffix.lower() == ".npy":
        shape, dtype = _npy_structure(data, path, field, full)
        _check_npy_depth(shape, dtype, path, field)
        _check_pixels(shape[1], shape[0], path, field)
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
    _check_pixels(w, h, path, field)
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


def _header_size(data: bytes, path: Path) -> tuple[int, int]:
    """(width, height) from an image file's header (no pixels read); (0, 0) when unknown."""
    if data.startswith(_PNG_SIGNATURE) and len(data) >= 24:
        return int.from_bytes(data[16:20], "big"), int.from_bytes(data[20:24], "big")
    import io

    from PIL import Image

    try:
        with Image.open(io.BytesIO(data)) as im:
            return im.size[0], im.size[1]
    except Image.DecompressionBombError as exc:  # Pillow's own limit, far above ours
        raise _file_error(path, None, f"image past the pixel budget ({exc})") from None
    except Exception:  # not an image Pillow knows: OpenCV decides below
        return 0, 0


def read_rgb(path: Path, field: str | None = None, camera: _Size | None = None) -> np.ndarray:
    """A scene's image (`field` given): 8-bit RGB, H x W x 3 uint8 in RGB order, SceneError
    naming the file and field otherwise. Without `field` (an importer's source image) any image
    OpenCV reads is converted to RGB."""
    if field is None:
        import cv2

        data = _read_bytes(path, None)
        _check_pixels(*_header_size(data, path), path, None)
        try:
            img = cv2.imdecode(np.frombuffer(data, np.uint8), cv2.IMREAD_COLOR)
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


def read_depth(path: Path, field: str | None = None, camera: _Size | None = None) -> np.ndarray:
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


def read_masks(path: Path, field: str | None = None, camera: _Size | None = None) -> np.ndarray:
    check_file(path, field, camera, kind="masks")
    raw = _decode(_read_bytes(path, field), path, field)
    if raw.ndim != 2 or raw.dtype not in (np.uint8, np.uint16):
        raise _file_error(path, field, f"must be {_RULE_TEXT['masks']}, decoded as {raw.dtype} {raw.shape}")
    return raw.astype(np.uint16)
