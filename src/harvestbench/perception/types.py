"""Perception types: what a detector returns and what lifting adds."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Protocol

import numpy as np

from harvestbench.robot import Point

BBox = tuple[float, float, float, float]


@dataclass
class Detection:
    """One detected fruit: a pixel box, a score, and (after segmentation) a mask inside the box.

    `mask` covers the integer box `[y0:y1+1, x0:x1+1]` of `bbox` (see `box_slices`).
    """

    bbox: BBox
    score: float
    mask: np.ndarray | None = None
    center: Point | None = None
    radius_m: float | None = None
    dropped: str | None = None  # why lifting gave no centre

    @property
    def mask_area(self) -> int:
        return 0 if self.mask is None else int(np.count_nonzero(self.mask))

    def to_json(self) -> dict[str, object]:
        return {
            "bbox": [round(float(c), 1) for c in self.bbox],
            "score": round(float(self.score), 4),
            "mask_area": self.mask_area,
            "center": None if self.center is None else [round(float(c), 4) for c in self.center],
            "radius_m": None if self.radius_m is None else round(self.radius_m, 4),
            "dropped": self.dropped,
        }


def box_slices(bbox: BBox, shape: tuple[int, ...]) -> tuple[slice, slice]:
    """Row and column slices of an image covering `bbox` (inclusive pixel box), clipped."""
    h, w = shape[:2]
    x0, y0 = max(int(np.floor(bbox[0])), 0), max(int(np.floor(bbox[1])), 0)
    x1, y1 = min(int(np.ceil(bbox[2])), w - 1), min(int(np.ceil(bbox[3])), h - 1)
    return slice(y0, max(y1 + 1, y0)), slice(x0, max(x1 + 1, x0))


class Detector(Protocol):
    name: str

    def detect(self, rgb: np.ndarray, crop: str, depth: np.ndarray | None = None) -> list[Detection]:
        """Boxes (and, for detectors that have them, masks) of the fruit in an RGB image; `depth`
        (metres, NaN = no reading, aligned with the image) is used by detectors that can."""
        ...


class Segmenter(Protocol):
    name: str

    def segment(self, rgb: np.ndarray, crop: str, detections: list[Detection]) -> list[Detection]:
        """The same detections with `mask` set (a boolean array over each box)."""
        ...


def iou(a: BBox, b: BBox) -> float:
    """IoU of two inclusive pixel boxes."""
    ix = min(a[2], b[2]) - max(a[0], b[0]) + 1
    iy = min(a[3], b[3]) - max(a[1], b[1]) + 1
    if ix <= 0 or iy <= 0:
        return 0.0
    inter = ix * iy
    area_a = (a[2] - a[0] + 1) * (a[3] - a[1] + 1)
    area_b = (b[2] - b[0] + 1) * (b[3] - b[1] + 1)
    return float(inter / (area_a + area_b - inter))


def nms(boxes: np.ndarray, scores: np.ndarray, iou_threshold: float) -> list[int]:
    """Greedy non-maximum suppression over an (n, 4) array of inclusive boxes; indices kept, best score
    first (stable order). Vectorised per kept box, each IoU with the float64 operations of `iou`."""
    order = np.argsort(-scores, kind="stable")
    b = np.asarray(boxes, np.float64)[order]
    x0, y0, x1, y1 = (np.ascontiguousarray(b[:, c]) for c in range(4))
    area = (x1 - x0 + 1) * (y1 - y0 + 1)
    alive = np.ones(len(order), bool)
    keep: list[int] = []
    for i in range(len(order)):
        if not alive[i]:
            continue
        keep.append(int(order[i]))
        rest = np.flatnonzero(alive[i + 1 :]) + (i + 1)
        ix = np.minimum(x1[i], x1[rest]) - np.maximum(x0[i], x0[rest]) + 1
        iy = np.minimum(y1[i], y1[rest]) - np.maximum(y0[i], y0[rest]) + 1
        inter = ix * iy
        overlap = np.where((ix <= 0) | (iy <= 0), 0.0, inter / (area[i] + area[rest] - inter))
        alive[rest[overlap > iou_threshold]] = False
    return keep
