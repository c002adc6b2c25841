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

Two more rules (the second round of issue #30, set on tuning scenes only: docs/perception.md):

4. Two estimates of one fruit: a colour detection (strict, then pale: rule 5) that passes the gates
   and overlaps exactly one detection kept so far (a shape one, or a gated colour one that overlaps
   none; IoU at least `overlap_iou`) moves that detection's box `blend` of the way to its own (the
   first such, by score; its mask becomes the detection's mask). A strict colour detection so moves
   only shape detections, a pale one either. The shape detector's disc is often too small (it lay on
   a highlight or inside a blush), the colour blob's circle too large (fruit-coloured pixels of the
   background at its edge), a strict blob too small where a pale one holds the fruit's paler side;
   their mean is nearer the visible fruit's box than either.
5. Pale fruit: the colour rule with its saturation floor x `pale_saturation` (`color.color_mask`) gives
   a third source; a pale blob that overlaps no detection above, passes the depth gates and whose
   mean colour is rare in the image (under `pale_max_share` of the image's pixels, every
   `pale_step`-th, lie within `pale_distance` of it in Lab) is added: leaves and bark are the
   commonest colours of a canopy, a fruit's is rare (the shape detector's rarity cue).

Without depth no colour detection passes, so the result is the shape detector's. Scores keep each
detector's scale (shape at least its `min_score`, colour in [0, 1]); lifting and matching do not read
them.
"""

from __future__ import annotations

from dataclasses import dataclass, replace

import numpy as np

from harvestbench.perception.color import ColorDetector, color_masks, gray_world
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
    blend: float = 0.5  # rule 4: the share of the way a shape box moves to its colour box; 0 = off
    pale_saturation: float = 0.76  # the pale source: the saturation floor x this (apple 105 -> 80); 0 = off
    pale_max_share: float = 0.002  # share of the image's pixels within pale_distance of its mean colour
    pale_distance: float = 8.0  # Lab units (OpenCV's 8-bit Lab of the white-balanced image)
    pale_step: int = 7  # every pale_step-th pixel is counted


class ShapeColorDetector:
    """Every shape detection and every colour detection that overlaps none and passes the depth gates
    (each box moved halfway to a gated colour or pale blob overlapping it alone), and rare pale blobs."""

    name = "shape+color"

    def __init__(self, shape: Detector, colour: ColorDetector, fx: float, params: GateParams | None = None) -> None:
        self.shape, self.colour, self.fx = shape, colour, fx
        self.params = params or GateParams()
        self.pale = ColorDetector(fx, replace(colour.params, saturation_scale=self.params.pale_saturation))

    def detect(self, rgb: np.ndarray, crop: str, depth: np.ndarray | None = None) -> list[Detection]:
        found = self.shape.detect(rgb, crop, depth)
        if depth is None:
            return found
        p = self.params
        valid = readings(depth, p)
        balanced = gray_world(rgb)
        scales = (self.colour.params.saturation_scale,) + ((p.pale_saturation,) if p.pale_saturation > 0 else ())
        masks = color_masks(balanced, crop, scales)
        colour = [d for d in self.colour.detect_mask(*masks[0]) if self.passes(d, depth, valid)]
        # kept: the shape detections, then the gated colour ones that overlap none
        base = found + [d for d in colour if not any(iou(d.bbox, e.bbox) >= p.overlap_iou for e in found)]
        out = self._blend(base, colour, base, depth.shape)
        if len(masks) > 1:
            pale = [d for d in self.pale.detect_mask(*masks[1]) if self.passes(d, depth, valid)]
            out = self._blend(base, pale, out, depth.shape)
            out += self._pale(pale, out, balanced)
        return out

    def _blend(
        self, base: list[Detection], blobs: list[Detection], out: list[Detection], image: tuple[int, ...]
    ) -> list[Detection]:
        """`out` (`base`, some moved) with each detection of `base` not yet moved moved by the first of
        `blobs` (gated) that overlaps it and no other of `base` (rule 4 of the module docstring)."""
        p = self.params
        out = list(out)
        for d in blobs if p.blend > 0 else []:
            near = [k for k, e in enumerate(base) if iou(d.bbox, e.bbox) >= p.overlap_iou]
            k = near[0] if len(near) == 1 else -1
            if k >= 0 and out[k] is base[k] and d is not base[k]:
                out[k] = blended(base[k], d, p.blend, image)
        return out

    def _pale(self, pale: list[Detection], kept: list[Detection], balanced: np.ndarray) -> list[Detection]:
        """The gated pale blobs that overlap no kept detection and have a rare colour (rule 5 of the
        module docstring)."""
        p = self.params
        free = [d for d in pale if all(iou(d.bbox, e.bbox) < p.overlap_iou for e in kept)]
        if not free:
            return []
        import cv2

        lab = cv2.cvtColor(balanced, cv2.COLOR_RGB2LAB)
        samples = lab.reshape(-1, 3)[:: p.pale_step].astype(np.float32)
        return [d for d in free if colour_share(d, lab, samples, p.pale_distance) < p.pale_max_share]

    def passes(self, det: Detection, depth: np.ndarray, valid: np.ndarray) -> bool:
        """The three depth gates (module docstring) for one colour detection; `valid`: the readings."""
        p = self.params
        rows, cols = box_slices(det.bbox, depth.shape)
        box_valid, box_depth = valid[rows, cols], depth[rows, cols]
        mask = _mask_in_box(det, depth.shape)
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


def blended(shape: Detection, colour: Detection, share: float, image: tuple[int, ...]) -> Detection:
    """The shape detection with its box moved `share` of the way to the colour detection's (rule 4 of
    the module docstring), the colour mask placed in the new box (clipped to the image)."""
    bbox = tuple(a + share * (b - a) for a, b in zip(shape.bbox, colour.bbox, strict=True))
    rows, cols = box_slices(bbox, image)  # type: ignore[arg-type]
    src_rows, src_cols = box_slices(colour.bbox, image)
    mask = np.zeros((rows.stop - rows.start, cols.stop - cols.start), bool)
    y0, y1 = max(rows.start, src_rows.start), min(rows.stop, src_rows.stop)
    x0, x1 = max(cols.start, src_cols.start), min(cols.stop, src_cols.stop)
    if y0 < y1 and x0 < x1:
        mask[y0 - rows.start : y1 - rows.start, x0 - cols.start : x1 - cols.start] = _mask_in_box(colour, image)[
            y0 - src_rows.start : y1 - src_rows.start, x0 - src_cols.start : x1 - src_cols.start
        ]
    return Detection(bbox, shape.score, mask=mask)  # type: ignore[arg-type]


def colour_share(det: Detection, lab: np.ndarray, samples: np.ndarray, distance: float) -> float:
    """The share of `samples` (Lab pixels of the image) within `distance` of the mean Lab colour of the
    detection's mask in `lab` (the image's 8-bit Lab)."""
    rows, cols = box_slices(det.bbox, lab.shape)
    mean = lab[rows, cols][_mask_in_box(det, lab.shape)].mean(axis=0, dtype=np.float64).astype(np.float32)
    return float(np.count_nonzero(np.square(samples - mean).sum(axis=1) < distance * distance)) / len(samples)


def _mask_in_box(det: Detection, shape: tuple[int, ...]) -> np.ndarray:
    """The detection's mask over its clipped box (`box_slices`), the whole box when it has none."""
    rows, cols = box_slices(det.bbox, shape)
    h, w = rows.stop - rows.start, cols.stop - cols.start
    if det.mask is None:
        return np.ones((h, w), bool)
    mask = det.mask[:h, :w]
    return np.pad(mask, ((0, h - mask.shape[0]), (0, w - mask.shape[1])))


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
