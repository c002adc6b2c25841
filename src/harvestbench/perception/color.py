"""The no-weights baseline: fruit found by colour, separated and filtered by shape.

1. Colour: a per-crop rule in HSV (apples: red, or yellow-green to orange with high saturation;
   citrus: orange to yellow-green with high saturation) gives a fruit-colour mask, cleaned
   by a small opening.
2. Size prior: the expected fruit diameter in pixels, fx * diameter / depth over the crop's
   diameter range and the dataset's depth prior.
3. Shape: each connected blob is split at the peaks of its distance transform (watershed), so
   touching fruit separate; pieces are kept when their area, fill of the box and elongation fit
   a partly hidden sphere of the expected size.
4. Score: mean colour strength x roundness, in [0, 1].
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from harvestbench.crops import crop_profile
from harvestbench.perception.types import Detection
from harvestbench.scene import DEPTH_PRIOR_M


@dataclass(frozen=True)
class ColorParams:
    depth_prior_m: tuple[float, float] = DEPTH_PRIOR_M
    diameter_range_m: tuple[float, float] = (0.06, 0.10)
    min_area_fraction: float = 0.3  # of the smallest expected disc: fruit can be mostly hidden
    max_area_fraction: float = 1.6  # of the largest expected disc
    min_fill: float = 0.40  # blob area / box area (a disc fills 0.785)
    max_elongation: float = 2.6
    open_px: int = 1
    close_fraction: float = 0.12  # closing radius, as a fraction of the smallest expected diameter
    min_score: float = 0.2
    circle_box: bool = True  # box = the blob's enclosing circle, not its pixels
    saturation_scale: float = 1.0  # x the crop rule's saturation floor (`color_mask`)


def color_mask(rgb: np.ndarray, crop: str, saturation_scale: float = 1.0) -> tuple[np.ndarray, np.ndarray]:
    """(fruit-colour mask, colour strength in [0, 1]) of an RGB uint8 image; `saturation_scale` multiplies
    the crop rule's saturation floor (below 1: paler fruit pass too)."""
    return color_masks(gray_world(rgb), crop, (saturation_scale,))[0]


def color_masks(
    balanced: np.ndarray, crop: str, saturation_scales: tuple[float, ...]
) -> list[tuple[np.ndarray, np.ndarray]]:
    """`color_mask` of an image already white-balanced by `gray_world`, once per saturation scale (one
    colour conversion for all)."""
    import cv2

    hsv = cv2.cvtColor(balanced, cv2.COLOR_RGB2HSV)
    h = hsv[..., 0].astype(np.int16)
    s = hsv[..., 1].astype(np.float32)
    v = hsv[..., 2].astype(np.float32)
    rule = crop_profile(crop).color  # an unknown crop is an error, never another crop's rule
    hue_ok = np.zeros(h.shape, bool)
    for lo, hi in rule.hues:
        hue_ok |= (h >= lo) & (h <= hi)
    lit = np.zeros(h.shape, bool)
    for lo, hi in rule.highlight_hues:  # sunlit skin: highlights keep the hue at lower saturation
        lit |= (h >= lo) & (h <= hi)
    lit &= (s >= 55) & (v >= 120)
    out = []
    for scale in saturation_scales:
        s_min = rule.s_min * scale
        mask = hue_ok & (s >= s_min) & (v >= 40)
        if rule.highlight_hues:
            mask |= lit
        strength = np.clip((s - s_min) / (255.0 - s_min), 0, 1) * 0.5 + np.clip(v / 200.0, 0, 1) * 0.5
        out.append((mask, strength.astype(np.float32)))
    return out


def gray_world(rgb: np.ndarray) -> np.ndarray:
    """Colour-cast removal: scale each channel so its mean equals the mean grey (dusk, tinted light).

    The means skip blue-dominant pixels (clear sky), which would otherwise push every scene
    with a blue sky towards red.
    """
    px = rgb.reshape(-1, 3)[::7]
    keep = ~((px[:, 2] > px[:, 0]) & (px[:, 2] > px[:, 1]))
    if np.count_nonzero(keep) > 0.1 * px.shape[0]:
        px = px[keep]
    means = px.mean(axis=0).astype(np.float32) + 1e-3
    gain = means.mean() / means
    out: np.ndarray = np.clip(rgb.astype(np.float32) * gain, 0, 255).astype(np.uint8)
    return out


def expected_diameter_px(fx: float, params: ColorParams) -> tuple[float, float]:
    d_lo, d_hi = params.diameter_range_m
    z_lo, z_hi = params.depth_prior_m
    return fx * d_lo / z_hi, fx * d_hi / z_lo


class ColorDetector:
    """Colour and shape cues; boxes with masks, no weights."""

    name = "color"

    def __init__(self, fx: float, params: ColorParams | None = None) -> None:
        self.fx = fx
        self.params = params or ColorParams()

    def detect(self, rgb: np.ndarray, crop: str, depth: np.ndarray | None = None) -> list[Detection]:
        """Colour blobs; `depth` is not used (the size prior is the dataset's depth range)."""
        return self.detect_mask(*color_mask(rgb, crop, self.params.saturation_scale))

    def detect_mask(self, mask: np.ndarray, strength: np.ndarray) -> list[Detection]:
        """The blobs of a fruit-colour mask (`color_mask`'s result for this detector's saturation scale)."""
        import cv2

        p = self.params
        dmin, dmax = expected_diameter_px(self.fx, p)
        k_open = np.ones((2 * p.open_px + 1, 2 * p.open_px + 1), np.uint8)
        c = max(p.open_px, round(p.close_fraction * dmin))
        k_close = cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (2 * c + 1, 2 * c + 1))
        m8 = cv2.morphologyEx(mask.astype(np.uint8), cv2.MORPH_OPEN, k_open)
        mask = cv2.morphologyEx(m8, cv2.MORPH_CLOSE, k_close).astype(bool)
        area_lo = p.min_area_fraction * np.pi * dmin * dmin / 4
        area_hi = p.max_area_fraction * np.pi * dmax * dmax / 4
        n, labels, stats, _ = cv2.connectedComponentsWithStats(mask.astype(np.uint8), connectivity=8)
        out: list[Detection] = []
        for k in range(1, n):
            x, y, w, h, area = (int(c) for c in stats[k])
            if area < area_lo:
                continue
            blob = labels[y : y + h, x : x + w] == k
            pieces = [(blob, x, y)] if area <= area_hi and max(w, h) <= 1.3 * dmax else []
            if not pieces:
                pieces = _split(blob, x, y, dmin)
            for piece, px, py in pieces:
                det = self._accept(piece, px, py, strength, area_lo, area_hi, dmax)
                if det is not None:
                    out.append(det)
        out = [d for d in out if d.score >= p.min_score]
        out.sort(key=lambda d: -d.score)
        return out

    def _accept(
        self,
        piece: np.ndarray,
        x: int,
        y: int,
        strength: np.ndarray,
        area_lo: float,
        area_hi: float,
        dmax: float,
    ) -> Detection | None:
        ys, xs = np.nonzero(piece)
        if ys.size < area_lo or ys.size > area_hi:
            return None
        y0, y1, x0, x1 = int(ys.min()), int(ys.max()), int(xs.min()), int(xs.max())
        w, h = x1 - x0 + 1, y1 - y0 + 1
        if max(w, h) > 1.3 * dmax:
            return None
        fill = ys.size / (w * h)
        elong = max(w, h) / max(min(w, h), 1)
        if fill < self.params.min_fill or elong > self.params.max_elongation:
            return None
        sub = piece[y0 : y1 + 1, x0 : x1 + 1]
        colour = float(strength[y + y0 : y + y1 + 1, x + x0 : x + x1 + 1][sub].mean())
        roundness = min(fill / 0.785, 1.0) / max(1.0, elong) ** 0.5
        score = float(np.clip(colour * roundness, 0, 1))
        if self.params.circle_box:
            return self._circle_detection(sub, x + x0, y + y0, strength.shape, dmax, score)
        box = (float(x + x0), float(y + y0), float(x + x1), float(y + y1))
        return Detection(box, score, mask=sub.copy())

    def _circle_detection(
        self, sub: np.ndarray, gx: int, gy: int, shape: tuple[int, ...], dmax: float, score: float
    ) -> Detection:
        """The box of the blob's enclosing circle (the fruit's disc when highlights or a leaf hide part of
        it), with the mask placed inside it."""
        import cv2

        ys, xs = np.nonzero(sub)
        (cx, cy), r = cv2.minEnclosingCircle(np.column_stack([xs, ys]).astype(np.float32))
        r = min(r, dmax / 2)
        h, w = shape[:2]
        bx0, by0 = max(int(np.floor(gx + cx - r)), 0), max(int(np.floor(gy + cy - r)), 0)
        bx1, by1 = min(int(np.ceil(gx + cx + r)), w - 1), min(int(np.ceil(gy + cy + r)), h - 1)
        bx0, by0 = min(bx0, gx), min(by0, gy)
        bx1, by1 = max(bx1, gx + sub.shape[1] - 1), max(by1, gy + sub.shape[0] - 1)
        mask = np.zeros((by1 - by0 + 1, bx1 - bx0 + 1), bool)
        mask[gy - by0 : gy - by0 + sub.shape[0], gx - bx0 : gx - bx0 + sub.shape[1]] = sub
        return Detection((float(bx0), float(by0), float(bx1), float(by1)), score, mask=mask)


def _split(blob: np.ndarray, x: int, y: int, dmin: float) -> list[tuple[np.ndarray, int, int]]:
    """Split a blob at the peaks of its distance transform (marker watershed)."""
    import cv2

    padded = np.pad(blob, 1).astype(np.uint8)
    dist = cv2.distanceTransform(padded, cv2.DIST_L2, 3)
    r = max(round(0.35 * dmin), 1)
    peaks = (dist >= cv2.dilate(dist, np.ones((2 * r + 1, 2 * r + 1), np.uint8))) & (dist >= max(0.25 * dmin, 1.0))
    n, markers = cv2.connectedComponents(peaks.astype(np.uint8))
    if n <= 2:
        return [(blob, x, y)]
    markers = markers.astype(np.int32)
    markers[padded == 0] = n  # background marker
    img = cv2.cvtColor((255 - np.clip(dist * 10, 0, 255)).astype(np.uint8), cv2.COLOR_GRAY2BGR)
    cv2.watershed(img, markers)
    out = []
    for k in range(1, n):
        piece = (markers == k)[1:-1, 1:-1]
        if piece.any():
            out.append((piece, x, y))
    return out
