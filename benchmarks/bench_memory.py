"""Memory at scale (issue 23): time and peak RSS of `harvestbench plan` for greedy, zone and
optimal at 500, 1,000 and 2,000 fruit (the fruit budget) and 12 arms, each in a fresh process.

Scenes: fruit spread 0.6 m per arm + 0.8 m along X, 1.0-1.5 m deep, 0.3-2.0 m high (seeded),
a 640x480 black image, no depth. Optimal runs under a small deterministic budget (`--budget`,
default 1 unit: docs/performance.md "Deterministic budgets"), so it stops by `work_limit` on
these sizes; greedy and zone take no budget. Peak RSS is the child's `ru_maxrss`
(resource.getrusage(RUSAGE_CHILDREN) of a fresh wrapper process per command).

Run: .venv/bin/python benchmarks/bench_memory.py [--sizes 500 1000 2000] [--arms 12] [--budget 1]
"""

from __future__ import annotations

import argparse
import json
import random
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import cv2
import numpy as np

PEAK = """import resource, subprocess, sys
res = subprocess.run(sys.argv[1:], capture_output=True, text=True)
print(json.dumps([res.returncode, resource.getrusage(resource.RUSAGE_CHILDREN).ru_maxrss, res.stdout[-300:],
                  res.stderr[-300:]]))
""".replace("import resource", "import json, resource")


def write_scene(root: Path, n: int, arms: int, seed: int = 0) -> Path:
    rng = random.Random(seed)
    root.mkdir(parents=True, exist_ok=True)
    cv2.imwrite(str(root / "rgb.png"), np.zeros((480, 640, 3), np.uint8))
    width = 0.6 * arms + 0.8
    fruits = [
        {"id": f"f{i}", "center": [rng.uniform(-width / 2, width / 2), rng.uniform(1.0, 1.5), rng.uniform(0.3, 2.0)]}
        for i in range(n)
    ]
    cam = {"fx": 600.0, "fy": 600.0, "cx": 320.0, "cy": 240.0, "width": 640, "height": 480}
    meta = {"schema": "harvestbench.scene/1", "id": root.name, "crop": "apple", "depth": None, "camera": cam,
            "fruits": fruits}  # fmt: skip
    (root / "scene.json").write_text(json.dumps(meta))
    return root


def measure(scene: Path, planner: str, arms: int, budget: float, out: Path) -> dict[str, object]:
    cmd = [sys.executable, "-m", "harvestbench.cli", "plan", str(scene), "--planner", planner,
           "--arms", str(arms), "--time-limit", str(budget), "--out", str(out)]  # fmt: skip
    t0 = time.perf_counter()
    res = subprocess.run([sys.executable, "-c", PEAK, *cmd], capture_output=True, text=True, check=True)
    wall = time.perf_counter() - t0
    code, rss_kb, stdout, stderr = json.loads(res.stdout)
    return {"planner": planner, "wall_s": wall, "peak_mb": rss_kb / 1024, "rc": code,
            "summary": [ln for ln in (stdout + stderr).splitlines() if ln.startswith(f"{planner}:")][-1:]}  # fmt: skip


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--sizes", type=int, nargs="+", default=[500, 1000, 2000])
    ap.add_argument("--arms", type=int, default=12)
    ap.add_argument("--budget", type=float, default=1.0)
    ap.add_argument("--planners", nargs="+", default=["greedy", "zone", "optimal"])
    args = ap.parse_args()
    print("| fruit | arms | planner | wall s | peak RSS MB | exit | result |")
    print("|---:|---:|---|---:|---:|---:|---|")
    with tempfile.TemporaryDirectory() as tmp:
        for n in args.sizes:
            scene = write_scene(Path(tmp) / f"s{n}", n, args.arms)
            for planner in args.planners:
                row = measure(scene, planner, args.arms, args.budget, Path(tmp) / "plan.json")
                summary = " ".join(row["summary"]).split(" -> ")[0]  # type: ignore[arg-type]
                print(f"| {n} | {args.arms} | {planner} | {row['wall_s']:.1f} | {row['peak_mb']:.0f} | {row['rc']} | "
                      f"{summary} |", flush=True)  # fmt: skip


if __name__ == "__main__":
    main()
