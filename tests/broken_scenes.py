"""Malformed scene folders, one kind each, for tests of every command that loads a scene.

`BROKEN_SCENES` is a list of `(name, Broken)` pairs. `Broken.build(folder)` breaks a copy of a
good scene folder (one with rgb.png, depth.png and masks.png, as the synthetic renderer writes
it) in place; `Broken.file` and `Broken.field` are what the error message must name.
`make_broken(good, dest, kind)` copies the good folder to `dest` and breaks it.
"""

from __future__ import annotations

import json
import os
import shutil
import zlib
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np


@dataclass(frozen=True)
class Broken:
    build: Callable[[Path], None]
    file: str
    field: str


def _meta(folder: Path) -> dict[str, Any]:
    out: dict[str, Any] = json.loads((folder / "scene.json").read_text(encoding="utf-8"))
    return out


def _write_meta(folder: Path, meta: dict[str, Any]) -> None:
    (folder / "scene.json").write_text(json.dumps(meta), encoding="utf-8")


def _edit(**changes: Any) -> Callable[[Path], None]:
    def build(folder: Path) -> None:
        _write_meta(folder, {**_meta(folder), **changes})

    return build


def _edit_fruit(index: int = 0, **changes: Any) -> Callable[[Path], None]:
    def build(folder: Path) -> None:
        meta = _meta(folder)
        meta["fruits"][index].update(changes)
        _write_meta(folder, meta)

    return build


def _edit_camera(**changes: Any) -> Callable[[Path], None]:
    def build(folder: Path) -> None:
        meta = _meta(folder)
        meta["camera"].update(changes)
        _write_meta(folder, meta)

    return build


def _raw_meta(transform: Callable[[str], str]) -> Callable[[Path], None]:
    def build(folder: Path) -> None:
        path = folder / "scene.json"
        path.write_text(transform(path.read_text(encoding="utf-8")), encoding="utf-8")

    return build


def _truncate(name: str, fraction: float) -> Callable[[Path], None]:
    def build(folder: Path) -> None:
        data = (folder / name).read_bytes()
        (folder / name).write_bytes(data[: int(len(data) * fraction)])

    return build


def _write_bytes(name: str, data: bytes) -> Callable[[Path], None]:
    def build(folder: Path) -> None:
        (folder / name).write_bytes(data)

    return build


def _remove(name: str) -> Callable[[Path], None]:
    def build(folder: Path) -> None:
        (folder / name).unlink()

    return build


def _into_folder(name: str) -> Callable[[Path], None]:
    def build(folder: Path) -> None:
        (folder / name).unlink()
        (folder / name).mkdir()

    return build


def _png(name: str, make: Callable[[int, int], np.ndarray]) -> Callable[[Path], None]:
    """Replace a PNG with one made from the camera's (width, height)."""

    def build(folder: Path) -> None:
        import cv2

        cam = _meta(folder)["camera"]
        ok, buf = cv2.imencode(".png", make(cam["width"], cam["height"]))
        assert ok
        (folder / name).write_bytes(buf.tobytes())

    return build


def _idat_offset(data: bytes) -> int:
    pos = 8
    while data[pos + 4 : pos + 8] != b"IDAT":
        pos += 12 + int.from_bytes(data[pos : pos + 4], "big")
    return pos


def _flip_png_byte(name: str, fix_crc: bool) -> Callable[[Path], None]:
    """Flip bytes inside the first IDAT chunk; with `fix_crc` the CRC is recomputed, so only
    decoding the compressed stream can find it."""

    def build(folder: Path) -> None:
        data = bytearray((folder / name).read_bytes())
        pos = _idat_offset(bytes(data))
        length = int.from_bytes(data[pos : pos + 4], "big")
        for k in range(8, min(length, 4000), 97):
            data[pos + 8 + k] ^= 0xA5
        if fix_crc:
            crc = zlib.crc32(bytes(data[pos + 4 : pos + 8 + length]))
            data[pos + 8 + length : pos + 12 + length] = crc.to_bytes(4, "big")
        (folder / name).write_bytes(bytes(data))

    return build


def _npy(value: Callable[[np.ndarray], np.ndarray], allow_pickle: bool = False) -> Callable[[Path], None]:
    """depth.npy from the depth.png (metres, 0 = no reading) through `value`; scene.json points at it."""

    def build(folder: Path) -> None:
        import cv2

        mm = cv2.imread(str(folder / "depth.png"), cv2.IMREAD_UNCHANGED)
        np.save(folder / "depth.npy", value(mm.astype(np.float32) / 1000.0), allow_pickle=allow_pickle)
        _write_meta(folder, {**_meta(folder), "depth": "depth.npy"})

    return build


def _then(*builds: Callable[[Path], None]) -> Callable[[Path], None]:
    def build(folder: Path) -> None:
        for b in builds:
            b(folder)

    return build


def _symlink_outside(name: str) -> Callable[[Path], None]:
    def build(folder: Path) -> None:
        outside = folder.parent / f"outside-{folder.name}-{name}"
        shutil.copy(folder / name, outside)
        (folder / name).unlink()
        os.symlink(outside, folder / name)

    return build


def _jpeg_rgb(truncate: bool) -> Callable[[Path], None]:
    def build(folder: Path) -> None:
        import cv2

        img = cv2.imread(str(folder / "rgb.png"), cv2.IMREAD_COLOR)
        ok, buf = cv2.imencode(".jpg", img)
        assert ok
        data = buf.tobytes()
        (folder / "rgb.jpg").write_bytes(data[: len(data) // 2] if truncate else data)
        _write_meta(folder, {**_meta(folder), "image": "rgb.jpg"})

    return build


def _object_npy(folder: Path) -> None:
    arr = np.empty((2, 2), dtype=object)
    np.save(folder / "depth.npy", arr, allow_pickle=True)
    _write_meta(folder, {**_meta(folder), "depth": "depth.npy"})


def _huge_int_centre(folder: Path) -> None:
    meta = _meta(folder)
    meta["fruits"][0]["center"] = "HUGE"
    text = json.dumps(meta).replace('"HUGE"', "[" + "9" * 5000 + ", 2.9, 0.0]", 1)
    (folder / "scene.json").write_text(text, encoding="utf-8")


def _duplicate_id(folder: Path) -> None:
    meta = _meta(folder)
    meta["fruits"][1]["id"] = meta["fruits"][0]["id"]
    _write_meta(folder, meta)


S, D, M, RGB = "scene.json", "depth.png", "masks.png", "rgb.png"
NPY = "depth.npy"

BROKEN_SCENES: list[tuple[str, Broken]] = [
    # rgb.png
    ("rgb-truncated-tail", Broken(_truncate(RGB, 0.6), RGB, "image")),
    ("rgb-truncated-header", Broken(_truncate(RGB, 0.00004), RGB, "image")),
    ("rgb-truncated-keeps-header", Broken(_truncate(RGB, 0.001), RGB, "image")),
    ("rgb-crc-mismatch", Broken(_flip_png_byte(RGB, fix_crc=False), RGB, "image")),
    ("rgb-corrupt-stream", Broken(_flip_png_byte(RGB, fix_crc=True), RGB, "image")),
    ("rgb-empty", Broken(_write_bytes(RGB, b""), RGB, "image")),
    ("rgb-garbage", Broken(_write_bytes(RGB, bytes(range(256)) * 8), RGB, "image")),
    ("rgb-wrong-size", Broken(_png(RGB, lambda w, h: np.zeros((h // 2, w // 2, 3), np.uint8)), RGB, "image")),
    ("rgb-grey", Broken(_png(RGB, lambda w, h: np.zeros((h, w), np.uint8)), RGB, "image")),
    ("rgb-16-bit", Broken(_png(RGB, lambda w, h: np.zeros((h, w, 3), np.uint16)), RGB, "image")),
    ("rgb-rgba", Broken(_png(RGB, lambda w, h: np.zeros((h, w, 4), np.uint8)), RGB, "image")),
    ("rgb-missing", Broken(_remove(RGB), RGB, "image")),
    ("rgb-is-a-folder", Broken(_into_folder(RGB), RGB, "image")),
    ("rgb-jpeg-truncated", Broken(_jpeg_rgb(truncate=True), "rgb.jpg", "image")),
    # depth.png
    ("depth-truncated", Broken(_truncate(D, 0.5), D, "depth")),
    ("depth-rgb-8-bit", Broken(_png(D, lambda w, h: np.zeros((h, w, 3), np.uint8)), D, "depth")),
    ("depth-grey-8-bit", Broken(_png(D, lambda w, h: np.zeros((h, w), np.uint8)), D, "depth")),
    ("depth-wrong-size", Broken(_png(D, lambda w, h: np.zeros((h, w + 1), np.uint16)), D, "depth")),
    ("depth-missing", Broken(_remove(D), D, "depth")),
    ("depth-crc-mismatch", Broken(_flip_png_byte(D, fix_crc=False), D, "depth")),
    ("depth-jpeg", Broken(_write_bytes(D, b"\xff\xd8\xff\xe0" + bytes(64) + b"\xff\xd9"), D, "depth")),
    # depth.npy
    ("npy-int64-millimetres", Broken(_npy(lambda m: np.rint(m * 1000).astype(np.int64)), NPY, "depth")),
    ("npy-uint16", Broken(_npy(lambda m: np.rint(m * 1000).astype(np.uint16)), NPY, "depth")),
    ("npy-complex", Broken(_npy(lambda m: m.astype(np.complex64)), NPY, "depth")),
    ("npy-float-millimetres", Broken(_npy(lambda m: m * 1000.0), NPY, "depth")),
    ("npy-3-d", Broken(_npy(lambda m: np.stack([m, m], axis=2)), NPY, "depth")),
    ("npy-wrong-size", Broken(_npy(lambda m: m[:-1]), NPY, "depth")),
    ("npy-truncated", Broken(_then(_npy(lambda m: m), _truncate(NPY, 0.5)), NPY, "depth")),
    ("npy-garbage", Broken(_then(_npy(lambda m: m), _write_bytes(NPY, b"not numpy at all")), NPY, "depth")),
    ("npy-pickle", Broken(_object_npy, NPY, "depth")),
    # masks.png
    ("masks-truncated", Broken(_truncate(M, 0.5), M, "masks")),
    ("masks-rgb", Broken(_png(M, lambda w, h: np.zeros((h, w, 3), np.uint8)), M, "masks")),
    ("masks-wrong-size", Broken(_png(M, lambda w, h: np.zeros((h + 2, w), np.uint16)), M, "masks")),
    ("masks-missing", Broken(_remove(M), M, "masks")),
    # paths that leave the folder, or are not files
    ("image-absolute-path", Broken(_edit(image="/etc/hostname.png"), S, "image")),
    ("image-parent-path", Broken(_edit(image="../../other/rgb.png"), S, "image")),
    ("depth-parent-path", Broken(_edit(depth="../depth.png"), S, "depth")),
    ("masks-absolute-path", Broken(_edit(masks="/tmp/masks.png"), S, "masks")),
    ("image-symlink-outside", Broken(_symlink_outside(RGB), S, "image")),
    ("image-not-an-image-name", Broken(_edit(image="rgb.txt"), S, "image")),
    ("image-empty-name", Broken(_edit(image=""), S, "image")),
    ("image-a-number", Broken(_edit(image=3), S, "image")),
    # scene.json numbers
    ("centre-strings", Broken(_edit_fruit(center=["0.1", "2.9", "-0.3"]), S, "fruits[0].center[0]")),
    ("centre-1e300", Broken(_edit_fruit(center=[1e300, 2.9, 0.0]), S, "fruits[0].center")),
    ("centre-behind-camera", Broken(_edit_fruit(center=[0.1, -2.0, 0.0]), S, "fruits[0].center")),
    ("centre-at-the-camera", Broken(_edit_fruit(1, center=[0.1, 0.0, 0.0]), S, "fruits[1].center")),
    ("centre-nan", Broken(_edit_fruit(center=[0.1, float("nan"), 0.0]), S, "fruits[0].center[1]")),
    ("centre-infinity", Broken(_edit_fruit(center=[float("inf"), 2.9, 0.0]), S, "fruits[0].center[0]")),
    ("centre-5000-digits", Broken(_huge_int_centre, S, "fruits[0].center[0]")),
    ("centre-booleans", Broken(_edit_fruit(center=[True, 2.9, 0.0]), S, "fruits[0].center[0]")),
    ("centre-two-numbers", Broken(_edit_fruit(center=[0.1, 2.9]), S, "fruits[0].center")),
    ("diameter-string", Broken(_edit_fruit(diameter_m="0.08"), S, "fruits[0].diameter_m")),
    ("diameter-negative", Broken(_edit_fruit(diameter_m=-0.08), S, "fruits[0].diameter_m")),
    ("diameter-10-m", Broken(_edit_fruit(diameter_m=10.0), S, "fruits[0].diameter_m")),
    ("bbox-strings", Broken(_edit_fruit(bbox=["1", 2, 3, 4]), S, "fruits[0].bbox[0]")),
    ("bbox-outside-image", Broken(_edit_fruit(bbox=[10, 10, 5000, 20]), S, "fruits[0].bbox")),
    ("visibility-1.5", Broken(_edit_fruit(visibility=1.5), S, "fruits[0].visibility")),
    ("detach-time-nan", Broken(_edit_fruit(detach_time_s=float("nan")), S, "fruits[0].detach_time_s")),
    ("camera-fx-string", Broken(_edit_camera(fx="600"), S, "camera.fx")),
    ("camera-fx-zero", Broken(_edit_camera(fx=0.0), S, "camera.fx")),
    ("camera-width-fraction", Broken(_edit_camera(width=640.5), S, "camera.width")),
    ("camera-principal-point-outside", Broken(_edit_camera(cx=-5.0), S, "camera.cx")),
    ("camera-size-not-the-image", Broken(_edit_camera(width=1280, cx=640.0), RGB, "image")),
    ("depth-prior-strings", Broken(_edit(source={"depth_prior_m": ["2.5", "3.5"]}), S, "source.depth_prior_m")),
    # scene.json structure
    ("schema-wrong", Broken(_edit(schema="harvestbench.scene/9"), S, "schema")),
    ("schema-missing", Broken(_raw_meta(lambda t: t.replace('"schema"', '"schemaX"', 1)), S, "schema")),
    ("json-truncated", Broken(_raw_meta(lambda t: t[: len(t) // 2]), S, "<root>")),
    ("json-not-an-object", Broken(_raw_meta(lambda t: "[" + t + "]"), S, "<root>")),
    ("json-not-utf8", Broken(lambda f: (f / S).write_bytes(b'{"schema": "\xff\xfe"}'), S, "<root>")),
    ("json-deeply-nested", Broken(_raw_meta(lambda t: "[" * 100_000 + "]" * 100_000), S, "<root>")),
    ("fruits-empty", Broken(_edit(fruits=[]), S, "fruits")),
    ("fruits-missing", Broken(_raw_meta(lambda t: t.replace('"fruits"', '"fruitz"', 1)), S, "fruits")),
    ("unknown-field", Broken(_edit(colour="red"), S, "colour")),
    ("duplicate-fruit-ids", Broken(_duplicate_id, S, "fruits[1].id")),
    ("scene-json-missing", Broken(_remove(S), S, "scene.json")),
]


def make_broken(good: Path, dest: Path, kind: Broken) -> Path:
    """A copy of the good scene folder at `dest`, broken as `kind` says."""
    shutil.copytree(good, dest)
    kind.build(dest)
    return dest
