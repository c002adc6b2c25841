"""Memory at scale (issue 23): time and peak RSS of `harvestbench plan` for greedy, zone and
optimal at 500, 1,000 and 2,000 fruit (the fruit budget) and 12 arms, each in a fresh process;
then `prompt`, `perceive` and `plan --planner greedy` on one scene at both budgets: a single
8660 x 5773 image (49.99 MP, under the 50 MP budget) with its depth image and 2,000 fruit.

Plan scenes: fruit spread 0.6 m per arm + 0.8 m along X, 1.0-1.5 m deep, 0.3-2.0 m high
(seeded), a 640x480 black image, no depth. Optimal runs under a small deterministic budget
(`--budget`, default 1 unit: docs/performance.md "Deterministic budgets"), so it stops by
`work_limit` on these sizes; greedy and zone take no budget. The budget scene: fruit at seeded
pixels, 1.0-1.5 m deep, each a red disc on the image and its depth on the depth image (2.5 m
behind). Every command runs at its defaults otherwise; `perceive` with the colour detector
named (the default until issue #30; docs/performance.md's numbers were measured with it), no
weights. Peak RSS is the child's `ru_maxrss` (resource.getrusage(RUSAGE_CHILDREN) of a fresh
wrapper process per command).

Run: .venv/bin/python benchmarks/bench_memory.py [--sizes 500 1000 2000] [--arms 12] [--budget 1]
     [--planners greedy zone optimal] [--no-budget-scene]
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

PEAK = """import json, resource, subprocess, sys
res = subprocess.run(sys.argv[1:], capture_output=True, text=True)
print(json.dumps([res.returncode, resource.getrusage(resource.RUSAGE_CHILDREN).ru_maxrss, res.stdout, res.stderr]))
"""
BUDGET_W, BUDGET_H = 8660, 5773  # 49,994,180 pixels: the largest 3:2 image within 50 MP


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


def write_budget_scene(root: Path, n: int, seed: int = 0) -> Path:
    """One image at the pixel budget, with depth, and n fruit drawn on both."""
    rng = random.Random(seed)
    root.mkdir(parents=True, exist_ok=True)
    f = 600.0 * BUDGET_W / 640
    cam = {"fx": f, "fy": f, "cx": BUDGET_W / 2, "cy": BUDGET_H / 2, "width": BUDGET_W, "height": BUDGET_H}
    rgb = np.full((BUDGET_H, BUDGET_W, 3), 40, np.uint8)
    depth = np.full((BUDGET_H, BUDGET_W), 2500, np.uint16)
    fruits = []
    for i in range(n):
        u, v, y = rng.uniform(0, BUDGET_W), rng.uniform(0, BUDGET_H), rng.uniform(1.0, 1.5)
        x, z = (u - cam["cx"]) * y / f, -(v - cam["cy"]) * y / f
        fruits.append({"id": f"f{i}", "center": [x, y, z]})
        r = max(2, round(f * 0.04 / y))
        cv2.circle(rgb, (round(u), round(v)), r, (30, 30, 200), -1)
        cv2.circle(depth, (round(u), round(v)), r, round(y * 1000), -1)
    cv2.imwrite(str(root / "rgb.png"), rgb)
    cv2.imwrite(str(root / "depth.png"), depth)
    meta = {"schema": "harvestbench.scene/1", "id": root.name, "crop": "apple", "depth": "depth.png",
            "camera": cam, "fruits": fruits}  # fmt: skip
    (root / "scene.json").write_text(json.dumps(meta))
    return root


def run_measured(args: list[str]) -> dict[str, object]:
    """Run `harvestbench ARGS` in a fresh process: wall seconds, peak RSS, exit code, output."""
    cmd = [sys.executable, "-m", "harvestbench.cli", *args]
    t0 = time.perf_counter()
    res = subprocess.run([sys.executable, "-c", PEAK, *cmd], capture_output=True, text=True, check=True)
    wall = time.perf_counter() - t0
    code, rss_kb, stdout, stderr = json.loads(res.stdout)
    return {"wall_s": wall, "peak_mb": rss_kb / 1024, "rc": code, "stdout": stdout, "stderr": stderr}


def summary_of(row: dict[str, object], prefix: str) -> str:
    """The command's summary line (`plan` prints `<planner>: ...`, then any `note:` line), without
    the output path; else the last line of stderr (a failure)."""
    lines = str(row["stdout"]).splitlines()
    found = [ln for ln in lines if ln.startswith(prefix)]
    if found:
        return found[-1].split(" -> ")[0]
    err = str(row["stderr"]).strip().splitlines()
    return f"no summary: {err[-1][:200]}" if err else "no summary"


def measure(scene: Path, planner: str, arms: int, budget: float, out: Path) -> dict[str, object]:
    row = run_measured(["plan", str(scene), "--planner", planner, "--arms", str(arms),
                        "--time-limit", str(budget), "--out", str(out)])  # fmt: skip
    row["summary"] = summary_of(row, f"{planner}:")
    return row


def budget_rows(root: Path, n: int, arms: int) -> None:
    t0 = time.perf_counter()
    scene = write_budget_scene(root / "budget", n)
    print(f"\nBudget scene: one {BUDGET_W}x{BUDGET_H} image ({BUDGET_W * BUDGET_H / 1e6:.2f} MP) with depth, "
          f"{n} fruit (written in {time.perf_counter() - t0:.0f} s)\n")  # fmt: skip
    print("| command | wall s | peak RSS MB | exit | result |")
    print("|---|---:|---:|---:|---|")
    runs = [
        (f"prompt --arms {arms}", ["prompt", str(scene), "--arms", str(arms)]),
        ("perceive --detector color --json", ["perceive", str(scene), "--detector", "color", "--json"]),
        (f"plan --planner greedy --arms {arms}",
         ["plan", str(scene), "--planner", "greedy", "--arms", str(arms), "--out", str(root / "budget-plan.json")]),
    ]  # fmt: skip
    for name, args in runs:
        row = run_measured(args)
        out = str(row["stdout"])
        if name.startswith("prompt"):
            result = f"{len(out):,} characters of prompt"
        elif name.startswith("perceive"):
            try:
                doc = json.loads(out)
                result = ", ".join(f"{k} {doc[k]}" for k in list(doc)[:6] if not isinstance(doc[k], (dict, list)))
            except ValueError:
                result = summary_of(row, "{")
        else:
            result = summary_of(row, "greedy:")
        print(f"| {name} | {row['wall_s']:.1f} | {row['peak_mb']:.0f} | {row['rc']} | {result} |", flush=True)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--sizes", type=int, nargs="+", default=[500, 1000, 2000])
    ap.add_argument("--arms", type=int, default=12)
    ap.add_argument("--budget", type=float, default=1.0)
    ap.add_argument("--planners", nargs="+", default=["greedy", "zone", "optimal"])
    ap.add_argument("--budget-fruit", type=int, default=2000, help="Fruit on the budget-image scene.")
    ap.add_argument("--no-budget-scene", action="store_true", help="Only the planner table.")
    args = ap.parse_args()
    print("| fruit | arms | planner | wall s | peak RSS MB | exit | result |")
    print("|---:|---:|---|---:|---:|---:|---|")
    with tempfile.TemporaryDirectory() as tmp:
        for n in args.sizes:
            scene = write_scene(Path(tmp) / f"s{n}", n, args.arms)
            for planner in args.planners:
                row = measure(scene, planner, args.arms, args.budget, Path(tmp) / "plan.json")
                print(f"| {n} | {args.arms} | {planner} | {row['wall_s']:.1f} | {row['peak_mb']:.0f} | {row['rc']} | "
                      f"{row['summary']} |", flush=True)  # fmt: skip
        if not args.no_budget_scene:
            budget_rows(Path(tmp), args.budget_fruit, args.arms)


if __name__ == "__main__":
    main()
