"""Real RGB-D datasets -> scene folders (docs/spec.md section 2).

Every importer reduces its dataset to the same thing: an image, registered metric depth,
intrinsics and labelled boxes (optionally with masks and measured diameters). `build_scene`
lifts every box to a 3D centre with the perception route's own lifting code (the mask inside
the box when there is one, the whole box otherwise) and writes the folder.

- `voc`: `SRC/images/<stem>.<png|jpg>`, `SRC/annotations/<stem>.xml` (Pascal VOC boxes),
  `SRC/depth/<stem>.<png|npy|mat>` (uint16 mm PNG, float32 m .npy, or a MATLAB file with one
  2-D array in mm), optional `SRC/masks/<stem>.png` (binary), `SRC/intrinsics.json`
  (`fx, fy, cx, cy`).
- `coco`: `SRC/annotations.json` (COCO: images, annotations with `bbox` [x, y, w, h] and
  optional polygon `segmentation`, categories), images and depth as for `voc`.
"""

from __future__ import annotations

import json
import xml.etree.ElementTree as ET
from collections.abc import Callable, Iterable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from harvestbench.perception.lift import LiftParams, lift_mask
from harvestbench.perception.types import BBox, box_slices
from harvestbench.scene import Camera, Fruit, Scene, SceneError, read_depth, read_rgb, save_scene

IMAGE_SUFFIXES = (".png", ".jpg", ".jpeg")
DEPTH_SUFFIXES = (".png", ".npy", ".mat")


@dataclass(frozen=True)
class BoxLabel:
    name: str
    bbox: BBox
    diameter_m: float | None = None
    mask: np.ndarray | None = None  # full-image boolean mask, or None


def read_mat_depth(path: Path) -> np.ndarray:
    """Depth in metres (NaN = no reading) from a MATLAB file holding one 2-D array in mm."""
    from scipy.io import loadmat

    try:
        data = loadmat(path)
    except (OSError, ValueError, NotImplementedError) as exc:  # scipy raises NotImplementedError for MATLAB v7.3
        raise SceneError(f"{path}: not a readable MATLAB file ({exc})") from exc
    arrays = [v for k, v in data.items() if not k.startswith("__") and getattr(v, "ndim", 0) == 2]
    if len(arrays) != 1:
        raise SceneError(f"{path}: expected one 2-D depth array, found {len(arrays)}")
    mm: np.ndarray = np.asarray(arrays[0], dtype=np.float32)
    d: np.ndarray = mm / 1000.0
    d[~np.isfinite(d) | (mm <= 0)] = np.nan
    return d


def read_any_depth(path: Path) -> np.ndarray:
    return read_mat_depth(path) if path.suffix == ".mat" else read_depth(path)


def find_with_suffix(folder: Path, stem: str, suffixes: Iterable[str]) -> Path | None:
    for s in suffixes:
        p = folder / f"{stem}{s}"
        if p.is_file():
            return p
    return None


def read_intrinsics(path: Path) -> dict[str, float]:
    try:
        data = json.loads(path.read_text(encoding="utf-8"))
        return {k: float(data[k]) for k in ("fx", "fy", "cx", "cy")}
    except FileNotFoundError as exc:
        raise SceneError(f"{path}: file not found (intrinsics fx, fy, cx, cy)") from exc
    except (ValueError, KeyError, TypeError) as exc:
        raise SceneError(f"{path}: intrinsics must be a JSON object with numbers fx, fy, cx, cy ({exc})") from exc


def lift_box(
    label: BoxLabel, depth: np.ndarray, cam: Camera, crop: str, params: LiftParams | None = None
) -> tuple[tuple[float, float, float] | None, str]:
    """(centre, method) of one labelled box: mask in box, else the whole box; None if no depth."""
    base = params or LiftParams.for_crop(crop)
    if label.diameter_m is not None:
        base = LiftParams(**{**base.__dict__, "diameter_range_m": (label.diameter_m, label.diameter_m)})
    rows, cols = box_slices(label.bbox, depth.shape)
    box_mask = np.ones((rows.stop - rows.start, cols.stop - cols.start), bool)
    candidates = []
    if label.mask is not None:
        candidates.append(("mask", label.mask[rows, cols]))
    candidates.append(("box", box_mask))
    for method, m in candidates:
        out = lift_mask(m, depth, cam, base, (rows.start, cols.start))
        if not isinstance(out, str):
            return out.center, method
    return None, "no_depth"


def build_scene(
    scene_id: str,
    crop: str,
    rgb: np.ndarray,
    depth: np.ndarray,
    intrinsics: dict[str, float],
    labels: list[BoxLabel],
    is_fruit: Callable[[str], bool],
    source: dict[str, Any],
    out: Path,
) -> tuple[Path, dict[str, int]]:
    """Lift every label, write the scene folder; returns it and counts per lifting method."""
    h, w = rgb.shape[:2]
    if depth.shape != (h, w):
        raise SceneError(f"{scene_id}: depth is {depth.shape[1]}x{depth.shape[0]} but the image is {w}x{h}")
    cam = Camera(width=w, height=h, **intrinsics)
    fruits: list[Fruit] = []
    distractors: list[Fruit] = []
    counts: dict[str, int] = {}
    names = [label.name for label in labels]
    unique = len(set(names)) == len(names)  # VOC names are often classes ("apple"), not ids
    for i, label in enumerate(labels):
        center, method = lift_box(label, depth, cam, crop)
        counts[method] = counts.get(method, 0) + 1
        if center is None:
            continue
        item = Fruit(
            id=label.name if unique else f"{label.name}-{i}",
            center=center,
            diameter_m=label.diameter_m or 0.08,
            bbox=label.bbox,
        )
        (fruits if is_fruit(label.name) else distractors).append(item)
    if not fruits:
        raise SceneError(f"{scene_id}: no labelled fruit has a depth reading")
    scene = Scene.model_validate(
        {
            "schema": "harvestbench.scene/1",
            "id": scene_id,
            "crop": crop,
            "camera": cam,
            "fruits": fruits,
            "distractors": distractors,
            "source": {**source, "centers": "lifted from depth inside each box (harvestbench lifting)"},
        }
    )
    return save_scene(scene, out, rgb, depth), counts


def read_voc_boxes(path: Path) -> list[tuple[str, BBox]]:
    try:
        root = ET.parse(path).getroot()
    except (ET.ParseError, OSError) as exc:
        raise SceneError(f"{path}: not a readable VOC annotation ({exc})") from exc
    out = []
    for i, obj in enumerate(root.iter("object")):
        name = (obj.findtext("name") or "").strip()
        bb = obj.find("bndbox")
        if bb is None:
            bb = obj.find("bbox")
        try:
            assert bb is not None
            box = tuple(float(bb.findtext(k) or "nan") for k in ("xmin", "ymin", "xmax", "ymax"))
        except AssertionError:
            raise SceneError(f"{path}: object[{i}] ({name!r}) has no bndbox") from None
        if not all(np.isfinite(box)) or box[2] < box[0] or box[3] < box[1]:
            raise SceneError(f"{path}: object[{i}] ({name!r}): bad box {box}")
        out.append((name or f"obj{i}", box))
    return out  # type: ignore[return-value]


def binary_mask(path: Path | None, shape: tuple[int, int]) -> np.ndarray | None:
    if path is None:
        return None
    import cv2

    m = cv2.imread(str(path), cv2.IMREAD_GRAYSCALE)
    if m is None or m.shape != shape:
        raise SceneError(f"{path}: mask must be a readable single-channel image of the image's size")
    out: np.ndarray = m > 0
    return out


def import_voc(
    src: Path, out: Path, crop: str, fruit_labels: set[str] | None = None, diameters: dict[str, float] | None = None
) -> list[Path]:
    """Import a VOC-style RGB-D folder (see module doc); labels not in `fruit_labels` are distractors."""
    intr = read_intrinsics(src / "intrinsics.json")
    written = []
    for ann in sorted((src / "annotations").glob("*.xml")):
        stem = ann.stem
        img = find_with_suffix(src / "images", stem, IMAGE_SUFFIXES)
        dep = find_with_suffix(src / "depth", stem, DEPTH_SUFFIXES)
        if img is None or dep is None:
            raise SceneError(f"{ann}: no {'image' if img is None else 'depth'} file for stem {stem!r}")
        rgb = read_rgb(img)
        mask = binary_mask(find_with_suffix(src / "masks", stem, (".png",)), rgb.shape[:2])
        labels = [BoxLabel(n, b, (diameters or {}).get(n), mask) for n, b in read_voc_boxes(ann)]
        written.append(_write(src, out, stem, crop, rgb, img, dep, intr, labels, fruit_labels, lambda n: n))
    if not written:
        raise SceneError(f"{src / 'annotations'}: no .xml annotations found")
    return written


def _write(
    src: Path,
    out: Path,
    stem: str,
    crop: str,
    rgb: np.ndarray,
    img: Path,
    dep: Path,
    intr: dict[str, float],
    labels: list[BoxLabel],
    fruit_labels: set[str] | None,
    category: Callable[[str], str],
) -> Path:
    """One imported scene; labels whose category is not in `fruit_labels` become distractors."""
    path, _ = build_scene(
        stem,
        crop,
        rgb,
        read_any_depth(dep),
        intr,
        labels,
        (lambda n: True) if fruit_labels is None else (lambda n: category(n) in fruit_labels),
        {"dataset": src.name, "original": str(img.name)},
        out / stem,
    )
    return path


def _polygon_mask(segmentation: Any, shape: tuple[int, int]) -> np.ndarray | None:
    if not isinstance(segmentation, list) or not segmentation:
        return None
    import cv2

    m = np.zeros(shape, np.uint8)
    for poly in segmentation:
        pts = np.asarray(poly, np.float64).reshape(-1, 2)
        cv2.fillPoly(m, [np.rint(pts).astype(np.int32)], 1)
    out: np.ndarray = m > 0
    return out


def import_coco(src: Path, out: Path, crop: str, fruit_labels: set[str] | None = None) -> list[Path]:
    """Import a COCO-style RGB-D folder (see module doc)."""
    ann_path = src / "annotations.json"
    try:
        coco = json.loads(ann_path.read_text(encoding="utf-8"))
        cats = {int(c["id"]): str(c["name"]) for c in coco.get("categories", [])}
        images = coco["images"]
        anns = coco["annotations"]
    except FileNotFoundError as exc:
        raise SceneError(f"{ann_path}: file not found") from exc
    except (ValueError, KeyError, TypeError) as exc:
        raise SceneError(f"{ann_path}: not a COCO annotation file ({exc})") from exc
    intr = read_intrinsics(src / "intrinsics.json")
    by_image: dict[int, list[dict[str, Any]]] = {}
    for a in anns:
        by_image.setdefault(int(a["image_id"]), []).append(a)
    written = []
    for im in images:
        stem = Path(str(im["file_name"])).stem
        img = src / "images" / str(im["file_name"])
        dep = find_with_suffix(src / "depth", stem, DEPTH_SUFFIXES)
        if dep is None:
            raise SceneError(f"{ann_path}: no depth file for image {im['file_name']!r}")
        rgb = read_rgb(img)
        labels = []
        for i, a in enumerate(by_image.get(int(im["id"]), [])):
            x, y, w, h = (float(c) for c in a["bbox"])
            cat = cats.get(int(a.get("category_id", -1)), "fruit")
            labels.append(
                BoxLabel(
                    f"{cat}-{a.get('id', i)}",
                    (x, y, x + w - 1, y + h - 1),
                    None,
                    _polygon_mask(a.get("segmentation"), rgb.shape[:2]),
                )
            )
        category = lambda n: n.rsplit("-", 1)[0]  # noqa: E731
        written.append(_write(src, out, stem, crop, rgb, img, dep, intr, labels, fruit_labels, category))
    if not written:
        raise SceneError(f"{ann_path}: no images")
    return written
