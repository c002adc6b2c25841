"""Detection accuracy of the no-weights detectors, recall by visible-fraction class (issue #30).

Held-out synthetic scenes 20-59 of each suite (no parameter was set on them) and the four real
ak-fuji scenes; the gated combination (`shape+color`, the default), the shape and the colour detectors,
with the box segmenter, the calls of `harvestbench perceive` (`perceive`, `accuracy`,
`region_precision`, pooled over the scenes).

Run: .venv/bin/python benchmarks/perception_heldout.py [--json]
"""

from __future__ import annotations

import json
import sys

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
from harvestbench.scene import load_scene

SETS = {
    "synthetic-apple, scenes 20-59": lambda: ensure_suite("synthetic-apple", 60)[20:60],
    "synthetic-citrus, scenes 20-59": lambda: ensure_suite("synthetic-citrus", 60)[20:60],
    "ak-fuji, 4 real scenes": ensure_ak_fuji,
}
DETECTORS = ("shape+color", "shape", "color")  # the default (issue #30) first


def measure(detector: str, folders: list) -> dict:  # type: ignore[type-arg]
    accs, regions = [], []
    for folder in folders:
        scene = load_scene(folder)
        det = make_detector(detector, scene)
        result = perceive(scene, det, make_segmenter("box"))
        accs.append(accuracy(result, scene))
        regions.append(region_precision(result, scene))
    return {"accuracy": Accuracy.pooled(accs).to_json(), "labelled_region": RegionPrecision.pooled(regions).to_json()}


def main() -> None:
    out = {name: {det: measure(det, list(folders())) for det in DETECTORS} for name, folders in SETS.items()}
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
