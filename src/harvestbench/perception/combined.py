"""Both no-weights detectors, gated (`shape+color`, issue #30): every detection of the shape + depth
detector, and each colour detection that overlaps none of them (IoU under `overlap_iou`) and passes
three depth gates, which reject the colour detector's false detections on real images:

1. Liftable: depth readings (within `depth_range_m`) on at least `min_depth_share` of its mask (the
   shape detector's rule for a disc: a detection without readings cannot be lifted to 3D).
2. Fruit-sized in metres: its box's larger side x the median depth of its mask / fx lies within the
   crop's diameter range widened by `diameter_pad_m` on each side (the shape detector's rare pieces
   use the same 5-11 cm for 6-10 cm fruit).
3. In the canopy: readings on at least `min_ring_share` of the ring around it (from `ring` x to
   `ring` x its half-size, a circle about the box's centre): a blob against the sky is no fruit.

Without depth no colour detection passes, so the result is the shape detector's. Scores keep each
detector's scale (shape at least its `min_score`, colour in [0, 1]); lifting and matching do not read
them. The gates were set on the first 20 scenes of each synthetic suite and the four ak-fuji scenes
(docs/perception.md).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from harvestbench.perception.types import Detection, Detector, box_slices, iou


@dataclass(frozen=True)
class GateParams:
    diameter_range_m: tuple[float, float] = (0.06, 0.10)
    overlap_iou: float = 0.3  # a colour detection overlapping a shape one at this IoU is the same fruit
    depth_range_m: tuple[float, float] = (0.25, 6.0)  # a reading, as lifting counts one
    min_depth_share: float = 0.3
    diameter_pad_m: float = 0.01
    ring: tuple[float, float] = (1.15, 1.6)  # the ring's radii over the box's half-size
    min_ring_share: float = 0.15


class ShapeColorDetector:
    """Every shape detection, plus the colour detections that overlap none and pass the depth gates."""

    name = "shape+color"

    def __init__(self, shape: Detector, colour: Detector, fx: float, params: GateParams | None = None) -> None:
        self.shape, self.colour, self.fx = shape, colour, fx
        self.params = params or GateParams()

    def detect(self, rgb: np.ndarray, crop: str, depth: np.ndarray | None = None) -> list[Detection]:
        found = self.shape.detect(rgb, crop, depth)
        if depth is None:
            return found
        valid = readings(depth, self.params)
        extra = [
            d
            for d in self.colour.detect(rgb, crop, depth)
            if all(iou(d.bbox, e.bbox) < self.params.overlap_iou for e in found) and self.passes(d, depth, valid)
        ]
        return found + extra

    def passes(self, det: Detection, depth: np.ndarray, valid: np.ndarray) -> bool:
        """The three depth gates (module docstring) for one colour detection; `valid`: the readings."""
        p = self.params
        rows, cols = box_slices(det.bbox, depth.shape)
        box_valid, box_depth = valid[rows, cols], depth[rows, cols]
        mask = (
            np.ones(box_valid.shape, bool) if det.mask is None else det.mask[: box_valid.shape[0], : box_valid.shape[1]]
        )
        mask = np.pad(mask, ((0, box_valid.shape[0] - mask.shape[0]), (0, box_valid.shape[1] - mask.shape[1])))
        inside = box_valid & mask
        if not mask.any() or inside.sum() < p.min_depth_share * mask.sum():
            return False
        x0, y0, x1, y1 = det.bbox
        z = float(np.median(box_depth[inside]))
        diameter = (max(x1 - x0, y1 - y0) + 1) * z / self.fx
        d_lo, d_hi = p.diameter_range_m
        if not d_lo - p.diameter_pad_m <= diameter <= d_hi + p.diameter_pad_m:
            return False
        return _ring_share(valid, ((x0 + x1) / 2, (y0 + y1) / 2), (max(x1 - x0, y1 - y0) + 1) / 2, p.ring) >= (
            p.min_ring_share
        )


def readings(depth: np.ndarray, p: GateParams) -> np.ndarray:
    """Where the depth image has a reading: finite and within `depth_range_m` (as lifting counts one)."""
    lo, hi = p.depth_range_m
    with np.errstate(invalid="ignore"):
        out: np.ndarray = np.isfinite(depth) & (depth >= lo) & (depth <= hi)
    return out


def _ring_share(valid: np.ndarray, centre: tuple[float, float], half: float, ring: tuple[float, float]) -> float:
    """The share of the pixels between `ring[0]` and `ring[1]` x `half` from `centre` (inside the image)
    that have depth readings."""
    h, w = valid.shape
    cx, cy = centre
    r_in, r_out = ring[0] * half, ring[1] * half
    y0, y1 = max(0, int(cy - r_out)), min(h, int(cy + r_out) + 1)
    x0, x1 = max(0, int(cx - r_out)), min(w, int(cx + r_out) + 1)
    yy, xx = np.mgrid[y0:y1, x0:x1]
    dist = np.hypot(xx - cx, yy - cy)
    sel = (dist > r_in) & (dist <= r_out)
    n = int(sel.sum())
    return float(valid[y0:y1, x0:x1][sel].sum()) / n if n else 0.0
