"""A no-weights detector that does not depend on hue: fruit are convex, near-spherical discs of a
known size. A matched filter over position and radius, on an image shrunk until the smallest
expected fruit is about `work_diameter_px` wide:

1. Size: with depth, the expected radius at each pixel is fx * R / depth over the crop's radius
   range (depth holes filled from a wide neighbourhood, then from the dataset's depth prior);
   without readings, the prior's range. A radius outside it is penalised (log-normal tolerance).
2. Disc contrast, any colour: the distance in Lab between the mean colour of a disc (a box of
   half-side `inner` x r) and that of its ring (out to `outer` x r), divided by the ring's colour
   spread plus `smooth` - a fruit, pale or red, against leaves, sky or soil. The disc's own
   spread is not penalised: a lit sphere is shaded and carries a highlight.
3. Depth, where the disc has readings: a sphere seen as a disc bulges like a dome (the mean
   depth of the inner box lies about 0.18 r behind that of the centre box), and it stands in
   front of its ring by a fraction of its radius (`step_range`); both multiply the score. A
   disc with readings in a ring without them (under 20 % of it: an isolated leaf or twig
   against the sky, the commonest false positive on the synthetic scenes) is no candidate
   (x `sky_ring_gain`, 0: fruit hang in the canopy; no test scene's fruit was lost by it). Where the
   image has depth, a disc without readings (under 30 % of its centre or inner box) is no
   candidate: x `hole_gain` where its ring has readings (a gap to the sky through the canopy),
   x `no_depth_gain` where it has none either (background beyond the sensor's range), both 0:
   such a disc cannot be lifted to 3D, and on the test scenes none of them was a fruit.
4. Colour rarity: x (`rarity_ref` / (density + `rarity_ref`)) ** `rarity_exp`, the density being the
   share of the image's pixels with the disc's mean Lab colour (`shape_parts.py`): leaves are the
   commonest colour of a canopy, a fruit's colour is rare in its scene. No hue rule.
5. Colour adds score only: 1 + `colour_bonus` x the share of fruit-coloured pixels in the disc
   (the rule of `color.py`); a candidate is never created by colour.
Local maxima over (x, y) at each radius above `min_score` (2.7), each moved to the radius (its own or
up to `refine_steps` larger) and centre nearby where its colour differs most from a ring that starts
just outside the disc (`_refine`: the contrast above favours a disc inside the fruit, whose ring still
holds the fruit's rim), overlaps suppressed across radii (NMS at `nms_iou`); the box is the disc's box
and the mask the disc (0.85 r), or, for a disc that depth shows partly hidden by a nearer occluder,
the box and mask of its rare-coloured visible part (`shape_parts.visible_part`).
6. With depth, a second candidate source (`shape_parts.rare_pieces`): connected pieces of rare colour
   and depth-agreeing pairs of them (a fruit split by a nearer leaf), kept when fruit-sized in metres,
   compact, with depth readings and contrasting with their surroundings. A piece overlapping a kept
   disc gives it its box and mask; a high-contrast piece overlapping none is added.
7. Last, one fruit, one detection: a box lying mostly inside another's (`contain_share`, 0.8 of its
   area) is a part of the same fruit - a small disc on a highlight or blush inside a fruit whose box
   a piece or the visible part widened after the discs' NMS - and is dropped, unless it scores
   `contain_keep` (1.5) times the other, which is then the one dropped (a weak disc that merged a
   fruit with its surroundings). No labelled box of the synthetic suites (60 scenes each) or of
   ak-fuji lies 0.8 inside another, so two fruit are never merged by it.
Steps 1-5 and the local maxima at each radius are `shape_score.radius_peaks`: the same numbers as
scoring every pixel, computed only where a bound lets the score reach `min_score` (issue #30).
"""

from __future__ import annotations

from dataclasses import dataclass, replace

import numpy as np

from harvestbench.perception.shape_bound import SizeBound
from harvestbench.perception.shape_parts import (
    colour_density,
    inside_share,
    lookup,
    overlaps,
    rare_pieces,
    visible_part,
)
from harvestbench.perception.shape_score import BoxCache, BoxSums, ScoreInputs, radius_peaks
from harvestbench.perception.types import Detection, box_slices, iou, nms
from harvestbench.scene import DEPTH_PRIOR_M


@dataclass(frozen=True)
class ShapeParams:
    depth_prior_m: tuple[float, float] = DEPTH_PRIOR_M
    diameter_range_m: tuple[float, float] = (0.06, 0.10)
    work_diameter_px: float = 14.0  # images are shrunk until the smallest expected fruit is about this wide
    scale_step: float = 1.15  # ratio of successive radii
    inner: float = 0.72  # half-side of the inner box / radius
    outer: float = 1.45  # half-side of the ring's outer box / radius
    smooth: float = 6.0  # colour spread (Lab units) added to the denominator of the contrast
    size_sigma: float = 0.22  # log-radius tolerance against fx * R / depth
    colour_bonus: float = 1.5
    ring_weight: float = 0.5
    dome_m: float = 0.18  # (inner-box depth - centre depth) / radius of a sphere seen as a disc
    dome_sigma: float = 0.12
    dome_floor: float = 0.5
    step_range: tuple[float, float] = (0.2, 1.5)
    step_off: float = 0.7
    sky_ring_gain: float = 0.0  # a disc with readings in a ring without them (a leaf against the sky)
    no_depth_gain: float = 0.0  # with depth in the image: a disc with no readings in it or its ring
    split_depth_cues: bool = True
    hole_gain: float = 0.0  # with depth in the image: a disc with no readings inside a ring with them
    min_score: float = 2.7
    nms_iou: float = 0.3
    rarity_ref: float = 3e-3  # colour rarity: score x (ref / (density + ref)) ** rarity_exp; 0 = off
    rarity_exp: float = 0.3
    part_rare: float = 1e-3  # visible part: disc pixels whose colour density is below this; 0 = off
    part_share: tuple[float, float] = (0.08, 0.5)  # the part's share of the disc for a cut
    part_front: float = 0.5  # occluder: disc pixels nearer than the part by this x radius
    part_occluded: float = 0.25  # share of the other disc pixels (with depth) that must be occluders
    # rare-colour pieces (shape_parts.rare_pieces), with depth only: pieces and depth-agreeing pairs of
    # pieces of pixels rarer than piece_rare; 0 = off
    piece_rare: float = 1e-3
    piece_dens: float = 1.5e-4  # the piece's mean colour density must be below this
    piece_contrast: float = 27.0  # Lab distance of the piece's mean colour from its surrounding ring
    piece_fill: float = 0.4  # share of the piece's box it fills
    piece_area: int = 20  # work pixels
    piece_depth_share: float = 0.3  # share of its pixels with depth readings
    piece_size_m: tuple[float, float] = (0.05, 0.11)  # width at its median depth
    piece_pair_dz: float = 0.06  # two pieces are one fruit when their median depths agree within this
    piece_pair_size: float = 0.105  # and their union is at most this wide (metres)
    piece_replace_iou: float = 0.2  # a piece overlapping a detection this much gives it its box and mask
    piece_add_contrast: float = 45.0  # a piece overlapping no detection is added above this contrast
    # size refinement: each candidate disc takes the radius (its own or up to refine_steps larger) and the
    # centre (within refine_window x r) where the contrast against a ring starting outside the disc
    # (half-side refine_gap x r) is highest; 0 steps = off
    refine_steps: int = 2
    refine_gap: float = 1.1
    refine_window: float = 0.25
    contain_share: float = 0.8  # a box this much inside another's is a part of the same fruit; 1 = off
    contain_keep: float = 1.5  # ... unless it scores this many times the other, which is then dropped

    @classmethod
    def for_crop(cls, crop: str, **overrides: object) -> ShapeParams:
        from harvestbench.crops import crop_profile

        return replace(cls(diameter_range_m=crop_profile(crop).diameter_range_m), **overrides)  # type: ignore[arg-type]


class ShapeDetector:
    """Disc contrast, depth dome and size-from-depth; colour only as a bonus. No weights."""

    name = "shape"

    def __init__(self, fx: float, params: ShapeParams | None = None) -> None:
        self.fx = fx
        self.params = params or ShapeParams()

    # --- size -----------------------------------------------------------------------------------
    def _depth_map(self, depth: np.ndarray | None, shape: tuple[int, int]) -> tuple[np.ndarray | None, np.ndarray]:
        """(depth with NaN holes at work scale or None, hole-filled depth used for the size prior)."""
        import cv2

        z_lo, z_hi = self.params.depth_prior_m
        prior = np.full(shape, np.sqrt(z_lo * z_hi), np.float32)
        if depth is None:
            return None, prior
        # nearest-neighbour resizing copies values, so it commutes with the conversions: done first, on fewer pixels
        d = np.nan_to_num(
            cv2.resize(depth.astype(np.float32, copy=False), (shape[1], shape[0]), interpolation=cv2.INTER_NEAREST),
            nan=0.0,
        )
        valid = (d > 0.2) & (d < 20)
        if valid.mean() < 0.01:
            return None, prior
        d = np.where(valid, d, 0).astype(np.float32)
        w = valid.astype(np.float32)
        k = max(shape) // 12 * 2 + 1
        num = cv2.GaussianBlur(d, (k, k), 0)
        den = cv2.GaussianBlur(w, (k, k), 0)
        filled = np.where(den > 0.05, num / np.maximum(den, 1e-6), prior)
        filled = np.where(valid, d, filled)
        filled = np.clip(filled, 0.8 * z_lo, 1.25 * z_hi).astype(np.float32)
        return np.where(valid, d, np.nan).astype(np.float32), filled

    def detect(self, rgb: np.ndarray, crop: str, depth: np.ndarray | None = None) -> list[Detection]:
        import cv2

        from harvestbench.perception.color import color_mask

        p = self.params
        h, w = rgb.shape[:2]
        dia_lo, dia_hi = p.diameter_range_m
        z_hi = p.depth_prior_m[1]
        dmin_px = self.fx * dia_lo / z_hi
        f = max(1.0, dmin_px / p.work_diameter_px)  # shrink factor
        sh, sw = max(round(h / f), 8), max(round(w / f), 8)
        img = cv2.resize(rgb, (sw, sh), interpolation=cv2.INTER_AREA) if f > 1 else rgb
        lab = cv2.cvtColor(img, cv2.COLOR_RGB2LAB).astype(np.float32)
        lab[..., 0] *= 100.0 / 255.0
        lab[..., 1:] -= 128.0
        fruit, _ = color_mask(img, crop)
        dep, filled = self._depth_map(depth, (sh, sw))
        if dep is not None:
            dvalid = np.isfinite(dep).astype(np.float32)
            dz = np.nan_to_num(dep, nan=0.0)
        fxw = self.fx / f
        r_exp_lo = fxw * dia_lo / 2 / filled
        r_exp_hi = fxw * dia_hi / 2 / filled
        r_lo, r_hi = float(r_exp_lo.min()) * 0.8, float(r_exp_hi.max()) * 1.2
        dens = colour_density(lab) if p.rarity_ref > 0 else None
        log_mid = (0.5 * np.log(r_exp_lo * r_exp_hi)).astype(np.float32)
        spread = (0.5 * np.log(r_exp_hi / r_exp_lo)).astype(np.float32)
        radii = []
        r = max(r_lo, 2.5)
        while r <= r_hi:
            radii.append(r)
            r *= p.scale_step
        pad = max(round(p.outer * radii[-1]), round(p.inner * radii[-1]) + 1, 1) if radii else 1
        planes = [np.ascontiguousarray(lab[..., c]) for c in range(3)]
        inputs = ScoreInputs(
            BoxCache(planes),
            [BoxSums(a * a, pad) for a in planes],
            dens,
            BoxCache([fruit.astype(np.float32)]),
            log_mid,
            spread,
            SizeBound(log_mid, spread, p.size_sigma),
            None if dep is None else (BoxSums(dz * dvalid, pad), BoxSums(dvalid, pad), filled, fxw),
        )
        cands: list[tuple[float, float, float, float]] = []  # (score, x, y, r) at work scale
        for r in radii:
            cands += radius_peaks(inputs, r, p)
            inputs.forget_below(max(1, round(0.4 * r)))  # later, larger radii need none below
        if p.refine_steps > 0 and cands:
            cands = _refine(cands, radii, lab, (log_mid, spread), p)
        parts = None
        dens_px = lookup(dens, lab) if dens is not None and dep is not None else None
        if dens_px is not None and p.part_rare > 0 and dep is not None:
            parts = (dens_px, dep, filled / fxw)
        out = self._detections(cands, f, w, h, parts)
        if dens_px is not None and p.piece_rare > 0 and dep is not None:
            z_mid = float(np.sqrt(p.depth_prior_m[0] * p.depth_prior_m[1]))
            out = self._with_pieces(out, rare_pieces(dens_px, lab, dep, fxw, z_mid, p), f, w, h)
        return drop_contained(out, p.contain_share, p.contain_keep)

    def _with_pieces(
        self,
        dets: list[Detection],
        pieces: list[tuple[float, tuple[int, int, int, int], np.ndarray]],
        f: float,
        w: int,
        h: int,
    ) -> list[Detection]:
        """Rare-colour pieces (work scale) into the detections: a piece overlapping a detection by IoU
        above `piece_replace_iou` gives that detection its box and mask (once); a piece of contrast above
        `piece_add_contrast` that overlaps none (IoU 0.2, or half of either inside the other) is added."""
        p = self.params
        out = list(dets)
        boxes = [d.bbox for d in dets]
        replaced: set[int] = set()
        for contrast, (x0, y0, x1, y1), piece in pieces:
            b = (x0 * f, y0 * f, (x1 + 1) * f - 1, (y1 + 1) * f - 1)
            ov = [iou(b, d) for d in boxes]
            j = int(np.argmax(ov)) if ov else -1
            if j >= 0 and ov[j] > p.piece_replace_iou:
                if j not in replaced:
                    replaced.add(j)
                    out[j] = _part_detection(b, piece, dets[j].score, w, h)
                continue
            if contrast < p.piece_add_contrast or any(overlaps(b, d, 0.2, 0.5) for d in boxes):
                continue
            out.append(_part_detection(b, piece, p.min_score, w, h))
        return out

    def _detections(
        self,
        cands: list[tuple[float, float, float, float]],
        f: float,
        w: int,
        h: int,
        parts: tuple[np.ndarray, np.ndarray, np.ndarray] | None = None,
    ) -> list[Detection]:
        """Candidate discs (score, x, y, r at the work scale) to boxes in the image, after NMS."""
        p = self.params
        if not cands:
            return []
        arr = np.array(cands)
        boxes = np.column_stack(
            [
                (arr[:, 1] - arr[:, 3]) * f,
                (arr[:, 2] - arr[:, 3]) * f,
                (arr[:, 1] + arr[:, 3]) * f,
                (arr[:, 2] + arr[:, 3]) * f,
            ]
        )
        boxes[:, [0, 2]] = np.clip(boxes[:, [0, 2]], 0, w - 1)
        boxes[:, [1, 3]] = np.clip(boxes[:, [1, 3]], 0, h - 1)
        keep = nms(boxes, arr[:, 0], p.nms_iou)
        out = []
        for i in keep:
            b = (float(boxes[i, 0]), float(boxes[i, 1]), float(boxes[i, 2]), float(boxes[i, 3]))
            cut = visible_part(parts, arr[i, 1], arr[i, 2], arr[i, 3], f, p) if parts is not None else None
            if cut is not None:
                out.append(_part_detection(cut[0], cut[1], float(arr[i, 0]), w, h))
                continue
            mask = _disc_mask(b, (arr[i, 1] * f, arr[i, 2] * f), arr[i, 3] * f * 0.85)
            out.append(Detection(b, float(arr[i, 0]), mask=mask))
        return out


def _refine(
    cands: list[tuple[float, float, float, float]],
    radii: list[float],
    lab: np.ndarray,
    size: tuple[np.ndarray, np.ndarray],
    p: ShapeParams,
) -> list[tuple[float, float, float, float]]:
    """Each candidate (score, x, y, r) moved to the radius (its own or up to `refine_steps` larger on the
    ladder) and the centre (within `refine_window` x r) where the disc's colour differs most from a ring
    that starts outside the disc (half-side `refine_gap` x r), over the ring's spread and times the size
    agreement with depth; the score is kept. The detection contrast favours a disc inside the fruit,
    whose ring still holds the fruit's rim; this ring does not, so it peaks at the rim.
    Box sums from integral images, over the part of each box inside the image."""
    import cv2

    hh, ww = lab.shape[:2]
    s1, s2 = cv2.integral(lab), cv2.integral(lab * lab)  # (h + 1, w + 1, 3), float64
    t = _refine_trials(cands, radii, (hh, ww), p)
    rr = np.asarray(radii)[t[:, 3]]
    xs, ys = t[:, 1], t[:, 2]

    f1, f2 = s1.reshape(-1, 3), s2.reshape(-1, 3)

    def box(half: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        x0, x1 = np.clip(xs - half, 0, ww), np.clip(xs + half + 1, 0, ww)
        y0, y1 = np.clip(ys - half, 0, hh), np.clip(ys + half + 1, 0, hh)
        n = ((x1 - x0) * (y1 - y0)).astype(np.float64)[:, None]
        r0, r1 = y0 * (ww + 1), y1 * (ww + 1)  # flat row offsets in the integral images
        corners = (r1 + x1, r0 + x1, r1 + x0, r0 + x0)

        def total(im: np.ndarray) -> np.ndarray:
            a, b, c, d = (im.take(i, axis=0) for i in corners)
            out: np.ndarray = a - b - c + d
            return out

        return total(f1), total(f2), n

    h_in = np.maximum(1, np.round(p.inner * rr)).astype(np.intp)
    h_gap = np.maximum(h_in, np.round(p.refine_gap * rr)).astype(np.intp)
    h_out = np.maximum(h_gap + 1, np.round(p.outer * rr)).astype(np.intp)
    a_in, _, n_in = box(h_in)
    a_gap, q_gap, n_gap = box(h_gap)
    a_out, q_out, n_out = box(h_out)
    n_ring = np.maximum(n_out - n_gap, 1.0)
    ring, ring_q = (a_out - a_gap) / n_ring, (q_out - q_gap) / n_ring
    spread_ring = np.sqrt(np.maximum(ring_q - ring * ring, 0).sum(axis=1))
    edge = np.sqrt(((a_in / n_in - ring) ** 2).sum(axis=1)) / (p.ring_weight * spread_ring + p.smooth)
    log_mid, spread = size
    dev = np.maximum(np.abs(np.log(rr) - log_mid[ys, xs]) - spread[ys, xs], 0)
    edge *= np.exp(-0.5 * (dev / p.size_sigma) ** 2)
    order = np.lexsort((-edge, t[:, 0]))  # by candidate, best first
    first = order[np.r_[True, t[order[1:], 0] != t[order[:-1], 0]]]
    out = list(cands)
    for i in first.tolist():
        c = int(t[i, 0])
        out[c] = (cands[c][0], float(xs[i]), float(ys[i]), float(radii[int(t[i, 3])]))
    return out


def _refine_trials(
    cands: list[tuple[float, float, float, float]], radii: list[float], shape: tuple[int, int], p: ShapeParams
) -> np.ndarray:
    """(candidate, x, y, ladder index) of every trial of `_refine`, by candidate, then ladder index, then
    row and column: each candidate's centres within `refine_window` x r inside the image, at its radius
    and up to `refine_steps` larger ones on the ladder. Built per window size, without a loop over the
    candidates."""
    hh, ww = shape
    index = {r: k for k, r in enumerate(radii)}
    arr = np.array([(c, x, y, index[r]) for c, (_s, x, y, r) in enumerate(cands)], np.float64)
    half = np.maximum(1, np.round(p.refine_window * np.array([c[3] for c in cands]))).astype(np.intp)
    parts = []
    for h in np.unique(half).tolist():
        sel = arr[half == h]
        d = np.arange(-h, h + 1, dtype=np.float64)
        gy = (sel[:, 2, None, None] + d[None, :, None]) + 0 * d[None, None, :]  # (n, 2h+1, 2h+1), row major
        gx = (sel[:, 1, None, None] + d[None, None, :]) + 0 * d[None, :, None]
        ok = (gx >= 0) & (gx < ww) & (gy >= 0) & (gy < hh)
        for j in range(p.refine_steps + 1):
            k = sel[:, 3] + j
            use = ok & (k <= len(radii) - 1)[:, None, None] if j else ok
            n = np.broadcast_to(sel[:, 0, None, None], ok.shape)[use]
            kk = np.broadcast_to(k[:, None, None], ok.shape)[use]
            parts.append(np.column_stack([n, gx[use], gy[use], kk]))
    t = np.concatenate(parts)
    t = t[np.lexsort((t[:, 1], t[:, 2], t[:, 3], t[:, 0]))]  # by candidate, ladder index, row, column
    out: np.ndarray = t.astype(np.intp)
    return out


def drop_contained(dets: list[Detection], share: float, keep: float) -> list[Detection]:
    """One detection per fruit: of two boxes, one lying at least `share` of its area inside the other,
    the inner one is dropped, or the outer one where the inner scores at least `keep` times it."""
    if share >= 1.0:
        return dets
    dropped: set[int] = set()
    for i, d in enumerate(dets):
        for j, e in enumerate(dets):
            if i == j or j in dropped or inside_share(d.bbox, e.bbox) < share:
                continue
            if d.score < keep * e.score:
                dropped.add(i)
                break
            dropped.add(j)
    return [d for i, d in enumerate(dets) if i not in dropped]


def _part_detection(
    box: tuple[float, float, float, float], piece: np.ndarray, score: float, w: int, h: int
) -> Detection:
    """A visible-part detection: the box clipped to the image, the work-scale mask fitted to its pixels."""
    import cv2

    b = (max(box[0], 0.0), max(box[1], 0.0), min(box[2], w - 1.0), min(box[3], h - 1.0))
    rows, cols = box_slices(b, (h, w))
    size = (cols.stop - cols.start, rows.stop - rows.start)
    mask = cv2.resize(piece.astype(np.uint8), size, interpolation=cv2.INTER_NEAREST).astype(bool)
    return Detection(b, score, mask=mask)


def _disc_mask(bbox: tuple[float, float, float, float], centre: tuple[float, float], radius: float) -> np.ndarray:
    x0, y0 = int(np.floor(bbox[0])), int(np.floor(bbox[1]))
    x1, y1 = int(np.ceil(bbox[2])), int(np.ceil(bbox[3]))
    yy, xx = np.mgrid[y0 : y1 + 1, x0 : x1 + 1]
    inside: np.ndarray = (xx - centre[0]) ** 2 + (yy - centre[1]) ** 2 <= radius * radius
    return inside
