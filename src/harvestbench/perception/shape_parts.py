"""Colour rarity and the visible part of a disc, for the shape detector (`shape.py`).

Colour rarity: the image's own Lab histogram (32 bins a channel, smoothed by one bin); a fruit's
colour is rare in its scene, a leaf's is the commonest. No hue rule: any colour can be rare.

Visible part: a disc partly hidden by a nearer leaf. Its pixels of rare colour are the fruit's
visible part; when they are a fraction (`part_share`) of the disc and enough of the other disc
pixels stand in front of them (`part_front` x the radius nearer, on at least `part_occluded` of
those with readings), the detection's box and mask become the part's (its largest connected
piece), as the ground truth of a partly hidden fruit is the box of what can be seen.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

import numpy as np

if TYPE_CHECKING:
    from harvestbench.perception.shape import ShapeParams

_BINS = 32


def _colour_bins(lab: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Bin indices (L over 0-100, a and b over -128..127, `_BINS` bins each) of a Lab image."""
    q_l = np.clip(lab[..., 0] * (_BINS / 100.0), 0, _BINS - 1).astype(np.intp)
    q_a = np.clip((lab[..., 1] + 128.0) * (_BINS / 256.0), 0, _BINS - 1).astype(np.intp)
    q_b = np.clip((lab[..., 2] + 128.0) * (_BINS / 256.0), 0, _BINS - 1).astype(np.intp)
    return q_l, q_a, q_b


def colour_density(lab: np.ndarray) -> np.ndarray:
    """The image's colour histogram (share of pixels per Lab bin, smoothed by one bin)."""
    from scipy.ndimage import gaussian_filter

    q = _colour_bins(lab[::2, ::2])
    hist = np.zeros((_BINS, _BINS, _BINS), np.float64)
    np.add.at(hist, (q[0].ravel(), q[1].ravel(), q[2].ravel()), 1.0)
    out: np.ndarray = gaussian_filter(hist, 1.0, mode="constant") / q[0].size
    return out.astype(np.float32)


def lookup(dens: np.ndarray, lab: np.ndarray) -> np.ndarray:
    q = _colour_bins(lab)
    out: np.ndarray = dens[q[0], q[1], q[2]]
    return out


def visible_part(
    parts: tuple[np.ndarray, np.ndarray, np.ndarray], x: float, y: float, r: float, f: float, p: ShapeParams
) -> tuple[tuple[float, float, float, float], np.ndarray] | None:
    """(box, mask) in the image of the visible part of the disc (x, y, r at work scale), or None to keep
    the disc. `parts` = (per-pixel colour density, depth with NaN holes, metres per work pixel)."""
    import cv2

    dens, dep, m_per_px = parts
    hh, ww = dens.shape
    x0, x1 = max(int(x - 1.2 * r), 0), min(int(x + 1.2 * r) + 1, ww)
    y0, y1 = max(int(y - 1.2 * r), 0), min(int(y + 1.2 * r) + 1, hh)
    yy, xx = np.mgrid[y0:y1, x0:x1]
    inside = (xx - x) ** 2 + (yy - y) ** 2 <= (1.1 * r) ** 2
    rare = inside & (dens[y0:y1, x0:x1] < p.part_rare)
    share = rare.sum() / max(inside.sum(), 1)
    if not p.part_share[0] <= share <= p.part_share[1]:
        return None
    d = dep[y0:y1, x0:x1]
    d_part = d[rare & np.isfinite(d)]
    others = d[inside & ~rare & np.isfinite(d)]
    if d_part.size < 3 or others.size < 3:
        return None
    radius_m = r * float(m_per_px[int(min(y, hh - 1)), int(min(x, ww - 1))])
    front = others < float(np.median(d_part)) - p.part_front * radius_m
    if front.mean() < p.part_occluded:
        return None
    _n, lbl, st, _ = cv2.connectedComponentsWithStats(rare.astype(np.uint8), connectivity=8)
    k = 1 + int(np.argmax(st[1:, cv2.CC_STAT_AREA]))
    bx, by, bw, bh = (int(v) for v in st[k, :4])
    box = (
        (x0 + bx) * f,
        (y0 + by) * f,
        (x0 + bx + bw) * f - 1,
        (y0 + by + bh) * f - 1,
    )
    piece = lbl[by : by + bh, bx : bx + bw] == k
    return box, piece  # the mask at work scale: the caller fits it to the box's pixels
