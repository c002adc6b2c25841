"""Perception speed, one core: lifting per scene (targets: <= 50 ms at 640x480, <= 300 ms at 1920x1080)
and colour and shape + depth detection per scene side by side (shape targets, issue #30: <= 150 ms at
640x480, <= 500 ms at 1920x1080), on the built-in synthetic suites (ground-truth masks and the colour
detector's masks) and the real ak-fuji scenes (1920x1080), and the default gated combination
(`shape+color`: both detectors and the gates). Besides the wall time, the process's CPU time
(`time.process_time`; OpenCV and BLAS on one thread): on a shared machine the wall time also counts the
time other processes held the core.

Run: .venv/bin/python benchmarks/bench_perception.py
"""

from __future__ import annotations

import os
import time

os.environ.setdefault("OMP_NUM_THREADS", "1")  # one core, as the target says

import cv2
import numpy as np
from scipy import ndimage

from harvestbench.data.suites import ensure_ak_fuji, ensure_suite
from harvestbench.perception.lift import LiftParams, lift_masks
from harvestbench.perception.pipeline import lift_detections, make_detector
from harvestbench.scene import load_scene


def lift_gt(folder: object) -> float:
    scene = load_scene(folder)  # type: ignore[arg-type]
    depth, masks = scene.depth_m(), scene.instance_masks()
    assert depth is not None and masks is not None
    params = LiftParams.for_crop(scene.crop)
    t0 = time.perf_counter()
    slices = ndimage.find_objects(masks.astype(np.int32))
    items = [(masks[sl] == k, (sl[0].start, sl[1].start)) for k, sl in enumerate(slices, start=1) if sl is not None]
    lift_masks(items, depth, scene.camera, params)
    return time.perf_counter() - t0


def main() -> None:
    from sklearn.cluster import DBSCAN

    cv2.setNumThreads(1)  # OpenCV's own thread pool, too
    # import and first-call set-up (threadpool probing) happen once per process, not per scene
    DBSCAN(eps=0.04, min_samples=10).fit_predict(np.random.default_rng(0).random((50, 3)))

    rows = []
    synth = ensure_suite("synthetic-apple", 30) + ensure_suite("synthetic-citrus", 30)
    gt = [lift_gt(f) for f in synth]
    rows.append(("lift, GT masks, 640x480", np.median(gt), max(gt), None, 0.050))
    for name, folders in (("640x480 synthetic", synth), ("1920x1080 ak-fuji", ensure_ak_fuji())):
        det_t, det_c, lift_t, shape_t, shape_c, both_t, both_c = [], [], [], [], [], [], []
        for f in folders:
            scene = load_scene(f)
            rgb, depth = scene.rgb(), scene.depth_m()
            assert depth is not None
            t0, c0 = time.perf_counter(), time.process_time()
            dets = make_detector("color", scene).detect(rgb, scene.crop)
            t1, c1 = time.perf_counter(), time.process_time()
            lift_detections(dets, depth, scene)
            t2 = time.perf_counter()
            det_t.append(t1 - t0)
            det_c.append(c1 - c0)
            lift_t.append(t2 - t1)
            t0, c0 = time.perf_counter(), time.process_time()
            make_detector("shape", scene).detect(rgb, scene.crop, depth)
            shape_t.append(time.perf_counter() - t0)
            shape_c.append(time.process_time() - c0)
            t0, c0 = time.perf_counter(), time.process_time()
            make_detector("shape+color", scene).detect(rgb, scene.crop, depth)
            both_t.append(time.perf_counter() - t0)
            both_c.append(time.process_time() - c0)
        big = not name.startswith("640")
        rows.append((f"lift, colour detections, {name}", np.median(lift_t), max(lift_t), None, 0.300 if big else 0.050))
        rows.append((f"colour detection, {name}", np.median(det_t), max(det_t), np.median(det_c), None))
        rows.append((f"shape + depth detection, {name}", np.median(shape_t), max(shape_t), np.median(shape_c),
                     0.500 if big else 0.150))  # fmt: skip
        rows.append((f"shape + depth + colour (default) detection, {name}", np.median(both_t), max(both_t),
                     np.median(both_c), None))  # fmt: skip
    print("| stage | median ms | worst ms | median CPU ms | target ms | median / target |")
    print("|---|---|---|---|---|---|")
    for label, med, worst, cpu, limit in rows:
        ratio = "" if limit is None else f"{med / limit:.2f}"
        target = "" if limit is None else f"{limit * 1000:.0f}"
        cpu_ms = "" if cpu is None else f"{cpu * 1000:.1f}"
        print(f"| {label} | {med * 1000:.1f} | {worst * 1000:.1f} | {cpu_ms} | {target} | {ratio} |")


if __name__ == "__main__":
    main()
