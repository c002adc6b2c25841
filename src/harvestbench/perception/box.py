"""The no-weights segmenter: the fruit-colour mask inside each box (the whole box when empty)."""

from __future__ import annotations

import numpy as np

from harvestbench.perception.color import color_mask
from harvestbench.perception.types import Detection, box_slices


class BoxSegmenter:
    name = "box"

    def __init__(self, min_fraction: float = 0.1) -> None:
        self.min_fraction = min_fraction

    def segment(self, rgb: np.ndarray, crop: str, detections: list[Detection]) -> list[Detection]:
        if all(d.mask is not None for d in detections):
            return list(detections)
        mask, _ = color_mask(rgb, crop)
        out = []
        for det in detections:
            if det.mask is not None:  # the colour detector's own mask is already the colour mask
                out.append(det)
                continue
            rows, cols = box_slices(det.bbox, rgb.shape)
            m = mask[rows, cols]
            if m.mean() < self.min_fraction if m.size else True:
                m = np.ones((rows.stop - rows.start, cols.stop - cols.start), bool)
            out.append(Detection(det.bbox, det.score, mask=m.copy()))
        return out
