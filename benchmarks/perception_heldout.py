"""Detection accuracy of the no-weights detectors, recall by visible-fraction class (issue #30).

Held-out synthetic scenes 20-59 of each suite (no parameter was set on them) and the four real
ak-fuji scenes; the colour and shape detectors with the box segmenter, the calls of `harvestbench
perceive` (`perceive`, `accuracy`, `region_precision`, pooled over the scenes).

Run: .venv/bin/python benchmarks/perception_heldout.py [--json]
"""

from __future__ import annotations

import json
import sys

import numpy as np

from harvestbench.data.suites import ensure_ak_fuji, ensure_suite
from harvestbench.perception.pipeline import (
    Accuracy,
    RegionPrecision,
    accuracy,
    make_detector,
    make_segmenter,
    perceive,
    region_precision,
)
from harvestbench.perception.types import Detection, iou
from harvestbench.scene import Scene, load_scene

SETS = {
    "synthetic-apple, scenes 20-59": lambda: ensure_suite("synthetic-apple", 60)[20:60],
    "synthetic-citrus, scenes 20-59": lambda: ensure_suite("synthetic-citrus", 60)[20:60],
    "ak-fuji, 4 real scenes": ensure_ak_fuji,
}


class Union:
    """Both no-weights detectors: every shape detection, and each colour detection that overlaps none of
    them (IoU under 0.3) - the cheap combination measured on ak-fuji."""

    name = "shape+color"

    def __init__(self, scene: Scene) -> None:
        self.shape, self.colour = make_detector("shape", scene), make_detector("color", scene)

    def detect(self, rgb: np.ndarray, crop: str, depth: np.ndarray | None = None) -> list[Detection]:
        a = self.shape.detect(rgb, crop, depth)
        b = self.colour.detect(rgb, crop, depth)
        return a + [d for d in b if all(iou(d.bbox, e.bbox) < 0.3 for e in a)]


def measure(detector: str, folders: list) -> dict:  # type: ignore[type-arg]
    accs, regions = [], []
    for folder in folders:
        scene = load_scene(folder)
        det = Union(scene) if detector == "shape+color" else make_detector(detector, scene)
        result = perceive(scene, det, make_segmenter("box"))
        accs.append(accuracy(result, scene))
        regions.append(region_precision(result, scene))
    return {"accuracy": Accuracy.pooled(accs).to_json(), "labelled_region": RegionPrecision.pooled(regions).to_json()}


def main() -> None:
    out = {name: {det: measure(det, list(folders())) for det in ("shape", "color")} for name, folders in SETS.items()}
    out["ak-fuji, 4 real scenes"]["shape+color"] = measure("shape+color", list(ensure_ak_fuji()))
    if "--json" in sys.argv:
        print(json.dumps(out, indent=1))
        return
    print(
        "| data | detector | GT fruit | detections | precision | recall | >=80% | 50-80% | 30-50% | <30% | region P |"
    )
    print("|---|---|---|---|---|---|---|---|---|---|---|")
    for name, dets in out.items():
        for det, m in dets.items():
            a, r = m["accuracy"], m["labelled_region"]
            cls = [
                "" if v["recall"] is None else f"{v['recall']:.3f} ({v['matched']}/{v['n_gt']})"
                for k, v in a["recall_by_visibility"].items()
                if k != "unknown"
            ]
            print(f"| {name} | {det} | {a['n_gt']} | {a['n_detections']} | {a['precision']:.3f} | "
                  f"{a['recall']:.3f} | {' | '.join(cls)} | {r['precision']:.3f} |")  # fmt: skip


if __name__ == "__main__":
    main()
