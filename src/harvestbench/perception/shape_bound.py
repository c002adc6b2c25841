"""Pieces of the shape score at one radius (`shape_score.radius_peaks`, issue #30): an upper bound of
the size factor over the image from a table, the exact size factor at chosen pixels, and the
local-maximum test among the pixels that reach `min_score`.

Each is exact where the score needs it: the size bound is never under the factor, the size factor at
chosen pixels is the whole-image formula's float32 operations on those pixels, and the local maxima
are those of the score map dilated by the box (`tests/test_shape_parts_exact.py`).
"""

from __future__ import annotations

import numpy as np


class SizeBound:
    """An upper bound of the size factor exp(-0.5 (dev / sigma)^2), dev = max(|log r - log_mid| - spread, 0),
    over the image at a radius, from a 256-entry table: `log_mid` quantised once into 256 bins; each
    bin's entry is the factor at the point of the bin, widened by one bin either side (against rounding
    of the quantisation), nearest log r, with the largest spread, raised by 1e-5 (float32 rounding)."""

    def __init__(self, log_mid: np.ndarray, spread: np.ndarray, sigma: float) -> None:
        self.lo = float(log_mid.min())
        self.step = max(float(log_mid.max()) - self.lo, 1e-6) / 255.0
        q = np.floor((log_mid.astype(np.float64) - self.lo) / self.step)
        self.q = np.clip(q, 0, 255).astype(np.uint8)
        self.spread = float(spread.max())
        self.sigma = sigma

    def table(self, r: float) -> np.ndarray:
        j = np.arange(256, dtype=np.float64)
        lo, hi = self.lo + (j - 1) * self.step, self.lo + (j + 2) * self.step
        log_r = float(np.log(r))
        dist = np.maximum(np.maximum(lo - log_r, log_r - hi), 0.0)
        dev = np.maximum(dist - self.spread - 1e-5, 0.0)
        out: np.ndarray = (np.exp(-0.5 * (dev / self.sigma) ** 2) * (1 + 1e-5)).astype(np.float32)
        return out

    def __call__(self, r: float) -> np.ndarray:
        """The bound at every pixel (float32, the image's shape)."""
        import cv2

        out: np.ndarray = cv2.LUT(self.q, self.table(r))
        return out


def size_at(log_mid: np.ndarray, spread: np.ndarray, idx: np.ndarray, r: float, sigma: float) -> np.ndarray:
    """The size factor at the flat pixel indices `idx`, with the float32 operations of the whole-image
    formula: dev = max(|log r - log_mid| - spread, 0), exp(-0.5 (dev / sigma)^2)."""
    sz = np.subtract(np.float32(np.log(r)), log_mid.reshape(-1).take(idx))
    np.abs(sz, out=sz)
    np.subtract(sz, spread.reshape(-1).take(idx), out=sz)
    np.maximum(sz, 0, out=sz)
    np.divide(sz, sigma, out=sz)
    np.square(sz, out=sz)
    np.multiply(sz, -0.5, out=sz)
    np.exp(sz, out=sz)
    out: np.ndarray = sz
    return out


def local_maxima(ys: np.ndarray, xs: np.ndarray, s: np.ndarray, half: int) -> np.ndarray:
    """Which of the pixels (row-major, so `ys` ascending) no other of them within `half` rows and columns
    outscores: s >= the score map dilated by a box of 2 x half + 1 at each, where the map holds these
    pixels' scores and, elsewhere, scores that cannot beat them (under `min_score`, which every one of
    these reaches). Each chunk of pixels is compared with the pixels of the rows it can reach."""
    peak = np.ones(s.size, bool)
    for i in range(0, s.size, 128):
        sl = slice(i, min(i + 128, s.size))
        lo = int(np.searchsorted(ys, ys[sl.start] - half, "left"))
        hi = int(np.searchsorted(ys, ys[sl.stop - 1] + half, "right"))
        y, x, v = ys[lo:hi], xs[lo:hi], s[lo:hi]
        near = (np.abs(ys[sl, None] - y[None, :]) <= half) & (np.abs(xs[sl, None] - x[None, :]) <= half)
        peak[sl] = ~(near & (v[None, :] > s[sl, None])).any(axis=1)
    return peak
