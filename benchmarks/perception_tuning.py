"""The default detector on its tuning scenes (issue #30): recall by visible-fraction class, why fruit are
missed, and the gated combination's cost over the shape detector's.

Tuning scenes: 0-19 of each synthetic suite (the suite cache) and 60-199, rendered by the suite's own
generator (`write_synthetic_scene`) into `--root` (default: a folder under the system's temporary
folder; never the held-out scenes 20-59, on which no parameter is set). Box matching as `accuracy`
(IoU >= 0.5, one-to-one); the segmenter and lifting move no box, so they are not run. A missed fruit's
cause, from the boxes nearest it: "taken" (a detection at IoU >= 0.5 went to another fruit), "dropped"
(a shape or colour candidate at IoU >= 0.5 did not make the output), "IoU 0.3-0.5" (the best box of any
candidate or output), "overlap < 0.3", "no candidate" (no box touches it).

Cost: CPU seconds (`time.process_time`) of the shape detector and of the combination's own work (the
combination run on the shape detector's detections, so the shape part is not counted twice), the two
alternating per scene in one process.

Run: .venv/bin/python benchmarks/perception_tuning.py [--root DIR] [--last 200] [--json]
(with `PYTHONPATH=<an older checkout>/src`, the same on that checkout's detectors)
"""

from __future__ import annotations

import argparse
import json
import tempfile
import time
from collections import Counter
from pathlib import Path

import numpy as np

from harvestbench.data.suites import SUITES, ensure_suite, write_synthetic_scene
from harvestbench.perception.combined import ShapeColorDetector
from harvestbench.perception.pipeline import VISIBILITY_CLASSES, make_detector, visibility_class
from harvestbench.perception.types import Detection, iou
from harvestbench.scene import Scene, load_scene

SUITE_NAMES = ("synthetic-apple", "synthetic-citrus")
HELD_OUT = range(20, 60)


class Fixed:
    """A stand-in shape detector returning detections found before (the combination's own cost)."""

    name = "shape"

    def __init__(self, dets: list[Detection]) -> None:
        self.dets = dets

    def detect(self, rgb: np.ndarray, crop: str, depth: np.ndarray | None = None) -> list[Detection]:
        return list(self.dets)


def tuning_scenes(name: str, root: Path, last: int) -> list[Path]:
    """Scenes 0-19 (the suite cache) and 60-`last` of a suite (rendered into `root` once)."""
    spec = SUITES[name]
    out = ensure_suite(name, 20)
    for i in range(60, last):
        dest = root / name / spec.scene_id(i)
        if not (dest / "scene.json").is_file():
            write_synthetic_scene(spec.config(i), spec.seed, i, spec.scene_id(i), dest)
        out.append(dest)
    assert not any(int(p.name.rsplit("-", 1)[1]) in HELD_OUT for p in out)
    return out


def assignment(dets: list[Detection], scene: Scene) -> tuple[dict[int, int], np.ndarray]:
    """(ground-truth index -> detection index at IoU >= 0.5, the IoU matrix), as `match`."""
    from scipy.optimize import linear_sum_assignment

    gts = [f for f in scene.fruits if f.bbox is not None]
    if not dets or not gts:
        return {}, np.zeros((len(dets), len(gts)))
    m = np.array([[iou(d.bbox, g.bbox) for g in gts] for d in dets])  # type: ignore[arg-type]
    rows, cols = linear_sum_assignment(-m)
    return {int(j): int(i) for i, j in zip(rows, cols, strict=True) if m[i, j] >= 0.5}, m


def cause(j: int, m: np.ndarray, candidates: dict[str, list[Detection]], box: tuple[float, ...]) -> str:
    """Why ground-truth fruit `j` (box `box`) was missed (module docstring)."""
    best = {k: max((iou(d.bbox, box) for d in v), default=0.0) for k, v in candidates.items()}  # type: ignore[arg-type]
    out_best = float(m[:, j].max()) if m.size else 0.0
    if out_best >= 0.5:
        return "taken"
    dropped = [k for k, v in best.items() if v >= 0.5]
    if dropped:
        return f"dropped ({dropped[0]})"
    top = max([out_best, *best.values()])
    return "IoU 0.3-0.5" if top >= 0.3 else ("overlap < 0.3" if top > 0 else "no candidate")


def detect_timed(scene: Scene, order: int, seconds: dict[str, float]) -> tuple[ShapeColorDetector, list[Detection]]:
    """The combination's detections on a scene, adding to `seconds` the CPU time of the shape detector
    and of the combination beyond it (in the order `order` % 2 picks, alternating per scene)."""
    rgb, depth = scene.rgb(), scene.depth_m()
    shape = make_detector("shape", scene)
    combined = make_detector("shape+color", scene)
    assert isinstance(combined, ShapeColorDetector)
    found = shape.detect(rgb, scene.crop, depth)  # warm: the first call's one-off costs are no scene's
    combined.shape = Fixed(found)
    out: list[Detection] = []
    for which in ("shape", "combination beyond shape")[:: 1 if order % 2 == 0 else -1]:
        t = time.process_time()
        if which == "shape":
            shape.detect(rgb, scene.crop, depth)
        else:
            out = combined.detect(rgb, scene.crop, depth)
        seconds[which] += time.process_time() - t
    return combined, out


def measure(folders: list[Path]) -> dict[str, object]:
    classes = {c: [0, 0] for c, _ in VISIBILITY_CLASSES}
    causes: dict[str, Counter[str]] = {c: Counter() for c, _ in VISIBILITY_CLASSES}
    n_det = matched = 0
    seconds = {"shape": 0.0, "combination beyond shape": 0.0}
    for k, folder in enumerate(folders):
        scene = load_scene(folder)
        combined, out = detect_timed(scene, k, seconds)
        gts = [f for f in scene.fruits if f.bbox is not None]
        pairs, m = assignment(out, scene)
        n_det, matched = n_det + len(out), matched + len(pairs)
        rgb = scene.rgb()
        candidates = {
            "shape": combined.shape.detect(rgb, scene.crop),
            "colour": combined.colour.detect(rgb, scene.crop),
        }
        if hasattr(combined, "pale"):  # a combination before the pale blobs (issue #30's first round) has none
            candidates["pale"] = combined.pale.detect(rgb, scene.crop)
        for j, fruit in enumerate(gts):
            c = visibility_class(fruit.visibility)
            classes[c][0] += 1
            classes[c][1] += j in pairs
            if j not in pairs:
                causes[c][cause(j, m, candidates, fruit.bbox)] += 1  # type: ignore[arg-type]
    recall = {c: {"n_gt": n, "matched": k, "recall": round(k / n, 4) if n else None} for c, (n, k) in classes.items()}
    return {
        "scenes": len(folders),
        "detections": n_det,
        "precision": round(matched / n_det, 4) if n_det else None,
        "recall_by_visibility": recall,
        "miss_causes": {c: dict(v.most_common()) for c, v in causes.items()},
        "cpu_seconds": {k: round(v, 2) for k, v in seconds.items()},
    }


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--root", type=Path, default=Path(tempfile.gettempdir()) / "harvestbench-tuning")
    ap.add_argument("--last", type=int, default=200, help="tuning scenes 60 up to this index (exclusive)")
    ap.add_argument("--json", action="store_true")
    a = ap.parse_args()
    out = {name: measure(tuning_scenes(name, a.root, a.last)) for name in SUITE_NAMES}
    if a.json:
        print(json.dumps(out, indent=1))
        return
    for name, r in out.items():
        s = r["cpu_seconds"]
        print(f"{name}: {r['scenes']} tuning scenes, {r['detections']} detections, precision {r['precision']}")
        for c, v in r["recall_by_visibility"].items():  # type: ignore[attr-defined]
            print(f"  {c}: recall {v['recall']} ({v['matched']}/{v['n_gt']}); missed: {r['miss_causes'][c]}")  # type: ignore[index]
        ratio = s["combination beyond shape"] / s["shape"]  # type: ignore[index]
        print(f"  CPU s: shape {s['shape']}, combination beyond shape {s['combination beyond shape']} ({ratio:.3f} x)")  # type: ignore[index]


if __name__ == "__main__":
    main()
