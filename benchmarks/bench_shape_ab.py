"""The shape detector before and after issue #30's speed work, timed in one process on the same scenes
(alternating, so both see the same machine load): the detector of commit 080cf01 (its shape*.py files read
with `git show` into a temporary package) against the current one, wall and thread CPU time per scene, one core,
and the median of the after / before CPU ratios of the paired runs (the same scene, one after the other).

Run: .venv/bin/python benchmarks/bench_shape_ab.py [--base 080cf01] [--reps 2] [--scenes 10]
"""

from __future__ import annotations

import argparse
import importlib
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from types import ModuleType

os.environ.setdefault("OMP_NUM_THREADS", "1")

import cv2
import numpy as np

from harvestbench.data.suites import ensure_ak_fuji, ensure_suite
from harvestbench.perception import shape as current
from harvestbench.scene import load_scene

ROOT = Path(__file__).resolve().parents[1]


def base_module(commit: str) -> ModuleType:
    """The shape detector of `commit`: its shape*.py files (read with `git show`) as a temporary package
    whose imports of each other point inside it, so the base runs its own score and parts."""
    names = subprocess.run(["git", "ls-tree", "--name-only", commit, "src/harvestbench/perception/"], cwd=ROOT,
                           check=True, capture_output=True, text=True).stdout.split()  # fmt: skip
    pkg = f"shape_base_{commit.replace('~', '_').replace('^', '_')}"
    folder = Path(tempfile.mkdtemp()) / pkg
    folder.mkdir()
    (folder / "__init__.py").write_text("", encoding="utf-8")
    for name in names:
        stem = Path(name).name
        if not stem.startswith("shape"):
            continue
        src = subprocess.run(["git", "show", f"{commit}:{name}"], cwd=ROOT,
                             check=True, capture_output=True, text=True).stdout  # fmt: skip
        (folder / stem).write_text(src.replace("harvestbench.perception.shape", f"{pkg}.shape"), encoding="utf-8")
    sys.path.insert(0, str(folder.parent))
    return importlib.import_module(f"{pkg}.shape")


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--base", default="080cf01")
    ap.add_argument("--reps", type=int, default=2)
    ap.add_argument("--scenes", type=int, default=10, help="synthetic scenes of each suite")
    args = ap.parse_args()
    cv2.setNumThreads(1)
    mods = {"before": base_module(args.base), "after": current}
    n = args.scenes
    sets = {f"640x480 synthetic (first {n} of each suite)": ensure_suite("synthetic-apple", n)
            + ensure_suite("synthetic-citrus", n), "1920x1080 ak-fuji": ensure_ak_fuji()}  # fmt: skip
    print("| scenes | detector | median ms | median CPU ms | median CPU ratio to before (paired runs) |")
    print("|---|---|---|---|---|")
    for name, folders in sets.items():
        wall: dict[str, list[float]] = {k: [] for k in mods}
        cpu: dict[str, list[float]] = {k: [] for k in mods}
        for _ in range(args.reps):
            for f in folders:
                scene = load_scene(f)
                rgb, depth = scene.rgb(), scene.depth_m()
                for k, mod in mods.items():
                    det = mod.ShapeDetector(scene.camera.fx, mod.ShapeParams.for_crop(scene.crop,
                                            depth_prior_m=scene.depth_prior()))  # fmt: skip
                    t0, c0 = time.perf_counter(), time.thread_time()
                    det.detect(rgb, scene.crop, depth)
                    wall[k].append(time.perf_counter() - t0)
                    cpu[k].append(time.thread_time() - c0)
        ratio = np.median(np.asarray(cpu["after"]) / np.asarray(cpu["before"]))  # each run against its pair
        for k in mods:
            paired = f"{ratio:.3f}" if k == "after" else ""
            print(f"| {name} | {k} ({args.base if k == 'before' else 'this commit'}) | "
                  f"{1000 * np.median(wall[k]):.1f} | {1000 * np.median(cpu[k]):.1f} | {paired} |")  # fmt: skip


if __name__ == "__main__":
    main()
