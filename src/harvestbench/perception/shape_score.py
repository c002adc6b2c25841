"""The shape detector's score at one disc radius, and its local maxima (`shape.py`, steps 1-5).

The score is a product: disc contrast x size agreement x colour rarity x depth cues x colour bonus.
The factors after the first two are at most 1 (rarity), `depth_gain_max` (depth) and 1 +
`colour_bonus` (colour), so a pixel whose contrast x size times those bounds stays under
`min_score` cannot be a candidate; the later factors are computed only at the other pixels, with the
same float operations as on the whole image, so every score that can reach `min_score` is the same
number. The size factor enters that first bound through a table bound (`shape_bound.SizeBound`)
and is computed exactly only at the pixels kept. A local maximum needs only the pixels reaching
`min_score`: one under it never beats one above it, so the maxima are taken among those alone
(`shape_bound.local_maxima`). Box means come from OpenCV's box filter and are computed once per
half-size (radii of the ladder share half-sizes), not once per use.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Protocol

import numpy as np

from harvestbench.perception.shape_bound import SizeBound, local_maxima, size_at
from harvestbench.perception.shape_parts import lookup

# Bounds are compared with this margin below `min_score`, so float rounding never drops a candidate.
_BOUND_MARGIN = 1.0 - 1e-4
_GATHER_SHARE = 5  # integral-image box means at under 1 / this of the pixels, else the box filter
_DENSE = 10  # see ScoreInputs.dense
_SPREAD_CUT = 8  # about how many times fewer pixels the bound keeps with the spread (synthetic, ak-fuji)
_ROWS = 48  # rows per block of the elementwise contrast (a block's arrays fit the L2 cache)


class ScoreParams(Protocol):
    """What the score reads (the fields of `shape.ShapeParams` of the same names)."""

    @property
    def inner(self) -> float: ...
    @property
    def outer(self) -> float: ...
    @property
    def smooth(self) -> float: ...
    @property
    def size_sigma(self) -> float: ...
    @property
    def colour_bonus(self) -> float: ...
    @property
    def ring_weight(self) -> float: ...
    @property
    def dome_m(self) -> float: ...
    @property
    def dome_sigma(self) -> float: ...
    @property
    def dome_floor(self) -> float: ...
    @property
    def step_range(self) -> tuple[float, float]: ...
    @property
    def step_off(self) -> float: ...
    @property
    def sky_ring_gain(self) -> float: ...
    @property
    def no_depth_gain(self) -> float: ...
    @property
    def split_depth_cues(self) -> bool: ...
    @property
    def hole_gain(self) -> float: ...
    @property
    def min_score(self) -> float: ...
    @property
    def rarity_ref(self) -> float: ...
    @property
    def rarity_exp(self) -> float: ...


def box_mean(img: np.ndarray, half: int) -> np.ndarray:
    import cv2

    k = 2 * half + 1
    out: np.ndarray = cv2.boxFilter(img, -1, (k, k), normalize=True, borderType=cv2.BORDER_REFLECT)
    return out


@dataclass
class BoxCache:
    """Box means of the planes of one image (a list of 2-D float32 arrays) by half-size, each computed
    once; `forget_below` frees the small ones (the radii grow, so a half-size under the current disc's
    smallest is not read again)."""

    planes: list[np.ndarray]
    means: dict[int, list[np.ndarray]] = field(default_factory=dict)

    def __call__(self, half: int) -> list[np.ndarray]:
        if half not in self.means:
            self.means[half] = [box_mean(a, half) for a in self.planes]
        return self.means[half]

    def forget_below(self, half: int) -> None:
        for k in [k for k in self.means if k < half]:
            del self.means[k]


class BoxSums:
    """Box means of one float32 image at chosen pixels, from an integral image: the same numbers as
    `box_mean` (OpenCV's box filter sums in float64, exactly for these values, then scales by 1 / k^2
    and rounds to float32; so does this), for the few pixels a score needs.

    Exact for values that are integers, or multiples of 2^-26 (every float32 of magnitude at least
    0.125, and 0), while the sums stay within float64's (or, scaled to integers, int64's) exact range;
    where they would not, or for many pixels at once, the box filter itself is read at the pixels."""

    def __init__(self, img: np.ndarray, pad: int) -> None:
        self.img, self.pad = img, pad
        self.fallback = BoxCache([img])
        self._sums: tuple[np.ndarray | None, float, float, float] | None = None  # built at the first use

    def _integral(self) -> tuple[np.ndarray | None, float, float, float]:
        """(integral image or None where not exact, the sums' unit, every value's unit, largest value)."""
        import cv2

        if self._sums is None:
            img, pad = self.img, self.pad
            padded = cv2.copyMakeBorder(img, pad, pad, pad, pad, cv2.BORDER_REFLECT)
            top = float(np.abs(padded).max(initial=0.0))
            whole = bool(np.all(img == np.round(img)))
            unit = 1.0 if whole else 2.0**-26  # every value is a multiple of this
            fine = whole or bool(np.all((img == 0) | (np.abs(img) >= 0.125)))
            total = top * padded.size / unit  # bounds every partial sum, in units
            sums, step = None, 1.0  # the sums' unit: 1 in float64, `unit` when scaled to int64
            if fine and total < 2.0**53:
                sums = cv2.integral(padded, sdepth=cv2.CV_64F)
            elif fine and total < 2.0**62:
                step = unit
                q = (padded.astype(np.float64) / unit).astype(np.int64)
                sums = np.zeros((q.shape[0] + 1, q.shape[1] + 1), np.int64)
                np.cumsum(np.cumsum(q, axis=0), axis=1, out=sums[1:, 1:])
            self._sums = (sums, step, unit, top)
        return self._sums

    def mean(self, half: int, ys: np.ndarray, xs: np.ndarray) -> np.ndarray:
        if _GATHER_SHARE * ys.size <= self.img.size and half <= self.pad:
            s, step, unit, top = self._integral()
            k = 2 * half + 1
            if s is not None and top * k * k / unit < 2.0**53:
                w1 = s.shape[1]  # flat indices into the integral image: the corners are offsets of one base
                base = (ys + (self.pad - half)) * w1 + (xs + (self.pad - half))
                k1 = k * w1
                flat = s.reshape(-1)
                box = flat.take(base + (k1 + k)) - flat.take(base + k) - flat.take(base + k1) + flat.take(base)
                if box.dtype != np.float64 or step != 1.0:  # int64 sums in units of `step`
                    box = box.astype(np.float64) * step
                out: np.ndarray = (box * (1.0 / (k * k))).astype(np.float32)
                return out
        full: np.ndarray = self.fallback(half)[0][ys, xs]  # the box filter, read at the pixels
        return full

    @property
    def sums(self) -> np.ndarray | None:
        """The integral image (None where the sums would not be exact)."""
        return self._integral()[0]


@dataclass
class ScoreInputs:
    """One image at work scale, as the score reads it: the planes of Lab (box caches) and of its square
    (box sums), the colour histogram (or None: rarity off), the fruit-colour mask, the size prior (log
    of the mid expected radius and the half-width of the range, per pixel, and the size factor's bound
    from them), and with depth the readings (depth with 0 in holes and the validity map, as box sums;
    the hole-filled depth; the focal length in work pixels)."""

    lab: BoxCache
    lab2: list[BoxSums]
    dens: np.ndarray | None
    fruit: BoxCache
    log_mid: np.ndarray
    spread: np.ndarray
    size_bound: SizeBound
    depth: tuple[BoxSums, BoxSums, np.ndarray, float] | None  # (dz x valid, valid, filled depth, fxw)
    # whether the whole-image bound also divides by the lightness ring spread (two more box filters a
    # half-size, fewer pixels to score): set while the previous radius's bound kept over 1 / _DENSE of the
    # pixels (estimated as _SPREAD_CUT times what it kept where the spread was in it)
    dense: bool = False

    def forget_below(self, half: int) -> None:
        """Free the box means of half-sizes under `half`."""
        sums = self.lab2 + ([] if self.depth is None else list(self.depth[:2]))
        for c in [self.lab, self.fruit] + [b.fallback for b in sums]:
            c.forget_below(half)


def depth_gain_max(p: ScoreParams) -> float:
    """The largest value the depth factor can take."""
    top = (p.dome_floor + 1.0) * max(1.0, p.step_off, p.sky_ring_gain if p.split_depth_cues else 0.0)
    return max(top, p.hole_gain, p.no_depth_gain)


def radius_peaks(inp: ScoreInputs, r: float, p: ScoreParams) -> list[tuple[float, float, float, float]]:
    """(score, x, y, r) of the local maxima at radius `r` (work pixels) scoring at least `min_score`."""
    hi_ = max(1, round(p.inner * r))
    ho = max(hi_ + 1, round(p.outer * r))
    shape = inp.log_mid.shape
    dmax = depth_gain_max(p) if inp.depth is not None else 1.0
    idx, bonus = _contrast_candidates(inp, r, hi_, ho, dmax, p)
    inp.dense = (_SPREAD_CUT if inp.dense else 1) * _DENSE * idx.size > inp.log_mid.size
    gmax: float | np.ndarray = dmax
    if inp.depth is not None and idx.size:  # the depth factor's bound per pixel: 0 where readings are missing
        gmax = _depth_gain_bound_at(inp.depth, idx, r, hi_, ho, p)
        keep = np.flatnonzero(gmax > 0)
        idx, gmax = idx[keep], gmax[keep]
    m_in, m_out, dist2 = _distance_at(inp, idx, hi_, ho)
    size = size_at(inp.log_mid, inp.spread, idx, r, p.size_sigma)
    rare = None
    if inp.dens is not None and idx.size:  # the rarity factor first: it narrows the pixels to score
        rare = (p.rarity_ref / (lookup(inp.dens, m_in) + p.rarity_ref)) ** p.rarity_exp
        if p.smooth > 0:  # the contrast is at most the distance / smooth
            bound = np.sqrt(dist2) / p.smooth * (size * bonus[idx] * rare * gmax)
            keep = np.flatnonzero(bound >= p.min_score * _BOUND_MARGIN)
            idx, dist2, rare, size, m_in, m_out = _take(keep, idx, dist2, rare, size, m_in, m_out)
            gmax = gmax[keep] if isinstance(gmax, np.ndarray) else gmax
    later = size * bonus[idx] * gmax * (1.0 if rare is None else rare)
    kept, base = _disc_contrast_at(inp, idx, dist2, (m_in, m_out), hi_, ho, later, p)
    idx = idx[kept]
    s = base * size[kept]
    if rare is not None:
        s = s * rare[kept]
    idx, s = _above(idx, s, (gmax[kept] if isinstance(gmax, np.ndarray) else gmax) * bonus[idx], p)
    ys, xs = np.divmod(idx, shape[1])
    if inp.depth is not None and idx.size:
        s = (s * _depth_gain_at(inp.depth, idx, ys, xs, r, hi_, ho, p)).astype(np.float32)
    s = s * bonus[idx]
    top = np.flatnonzero(s >= p.min_score)
    if not top.size:
        return []
    ys, xs, s = ys[top], xs[top], s[top]  # the others score under min_score: they never beat these
    peak = local_maxima(ys, xs, s, max(3, 2 * round(0.8 * r) + 1) // 2)  # in row-major order, as idx
    return [(float(v), float(x), float(y), r) for v, y, x in zip(s[peak], ys[peak], xs[peak], strict=True)]


def _take(keep: np.ndarray, *arrays: np.ndarray) -> tuple[np.ndarray, ...]:
    return tuple(a[keep] for a in arrays)


def _above(idx: np.ndarray, s: np.ndarray, later: np.ndarray, p: ScoreParams) -> tuple[np.ndarray, np.ndarray]:
    """The pixels whose partial score times the later factors' bound can still reach `min_score`."""
    keep = s * later >= p.min_score * _BOUND_MARGIN
    return idx[keep], s[keep]


def _contrast_candidates(
    inp: ScoreInputs, r: float, hi_: int, ho: int, dmax: float, p: ScoreParams
) -> tuple[np.ndarray, np.ndarray]:
    """(idx, bonus): the flat indices of the pixels where the score at radius `r` can reach `min_score`,
    and over the whole image (flat) the colour bonus. The score is at most the Lab distance between the
    mean colour of the disc (box of half-side `hi_`) and that of its ring (out to `ho`) over `ring_weight`
    x the lightness channel's ring spread + `smooth` (the spread sums three channels' variances, each at
    least 0; the spread only while `inp.dense`, else over `smooth`), x size x bonus x the depth factor's
    bound `dmax`; the distance is (disc mean - outer-box
    mean) x a_out / (a_out - a_in), which bounds it here (with a slack for rounding), the size factor by
    its table bound (`SizeBound`). Runs in blocks of `_ROWS` rows; the bonus and the lightness ring
    variance with the float operations of the elementwise formulas (`_disc_contrast_at`), so every
    number is the same."""
    m_in, m_out, fruit = inp.lab(hi_), inp.lab(ho), inp.fruit(hi_)[0]
    a_in, a_out = (2 * hi_ + 1) ** 2, (2 * ho + 1) ** 2
    hh, ww = inp.log_mid.shape
    bonus = np.empty((hh, ww), np.float32)
    size = inp.size_bound(r) if p.smooth > 0 else bonus
    spread = inp.dense and p.ring_weight > 0 and p.smooth > 0  # the lightness ring spread in the denominator
    q_in, q_out = (inp.lab2[0].fallback(hi_)[0], inp.lab2[0].fallback(ho)[0]) if spread else (bonus, bonus)
    gain = (a_out / (a_out - a_in)) ** 2 * 1.001
    need = (p.min_score * _BOUND_MARGIN * (1.0 if spread else p.smooth) / dmax) ** 2 / gain if p.smooth > 0 else 0.0
    ok = np.empty((hh, ww), bool)
    buf = np.empty((5, _ROWS, ww), np.float32)
    for y in range(0, hh, _ROWS):
        rows = slice(y, y + _ROWS)
        bo = bonus[rows]
        a, b, t, u, v = buf[:, : len(bo)]
        np.multiply(fruit[rows], p.colour_bonus, out=bo)  # bonus = 1 + colour_bonus x fruit share
        np.add(bo, 1.0, out=bo)
        if p.smooth <= 0:
            continue
        np.subtract(m_in[0][rows], m_out[0][rows], out=b)
        np.multiply(b, b, out=b)
        for c in (1, 2):
            np.subtract(m_in[c][rows], m_out[c][rows], out=a)
            np.multiply(a, a, out=a)
            np.add(b, a, out=b)
        np.multiply(size[rows], bo, out=a)
        if spread:
            _ring_spread(m_in[0][rows], m_out[0][rows], a_in, a_out, (t, u))
            _ring_spread(q_in[rows], q_out[rows], a_in, a_out, (u, v))
            np.multiply(t, t, out=t)  # variance = max(ring_q - ring^2, 0)
            np.subtract(u, t, out=u)
            np.maximum(u, 0, out=u)
            np.sqrt(u, out=u)
            np.multiply(u, p.ring_weight, out=u)
            np.add(u, p.smooth, out=u)
            np.divide(a, u, out=a)
        np.multiply(a, a, out=a)
        np.multiply(b, a, out=b)
        np.greater_equal(b, need, out=ok[rows])
    idx = np.flatnonzero(ok) if p.smooth > 0 else np.arange(hh * ww)
    return idx, bonus.reshape(-1)


def _ring_spread(
    box_in: np.ndarray, box_out: np.ndarray, a_in: int, a_out: int, out: tuple[np.ndarray, np.ndarray]
) -> None:
    """out[0] = the ring's mean from the box means (box_out x a_out - box_in x a_in) / (a_out - a_in), with
    the float32 operations of `_disc_contrast_at`; out[1] is scratch."""
    np.multiply(box_out, a_out, out=out[0])
    np.multiply(box_in, a_in, out=out[1])
    np.subtract(out[0], out[1], out=out[0])
    np.divide(out[0], a_out - a_in, out=out[0])


def _distance_at(inp: ScoreInputs, idx: np.ndarray, hi_: int, ho: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(m_in, m_out, dist2) at the flat pixel indices `idx`: the box means of the disc and of the outer box
    (n x 3: L, a, b) and the squared Lab distance between the disc's mean colour and its ring's, channel
    by channel, summed in the order 0, 1, 2."""
    a_in, a_out = (2 * hi_ + 1) ** 2, (2 * ho + 1) ** 2
    m_in = np.column_stack([m.reshape(-1).take(idx) for m in inp.lab(hi_)])
    m_out = np.column_stack([m.reshape(-1).take(idx) for m in inp.lab(ho)])
    dist2 = (m_in[:, 0] - (m_out[:, 0] * a_out - m_in[:, 0] * a_in) / (a_out - a_in)) ** 2
    for c in (1, 2):
        mi = m_in[:, c]
        dist2 = dist2 + (mi - (m_out[:, c] * a_out - mi * a_in) / (a_out - a_in)) ** 2
    return m_in, m_out, dist2


def _disc_contrast_at(
    inp: ScoreInputs,
    idx: np.ndarray,
    dist2: np.ndarray,
    means: tuple[np.ndarray, np.ndarray],
    hi_: int,
    ho: int,
    later: np.ndarray,
    p: ScoreParams,
) -> tuple[np.ndarray, np.ndarray]:
    """(kept, contrast): the disc contrast at the flat pixel indices `idx[kept]`: the Lab distance (root of
    `dist2`) over `ring_weight` x the ring's colour spread + `smooth`; `means` are the box means of the
    disc and of the outer box there (`_distance_at`). The spread sums three channels' ring variances,
    each at least 0, so the lightness channel's alone bounds the contrast from above; the pixels where
    that bound x `later` (the other factors' bound) cannot reach `min_score` are dropped before the
    other two channels are read."""
    m_in, m_out = means
    a_in, a_out = (2 * hi_ + 1) ** 2, (2 * ho + 1) ** 2
    ys, xs = np.divmod(idx, inp.log_mid.shape[1])
    kept = np.arange(idx.size)

    def ring_var(c: int) -> np.ndarray:
        ring = (m_out[kept, c] * a_out - m_in[kept, c] * a_in) / (a_out - a_in)
        q_in, q_out = inp.lab2[c].mean(hi_, ys[kept], xs[kept]), inp.lab2[c].mean(ho, ys[kept], xs[kept])
        ring_q = (q_out * a_out - q_in * a_in) / (a_out - a_in)
        out: np.ndarray = np.maximum(ring_q - ring * ring, 0)
        return out

    var_ring = ring_var(0)
    if p.ring_weight >= 0:
        bound = np.sqrt(dist2) / (p.ring_weight * np.sqrt(var_ring) + p.smooth) * later
        keep = np.flatnonzero(bound >= p.min_score * _BOUND_MARGIN)
        kept, var_ring = kept[keep], var_ring[keep]
    for c in (1, 2):  # summed in the order 0, 1, 2
        var_ring = var_ring + ring_var(c)
    out: np.ndarray = np.sqrt(dist2[kept]) / (p.ring_weight * np.sqrt(var_ring) + p.smooth)
    return kept, out


def _depth_gain_bound_at(
    depth: tuple[BoxSums, BoxSums, np.ndarray, float], idx: np.ndarray, r: float, hi_: int, ho: int, p: ScoreParams
) -> np.ndarray:
    """The largest value `_depth_gain_at` can take at each of the flat pixel indices `idx`, from where the
    disc and its ring have readings alone (the same box means as there): the dome factor is at most
    `dome_floor` + 1 and the step factor 1 or `step_off`; where readings are missing, the gain is the
    factor for that case (0 by default, so such pixels need no further work)."""
    _, wgt, filled, _ = depth
    a_in, a_out = (2 * hi_ + 1) ** 2, (2 * ho + 1) ** 2
    ys, xs = np.divmod(idx, filled.shape[1])
    hc = max(1, round(0.4 * r))
    top = (p.dome_floor + 1.0) * max(1.0, p.step_off)
    if p.no_depth_gain == 0 and (not p.split_depth_cues or p.sky_ring_gain == p.hole_gain == 0):
        return _readings_bound(wgt, ys, xs, (hc, hi_, ho), top, p.split_depth_cues)
    c_w, i_w, o_w = wgt.mean(hc, ys, xs), wgt.mean(hi_, ys, xs), wgt.mean(ho, ys, xs)
    has_r = o_w * a_out - i_w * a_in > 0.2 * (a_out - a_in)
    if p.split_depth_cues:
        has_c = (c_w > 0.3) & (i_w > 0.3)
        inside = np.where(has_r, top, (p.dome_floor + 1.0) * p.sky_ring_gain)
        out: np.ndarray = np.where(has_c, inside, np.where(has_r, p.hole_gain, p.no_depth_gain))
        return out
    out = np.where((c_w > 0.3) & has_r, top, p.no_depth_gain)
    return out


def _readings_bound(
    wgt: BoxSums, ys: np.ndarray, xs: np.ndarray, halves: tuple[int, int, int], top: float, inner: bool
) -> np.ndarray:
    """`_depth_gain_bound_at` where every factor for missing readings is 0: `top` where the centre box (and,
    with `inner`, the inner box) and the ring have readings, else 0. The same tests, each on the pixels
    that passed the ones before (the inner box's, then the centre's, then the ring's)."""
    hc, hi_, ho = halves
    a_in, a_out = (2 * hi_ + 1) ** 2, (2 * ho + 1) ** 2
    out = np.zeros(ys.size)
    i_w = wgt.mean(hi_, ys, xs)
    sel = np.flatnonzero(i_w > 0.3) if inner else np.arange(ys.size)
    keep = np.flatnonzero(wgt.mean(hc, ys[sel], xs[sel]) > 0.3)
    sel = sel[keep]
    o_w = wgt.mean(ho, ys[sel], xs[sel])
    out[sel[o_w * a_out - i_w[sel] * a_in > 0.2 * (a_out - a_in)]] = top
    return out


def _depth_gain_at(
    depth: tuple[BoxSums, BoxSums, np.ndarray, float],
    idx: np.ndarray,
    ys: np.ndarray,
    xs: np.ndarray,
    r: float,
    hi_: int,
    ho: int,
    p: ScoreParams,
) -> np.ndarray:
    """The depth cues' factor at disc radius `r` (work pixels), at the flat pixel indices `idx`: the
    dome of a sphere inside the disc and the depth step at its rim; a disc without readings inside a
    ring with them (a sky gap) gets its own factor."""
    num, wgt, filled, fxw = depth
    a_in, a_out = (2 * hi_ + 1) ** 2, (2 * ho + 1) ** 2
    hc = max(1, round(0.4 * r))
    radius_m = r * filled.reshape(-1)[idx] / fxw
    c_n, c_w = num.mean(hc, ys, xs), wgt.mean(hc, ys, xs)
    i_n, i_w = num.mean(hi_, ys, xs), wgt.mean(hi_, ys, xs)
    o_n, o_w = num.mean(ho, ys, xs), wgt.mean(ho, ys, xs)
    d_c = c_n / np.maximum(c_w, 1e-6)
    d_in = i_n / np.maximum(i_w, 1e-6)
    ring_w = o_w * a_out - i_w * a_in
    d_ring = (o_n * a_out - i_n * a_in) / np.maximum(ring_w, 1e-6)
    has = (c_w > 0.3) & (ring_w > 0.2 * (a_out - a_in))
    step = np.clip((d_ring - d_in) / radius_m, -1.0, 2.0)  # rim discontinuity, in radii
    dome = np.clip((d_in - d_c) / radius_m, -0.5, 0.5)
    g_dome = np.exp(-0.5 * ((dome - p.dome_m) / p.dome_sigma) ** 2)
    g_step = np.where((step > p.step_range[0]) & (step < p.step_range[1]), 1.0, p.step_off)
    if p.split_depth_cues:  # dome where the disc has readings; a ring without them (sky) is a step
        has_c = (c_w > 0.3) & (i_w > 0.3)
        has_r = ring_w > 0.2 * (a_out - a_in)
        g_step = np.where(has_r, g_step, p.sky_ring_gain)
        hole = np.where(has_r, p.hole_gain, p.no_depth_gain)  # no readings in the disc, some around it
        out: np.ndarray = np.where(has_c, (p.dome_floor + g_dome) * g_step, hole)
        return out
    out = np.where(has, (p.dome_floor + g_dome) * g_step, p.no_depth_gain)
    return out
