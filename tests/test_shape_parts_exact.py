"""The shape detector's faster parts give the numbers of the plain code they replace (issue #30): the
per-label median depth of the rare pieces, the refinement's trials, and the depth factor's bound (also its
staged form)."""

from __future__ import annotations

import numpy as np

from harvestbench.perception.shape import ShapeParams, _refine_trials
from harvestbench.perception.shape_parts import median_depths
from harvestbench.perception.shape_score import BoxSums, _depth_gain_at, _depth_gain_bound_at


def test_median_depths_equal_np_median_per_label() -> None:
    rng = np.random.default_rng(1)
    lbl = rng.integers(0, 40, (60, 80)).astype(np.int32)
    dep = rng.uniform(0.5, 3.0, (60, 80)).astype(np.float32)
    dep[rng.random(dep.shape) < 0.6] = np.nan
    dep[lbl == 7] = np.nan  # a label without readings
    got = median_depths(lbl, dep, 40)
    for k in range(1, 40):
        dv = dep[(lbl == k) & np.isfinite(dep)]
        want = float(np.median(dv)) if dv.size >= 3 else np.nan
        assert (np.isnan(want) and np.isnan(got[k])) or want == got[k], (k, want, got[k])
    assert np.isnan(got[7]) and np.isfinite(got[1:]).sum() >= 30  # odd and even counts both occur


def _trials_reference(cands, radii, shape, p):  # type: ignore[no-untyped-def]
    """The loop the refinement used before (commit afa71a2)."""
    hh, ww = shape
    index = {r: k for k, r in enumerate(radii)}
    rows = []
    for c, (_s, x, y, r) in enumerate(cands):
        half = max(1, round(p.refine_window * r))
        k0 = index[r]
        d = np.arange(-half, half + 1)
        gy, gx = np.meshgrid(y + d, x + d, indexing="ij")
        ok = (gx >= 0) & (gx < ww) & (gy >= 0) & (gy < hh)
        for k in range(k0, min(k0 + p.refine_steps, len(radii) - 1) + 1):
            rows.append(np.column_stack([np.full(ok.sum(), c), gx[ok], gy[ok], np.full(ok.sum(), k)]))
    return np.concatenate(rows).astype(np.intp)


def test_refine_trials_equal_the_loop_in_order() -> None:
    rng = np.random.default_rng(2)
    radii = [2.5 * 1.15**k for k in range(14)]
    cands = [(3.0, float(rng.integers(0, 90)), float(rng.integers(0, 70)), radii[int(rng.integers(0, 14))])
             for _ in range(60)]  # fmt: skip
    cands += [(3.0, 0.0, 0.0, radii[-1]), (3.0, 89.0, 69.0, radii[-2])]  # corners, the ladder's top
    for p in (ShapeParams(), ShapeParams(refine_steps=1, refine_window=0.3)):
        assert np.array_equal(_refine_trials(cands, radii, (70, 90), p), _trials_reference(cands, radii, (70, 90), p))


def test_depth_gain_bound_bounds_the_gain_and_is_zero_where_it_is() -> None:
    rng = np.random.default_rng(3)
    dep = rng.uniform(2.5, 3.5, (80, 100)).astype(np.float32)
    dep[rng.random(dep.shape) < 0.4] = np.nan
    dep[:30, :40] = np.nan  # sky
    valid = np.isfinite(dep).astype(np.float32)
    dz = np.nan_to_num(dep, nan=0.0)
    filled = np.where(valid > 0, dz, 3.0).astype(np.float32)
    depth = (BoxSums(dz * valid, 20), BoxSums(valid, 20), filled, 300.0)
    idx = np.arange(dep.size)
    ys, xs = np.divmod(idx, dep.shape[1])
    for p in (ShapeParams(), ShapeParams(split_depth_cues=False), ShapeParams(hole_gain=0.3, step_off=1.2)):
        for r in (3.0, 6.5, 11.0):
            hi_ = max(1, round(p.inner * r))
            ho = max(hi_ + 1, round(p.outer * r))
            gain = _depth_gain_at(depth, idx, ys, xs, r, hi_, ho, p)
            bound = _depth_gain_bound_at(depth, idx, r, hi_, ho, p)
            assert np.all(gain <= bound) and np.array_equal(gain == 0, bound == 0)


def test_staged_readings_bound_equals_the_tests_on_every_pixel() -> None:
    """With the default zero factors for missing readings, the bound tests the inner box, then the centre
    box, then the ring on the pixels left: the same array as the three tests on every pixel (all pixels:
    the box filter's means; a tenth of them: the integral image's)."""
    rng = np.random.default_rng(5)
    dep = rng.uniform(0.5, 6.0, (90, 120)).astype(np.float32)
    dep[rng.random(dep.shape) < 0.5] = np.nan
    dep[:, :35] = np.nan  # a band without readings
    valid = np.isfinite(dep).astype(np.float32)
    dz = np.nan_to_num(dep, nan=0.0)
    depth = (BoxSums(dz * valid, 20), BoxSums(valid, 20), np.full(dep.shape, 3.0, np.float32), 300.0)
    wgt = depth[1]
    for idx in (np.arange(dep.size), np.sort(rng.choice(dep.size, dep.size // 10, replace=False))):
        ys, xs = np.divmod(idx, dep.shape[1])
        for p in (ShapeParams(), ShapeParams(split_depth_cues=False)):
            for r in (3.0, 6.5, 11.0):
                hi_ = max(1, round(p.inner * r))
                ho = max(hi_ + 1, round(p.outer * r))
                hc = max(1, round(0.4 * r))
                a_in, a_out = (2 * hi_ + 1) ** 2, (2 * ho + 1) ** 2
                c_w, i_w, o_w = wgt.mean(hc, ys, xs), wgt.mean(hi_, ys, xs), wgt.mean(ho, ys, xs)
                ok = (c_w > 0.3) & (o_w * a_out - i_w * a_in > 0.2 * (a_out - a_in))
                if p.split_depth_cues:
                    ok &= i_w > 0.3
                want = np.where(ok, (p.dome_floor + 1.0) * max(1.0, p.step_off), 0.0)
                got = _depth_gain_bound_at(depth, idx, r, hi_, ho, p)
                assert np.array_equal(got, want) and 0 < np.count_nonzero(got) < idx.size, (p, r)


def _pairwise_nms(boxes: np.ndarray, scores: np.ndarray, iou_threshold: float) -> list[int]:
    """Greedy NMS one pair at a time with `types.iou` (the plain form of `types.nms`)."""
    from harvestbench.perception.types import iou

    order = list(np.argsort(-scores, kind="stable"))
    keep: list[int] = []
    while order:
        i = int(order.pop(0))
        keep.append(i)
        bi = tuple(float(c) for c in boxes[i])
        order = [j for j in order if iou(bi, tuple(float(c) for c in boxes[j])) <= iou_threshold]  # type: ignore[arg-type]
    return keep


def test_nms_keeps_what_pairwise_greedy_keeps() -> None:
    """The vectorised NMS (`types.nms`, used by the shape and open-vocabulary detectors) keeps the boxes
    the pairwise greedy loop keeps, in its order (ties of score included: both take the stable order)."""
    from harvestbench.perception.types import nms

    rng = np.random.default_rng(5)
    for n in (0, 1, 2, 40, 250):
        c, r = rng.uniform(0, 200, (n, 2)), rng.uniform(2, 30, n)
        boxes = np.clip(np.column_stack([c[:, 0] - r, c[:, 1] - r, c[:, 0] + r, c[:, 1] + r]), 0, 150)
        scores = np.round(rng.uniform(2.7, 9, n), 1)
        want = _pairwise_nms(boxes, scores, 0.3)
        assert nms(boxes, scores, 0.3) == want
        assert n < 40 or len(want) < n  # some boxes were suppressed


def test_size_bound_bounds_the_size_factor() -> None:
    """The size factor's table bound over the image is never under the factor itself (float32, as the
    score computes it at the pixels), and close to it (within 20 % where the factor is above 0.2)."""
    from harvestbench.perception.shape_bound import SizeBound, size_at

    rng = np.random.default_rng(7)
    depth = rng.uniform(0.8, 4.5, (60, 80)).astype(np.float32)
    r_lo, r_hi = (300.0 * 0.03 / depth).astype(np.float32), (300.0 * 0.05 / depth).astype(np.float32)
    log_mid = (0.5 * np.log(r_lo * r_hi)).astype(np.float32)
    spread = (0.5 * np.log(r_hi / r_lo)).astype(np.float32)
    bound = SizeBound(log_mid, spread, 0.22)
    idx = np.arange(log_mid.size)
    for r in (2.5, 4.0, 7.3, 12.0, 25.0):
        exact = size_at(log_mid, spread, idx, r, 0.22)
        ub = bound(r).reshape(-1)
        assert np.all(ub >= exact), r
        big = exact > 0.2
        assert np.all(ub[big] <= 1.2 * exact[big]), r


def test_local_maxima_equal_the_dilated_map() -> None:
    """The local maxima among the pixels reaching min_score are those of the score map dilated by the box
    (the pixels left out are 0 there), ties included."""
    import cv2

    from harvestbench.perception.shape_bound import local_maxima

    rng = np.random.default_rng(11)
    for half in (1, 4, 9):
        full = np.where(rng.random((70, 90)) < 0.05, np.round(rng.uniform(2.7, 4.0, (70, 90)), 1), 0).astype(np.float32)
        ys, xs = np.nonzero(full)
        s = full[ys, xs]
        want = s >= cv2.dilate(full, np.ones((2 * half + 1, 2 * half + 1), np.uint8))[ys, xs]
        got = local_maxima(ys, xs, s, half)
        assert np.array_equal(got, want) and 0 < got.sum() < s.size, half


def test_the_spread_in_the_whole_image_bound_changes_no_detection(monkeypatch) -> None:  # type: ignore[no-untyped-def]
    """The whole-image bound with the lightness ring spread (on from the second radius here) keeps every
    pixel the score needs: the same detections, bit for bit, as without it, on a synthetic and an ak-fuji
    scene."""
    import harvestbench.perception.shape_score as score
    from harvestbench.data.suites import ensure_ak_fuji, ensure_suite
    from harvestbench.perception.pipeline import make_detector
    from harvestbench.scene import load_scene

    for folder in (ensure_suite("synthetic-apple", 1)[0], ensure_ak_fuji()[0]):
        scene = load_scene(folder)
        rgb, depth = scene.rgb(), scene.depth_m()
        runs = []
        for dense in (0, 10**9):  # never on; on once a radius keeps a pixel
            monkeypatch.setattr(score, "_DENSE", dense)
            dets = make_detector("shape", scene).detect(rgb, scene.crop, depth)
            runs.append([(d.bbox, d.score, None if d.mask is None else d.mask.tobytes()) for d in dets])
        assert runs[0] == runs[1] and runs[0], scene.id
