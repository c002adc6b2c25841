"""Report cost: a run of 500 to 32,000 samples -> tables, figures and report.html; seconds per
sample beyond the fixed cost, peak RSS, the up-to-date check of a rerun that ran nothing, and
(optionally) the time headless Chromium takes to load and render the page.

The records are real: one small planner run is made (60 samples over 60 scenes), then its
records are replicated into model-shaped records over 7 models, 6 variants and repeats (fresh
keys, the same scenes), as a large ablation run would have them. Each report is built in a fresh
process (its own peak RSS), with the thumbnail cache warm (made once by the first report; the
cold first report is shown too). The fixed cost and seconds per sample are a least-squares line
through the build times; the peak RSS is the report process's own (`VmHWM`).

Run: .venv/bin/python benchmarks/bench_report.py [--sizes 500,2000,8000,32000] [--chromium]
"""

from __future__ import annotations

import argparse
import itertools
import json
import os
import resource
import shutil
import subprocess
import sys
import tempfile
import time
from collections.abc import Iterator
from pathlib import Path

import numpy as np

from harvestbench.records import RECORDS


def fake_model_records(base: list[dict], n: int) -> Iterator[dict]:
    """`n` model-shaped records made from `base`, one at a time (the benchmark holds none of them)."""
    reply = json.dumps({"trajectory_steps_meters": {"Arm_1": [[0.0, 3.0, 0.0]] * 8, "Arm_2": [], "Arm_3": []}})
    for i in range(n):
        rec = json.loads(json.dumps(base[i % len(base)]))
        rec["key"] = f"bench{i:06d}"
        rec["sample"].update(kind="model", method=f"model-{i % 7}", variant=f"V{1 + i % 6}", repeat=i)
        plan = {"trajectory_steps_meters": {"Arm_1": [[0.0, 3.0, 0.0]] * 8, "Arm_2": [], "Arm_3": []}}
        rec.update(plan=plan, reply=reply * 3, usage={"total_tokens": 1500}, cost_usd=0.004, solver=None)
        yield rec


def peak_rss_mb() -> float:
    """This process's peak RSS. `VmHWM` counts only its own memory: `ru_maxrss` of a process
    started by `subprocess` also counts its parent's RSS when it was spawned (Linux keeps the
    larger of the two across exec), which is what the benchmark's parent held, not the report."""
    try:
        for line in Path("/proc/self/status").read_text().splitlines():
            if line.startswith("VmHWM:"):
                return int(line.split()[1]) / 1024
    except OSError:
        pass
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024


def load_ms(chromium: str, html: Path, profile: Path) -> float:
    flags = ["--headless", "--no-sandbox", "--disable-gpu", "--no-first-run", "--disable-background-networking",
             "--disable-component-update", "--disable-sync", f"--user-data-dir={profile}", "--dump-dom"]  # fmt: skip
    t0 = time.perf_counter()
    out = subprocess.run([chromium, *flags, html.as_uri()], capture_output=True, text=True, timeout=600).stdout
    assert 'data-rendered="yes"' in out
    return (time.perf_counter() - t0) * 1000


def child(run_dir: Path) -> None:
    """One report of `run_dir` in this process, then the up-to-date check a rerun makes; JSON on stdout."""
    from harvestbench.report.build import build_report, report_is_current

    t0 = time.perf_counter()
    build_report(run_dir)
    build_s = time.perf_counter() - t0
    rss_mb = peak_rss_mb()
    t0 = time.perf_counter()
    current = report_is_current(run_dir)
    check_s = time.perf_counter() - t0
    print(json.dumps({"build_s": build_s, "rss_mb": rss_mb, "check_s": check_s, "current": current}))


def report_in_child(run_dir: Path, env: dict[str, str]) -> dict:
    out = subprocess.run([sys.executable, __file__, "--child", str(run_dir)], env=env, capture_output=True,
                         text=True, check=True)  # fmt: skip
    result: dict = json.loads(out.stdout.strip().splitlines()[-1])
    return result


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--sizes", default="500,2000,8000,32000")
    ap.add_argument("--chromium", action="store_true", help="time Chromium loading each report.html")
    ap.add_argument("--child", type=Path, help=argparse.SUPPRESS)
    args = ap.parse_args()
    if args.child:
        return child(args.child)
    from harvestbench.experiments import RunConfig, run_experiment
    from harvestbench.records import read_records

    tmp = Path(tempfile.mkdtemp())
    env = {**os.environ, "HARVESTBENCH_CACHE": str(tmp / "cache")}
    os.environ["HARVESTBENCH_CACHE"] = env["HARVESTBENCH_CACHE"]
    cfg = RunConfig(name="bench", datasets=["synthetic-apple", "synthetic-citrus"], limit=30, planners=["zone"],
                    models=[], figures=["harvested_vs_delta"])  # fmt: skip
    run_experiment(cfg, tmp / "base", [], argv=["bench"])
    base = [r.to_json() for r in read_records(tmp / "base")]
    chromium = shutil.which("chromium") if args.chromium else None
    rows = []
    for n in [int(s) for s in args.sizes.split(",")]:
        d = tmp / f"run{n}"
        d.mkdir()
        shutil.copy(tmp / "base" / "config.yaml", d / "config.yaml")
        with (d / RECORDS).open("w") as fh:
            for rec in itertools.chain(base, fake_model_records(base, n - len(base))):
                fh.write(json.dumps(rec) + "\n")
        if not rows:  # the first report makes the thumbnails (cold cache); every later one reads them
            cold = report_in_child(d, env)
            print(f"cold thumbnail cache, {n} samples: {cold['build_s']:.2f} s", flush=True)
        r = report_in_child(d, env)
        html = d / "report.html"
        ms = load_ms(chromium, html, tmp / f"profile{n}") if chromium else float("nan")
        rows.append((n, r, html.stat().st_size / 2**20, ms, (d / RECORDS).stat().st_size / 2**20))
        print(f"{n}: {r}", flush=True)
    ns = np.array([row[0] for row in rows], float)
    ts = np.array([row[1]["build_s"] for row in rows])
    slope, fixed = np.polyfit(ns, ts, 1) if len(rows) > 1 else (float("nan"), float("nan"))
    print(f"\nfixed cost {fixed:.2f} s, {slope * 1e3:.3f} ms per sample (least squares over the sizes)\n")
    print("| samples | records MB | report build s | beyond fixed s | peak RSS MB | up-to-date check s "
          "| report.html MB | Chromium ms |")  # fmt: skip
    print("|---|---|---|---|---|---|---|---|")
    for n, r, mb, ms, rec_mb in rows:
        print(f"| {n} | {rec_mb:.1f} | {r['build_s']:.2f} | {r['build_s'] - fixed:.2f} | {r['rss_mb']:.0f} "
              f"| {r['check_s']:.3f} ({'current' if r['current'] else 'STALE'}) | {mb:.1f} | {ms:.0f} |")  # fmt: skip
    shutil.rmtree(tmp, ignore_errors=True)


if __name__ == "__main__":
    main()
