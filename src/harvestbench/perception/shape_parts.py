"""Colour rarity and the visible part of a disc, for the shape detector (`shape.py`).

Colour rarity: the image's own Lab histogram (32 bins a channel, smoothed by one bin); a fruit's
colour is rare in its scene, a leaf's is the commonest. No hue rule: any colour can be rare.

Visible part: a disc partly hidden by a nearer leaf. Its pixels of rare colour are the fruit's
visible part; when they are a fraction (`part_share`) of the disc and enough of the other disc
pixels stand in front of them (`part_front` x the radius nearer, on at least `part_occluded` of
those with readings), the detection's box and mask become the part's (its largest connected
piece), as the ground truth of a partly hidden fruit is the box of what can be seen.

The thresholds each function reads are named by `PartParams` and `PieceParams`, which the shape
detector's `ShapeParams` satisfies; this file imports nothing of the detector.
"""

from __future__ import annotations

from typing import Protocol

import numpy as np

_BINS = 32


class PartParams(Protocol):
    """What `visible_part` reads (the fields of `shape.ShapeParams` of the same names)."""

    @property
    def part_rare(self) -> float: ...
    @property
    def part_share(self) -> tuple[float, float]: ...
    @property
    def part_front(self) -> float: ...
    @property
    def part_occluded(self) -> float: ...


class PieceParams(Protocol):
    """What `rare_pieces` reads (the fields of `shape.ShapeParams` of the same names)."""

    @property
    def nms_iou(self) -> float: ...
    @property
    def piece_rare(self) -> float: ...
    @property
    def piece_dens(self) -> float: ...
    @property
    def piece_contrast(self) -> float: ...
    @property
    def piece_fill(self) -> float: ...
    @property
    def piece_area(self) -> int: ...
    @property
    def piece_depth_share(self) -> float: ...
    @property
    def piece_size_m(self) -> tuple[float, float]: ...
    @property
    def piece_pair_dz(self) -> float: ...
    @property
    def piece_pair_size(self) -> float: ...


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
    flat = (q[0].ravel() * _BINS + q[1].ravel()) * _BINS + q[2].ravel()
    hist = np.bincount(flat, minlength=_BINS**3).astype(np.float64).reshape(_BINS, _BINS, _BINS)  # pixel counts
    out: np.ndarray = gaussian_filter(hist, 1.0, mode="constant") / q[0].size
    return out.astype(np.float32)


def lookup(dens: np.ndarray, lab: np.ndarray) -> np.ndarray:
    """The histogram's value at each Lab colour (`lab`: (..., 3)), by one flat index per colour."""
    q = _colour_bins(lab)
    flat = q[0] * _BINS
    flat += q[1]
    flat *= _BINS
    flat += q[2]
    out: np.ndarray = dens.reshape(-1).take(flat)
    return out


def visible_part(
    parts: tuple[np.ndarray, np.ndarray, np.ndarray], x: float, y: float, r: float, f: float, p: PartParams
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


def rare_pieces(
    dens_px: np.ndarray, lab: np.ndarray, dep: np.ndarray, fxw: float, z_default: float, p: PieceParams
) -> list[tuple[float, tuple[int, int, int, int], np.ndarray]]:
    """Fruit-sized pieces of rare colour at work scale: (contrast, box x0 y0 x1 y1, mask over the box).

    The connected pieces of pixels whose colour density is below `piece_rare`, and every pair of them
    whose depths agree within `piece_pair_dz` and whose union is at most `piece_pair_size` metres wide
    (one fruit split by a nearer leaf or twig). A piece is kept when its mean density is below
    `piece_dens`, it fills at least `piece_fill` of its box, at least `piece_depth_share` of its pixels
    have depth, its width at its median depth is within `piece_size_m`, it has at least `piece_area`
    pixels, and its mean colour differs from that of a ring around its box by more than
    `piece_contrast` (Lab). Sorted by contrast x rarity, overlaps suppressed."""
    import cv2

    n, lbl, st, _ = cv2.connectedComponentsWithStats((dens_px < p.piece_rare).astype(np.uint8), connectivity=8)
    if n <= 1:
        return []
    flat = lbl.ravel()
    area = np.bincount(flat, minlength=n).astype(np.float64)
    dsum = np.bincount(flat, dens_px.ravel().astype(np.float64), minlength=n)
    ids = [k for k in range(1, n) if area[k] >= 4]
    if not ids:
        return []
    ks = np.array(ids)
    zs = median_depths(lbl, dep, n)[ks]
    groups: list[tuple[int, ...]] = [(int(k),) for k in ks]
    groups += _depth_pairs(ks, st, area, dsum, zs, fxw, z_default, p)
    out = [c for g in groups if (c := _gated_piece(g, lbl, st, area, dsum, dep, lab, fxw, p)) is not None]
    out.sort(key=lambda t: -t[0])
    kept: list[tuple[float, tuple[int, int, int, int], np.ndarray]] = []
    for _rank, contrast, b, piece in out:
        if any(overlaps(b, k[1], p.nms_iou, 0.6) for k in kept):
            continue
        kept.append((contrast, b, piece))
    return kept


def median_depths(lbl: np.ndarray, dep: np.ndarray, n: int) -> np.ndarray:
    """Per label 0..n-1, the median of the finite depths of its pixels (float64; NaN under 3 of them): the
    numbers of `np.median` per label (the middle value, or the float32 mean of the two middle ones), from
    one sort of every pixel instead of one call per piece."""
    finite = np.isfinite(dep) & (lbl > 0)
    labs, z = lbl[finite], dep[finite].astype(np.float32)
    order = np.lexsort((z, labs))
    labs, z = labs[order], z[order]
    counts = np.bincount(labs, minlength=n)
    starts = np.cumsum(counts) - counts
    out = np.full(n, np.nan)
    ok = np.flatnonzero(counts >= 3)
    mid = starts[ok] + counts[ok] // 2
    odd = counts[ok] % 2 == 1
    out[ok[odd]] = z[mid[odd]]
    even = ok[~odd]
    out[even] = (z[mid[~odd] - 1] + z[mid[~odd]]) / np.float32(2)
    return out


def _depth_pairs(
    ks: np.ndarray,
    st: np.ndarray,
    area: np.ndarray,
    dsum: np.ndarray,
    zs: np.ndarray,
    fxw: float,
    z_default: float,
    p: PieceParams,
) -> list[tuple[int, int]]:
    """Pairs of pieces (labels) that may be one fruit split by an occluder: depths within
    `piece_pair_dz`, union at most `piece_pair_size` wide, rare and compact enough together."""
    bx = np.column_stack([st[ks, 0], st[ks, 1], st[ks, 0] + st[ks, 2] - 1, st[ks, 1] + st[ks, 3] - 1]).astype(float)
    rare_k = np.nonzero(dsum[ks] / area[ks] < p.piece_dens)[0]  # a pair below piece_dens has one such piece
    if len(ks) > 1 and rare_k.size:
        i = np.repeat(rare_k, len(ks))
        j = np.tile(np.arange(len(ks)), rare_k.size)
        sel = (j != i) & ~(np.isin(j, rare_k) & (j < i))  # each pair once
        i, j = i[sel], j[sel]
        u = np.column_stack(
            [
                np.minimum(bx[i, 0], bx[j, 0]),
                np.minimum(bx[i, 1], bx[j, 1]),
                np.maximum(bx[i, 2], bx[j, 2]),
                np.maximum(bx[i, 3], bx[j, 3]),
            ]
        )
        zi, zj = zs[i], zs[j]
        zz = np.where(
            np.isfinite(zi), np.where(np.isfinite(zj), (zi + zj) / 2, zi), np.where(np.isfinite(zj), zj, z_default)
        )
        ext = np.maximum(u[:, 2] - u[:, 0] + 1, u[:, 3] - u[:, 1] + 1)
        ok = ext * zz / fxw <= p.piece_pair_size
        ok &= ~(np.isfinite(zi) & np.isfinite(zj) & (np.abs(zi - zj) > p.piece_pair_dz))
        a_u = area[ks[i]] + area[ks[j]]
        ok &= (a_u >= p.piece_area) & ((dsum[ks[i]] + dsum[ks[j]]) / a_u < p.piece_dens)
        ok &= a_u / ((u[:, 2] - u[:, 0] + 1) * (u[:, 3] - u[:, 1] + 1)) >= p.piece_fill
        return [(int(ks[a]), int(ks[b])) for a, b in zip(i[ok].tolist(), j[ok].tolist(), strict=True)]
    return []


def _gated_piece(
    g: tuple[int, ...],
    lbl: np.ndarray,
    st: np.ndarray,
    area: np.ndarray,
    dsum: np.ndarray,
    dep: np.ndarray,
    lab: np.ndarray,
    fxw: float,
    p: PieceParams,
) -> tuple[float, float, tuple[int, int, int, int], np.ndarray] | None:
    """(rank, contrast, box, mask) of a piece or pair that passes the gates of `rare_pieces`."""
    hh, ww = lbl.shape
    a_g = float(sum(area[k] for k in g))
    if a_g < p.piece_area or sum(dsum[k] for k in g) / a_g >= p.piece_dens:
        return None
    x0 = min(int(st[k, 0]) for k in g)
    y0 = min(int(st[k, 1]) for k in g)
    x1 = max(int(st[k, 0] + st[k, 2]) - 1 for k in g)
    y1 = max(int(st[k, 1] + st[k, 3]) - 1 for k in g)
    if a_g / ((x1 - x0 + 1) * (y1 - y0 + 1)) < p.piece_fill:
        return None
    sub = lbl[y0 : y1 + 1, x0 : x1 + 1]
    piece = sub == g[0] if len(g) == 1 else (sub == g[0]) | (sub == g[1])
    dv = dep[y0 : y1 + 1, x0 : x1 + 1][piece]
    fin = np.isfinite(dv)
    if fin.mean() < p.piece_depth_share or fin.sum() < 3:
        return None
    ext = max(x1 - x0 + 1, y1 - y0 + 1)
    size_m = ext * float(np.median(dv[fin])) / fxw
    if not p.piece_size_m[0] <= size_m <= p.piece_size_m[1]:
        return None
    pad = max(2, round(0.25 * ext))
    X0, Y0, X1, Y1 = max(x0 - pad, 0), max(y0 - pad, 0), min(x1 + pad + 1, ww), min(y1 + pad + 1, hh)
    ring = np.ones((Y1 - Y0, X1 - X0), bool)
    ring[y0 - Y0 : y1 - Y0 + 1, x0 - X0 : x1 - X0 + 1] = False
    lb = lab[Y0:Y1, X0:X1]
    contrast = float(np.sqrt(((lab[y0 : y1 + 1, x0 : x1 + 1][piece].mean(0) - lb[ring].mean(0)) ** 2).sum()))
    if contrast <= p.piece_contrast:
        return None
    rank = contrast * 3e-4 / (sum(dsum[k] for k in g) / a_g + 3e-4)
    return rank, contrast, (x0, y0, x1, y1), piece


def _inter(a: tuple[float, ...], b: tuple[float, ...]) -> float:
    """The intersection area of two inclusive boxes (0 when they do not meet)."""
    ix = min(a[2], b[2]) - max(a[0], b[0]) + 1
    iy = min(a[3], b[3]) - max(a[1], b[1]) + 1
    return float(ix * iy) if ix > 0 and iy > 0 else 0.0


def _area(a: tuple[float, ...]) -> float:
    return float((a[2] - a[0] + 1) * (a[3] - a[1] + 1))


def inside_share(a: tuple[float, ...], b: tuple[float, ...]) -> float:
    """The share of inclusive box a's area that lies inside box b."""
    return _inter(a, b) / _area(a)


def overlaps(a: tuple[float, ...], b: tuple[float, ...], iou_max: float, inside_max: float) -> bool:
    """IoU of two inclusive boxes above `iou_max`, or either lying inside the other by more than `inside_max`."""
    inter = _inter(a, b)
    if inter <= 0:
        return False
    area_a, area_b = _area(a), _area(b)
    return bool(
        inter / (area_a + area_b - inter) > iou_max or inter / area_a > inside_max or inter / area_b > inside_max
    )
