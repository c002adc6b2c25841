"""The shape detector's detections on the first 20 scenes of each synthetic suite (and on the four
real ak-fuji scenes, the 1920x1080 path), as a fixture.

`tests/data/shape_detections.json` was written by this script with the detector at commit 080cf01
(before it was made faster, issue #30), in the repository root:

    .venv/bin/python tests/shape_fixture.py

`tests/test_shape_equal.py` runs the current detector on the same scenes and compares: every box
exactly, every mask exactly (shape and a digest of its bits), every score within a relative 1e-5.
Each scene's entry also holds a digest of its colour and depth images, so a change to the scene
generator (not to the detector) is reported as such.
"""

from __future__ import annotations

import hashlib
import json
import sys
from pathlib import Path
from typing import Any

import numpy as np

FIXTURE = Path(__file__).resolve().parent / "data" / "shape_detections.json"
SUITES = ("synthetic-apple", "synthetic-citrus", "ak-fuji")
N_SCENES = 20


def image_digest(rgb: np.ndarray, depth: np.ndarray | None) -> str:
    h = hashlib.sha1(np.ascontiguousarray(rgb).tobytes())
    if depth is not None:
        h.update(np.ascontiguousarray(np.nan_to_num(depth, nan=-1.0)).tobytes())
    return h.hexdigest()


def detection_record(det: Any) -> dict[str, Any]:
    """A detection as the fixture stores it: box, score, and the mask's shape and bit digest."""
    mask = det.mask
    return {
        "bbox": [float(v) for v in det.bbox],
        "score": float(det.score),
        "mask_shape": None if mask is None else list(mask.shape),
        "mask_sha1": None if mask is None else hashlib.sha1(np.packbits(mask.astype(bool)).tobytes()).hexdigest(),
    }


def scene_folders(suite: str) -> list[Path]:
    """The first 20 scenes of a synthetic suite, or the four real ak-fuji scenes (1920x1080)."""
    from harvestbench.data.suites import ensure_ak_fuji, ensure_suite

    return ensure_ak_fuji() if suite == "ak-fuji" else ensure_suite(suite, N_SCENES)


def scene_records(suite: str) -> list[dict[str, Any]]:
    from harvestbench.perception.pipeline import make_detector
    from harvestbench.scene import load_scene

    out = []
    for folder in scene_folders(suite):
        scene = load_scene(folder)
        rgb, depth = scene.rgb(), scene.depth_m()
        dets = make_detector("shape", scene).detect(rgb, scene.crop, depth)
        out.append(
            {
                "scene": scene.id,
                "images_sha1": image_digest(rgb, depth),
                "detections": [detection_record(d) for d in dets],
            }
        )
    return out


def main() -> None:
    commit = sys.argv[1] if len(sys.argv) > 1 else "080cf01"
    data = {
        "note": f"shape detector at commit {commit}, written by tests/shape_fixture.py",
        "suites": {s: scene_records(s) for s in SUITES},
    }
    FIXTURE.parent.mkdir(parents=True, exist_ok=True)
    FIXTURE.write_text(json.dumps(data, indent=1) + "\n", encoding="utf-8")
    n = sum(len(sc["detections"]) for v in data["suites"].values() for sc in v)
    print(f"wrote {FIXTURE}: {n} detections")


if __name__ == "__main__":
    main()
