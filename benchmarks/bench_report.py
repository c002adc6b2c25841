"""Report scale: a run of thousands of samples -> tables, figures and report.html, and the time
headless Chromium takes to load and render that page (target: a large run stays responsive,
measured as the ratio of its load time to a 100-sample run's).

The records are real: one small planner run is made, then its model-shaped records are
replicated over variants, zones and repeats (fresh keys, the same scenes), as a large ablation
run would have them. Run: .venv/bin/python benchmarks/bench_report.py
"""

from __future__ import annotations

import json
import shutil
import subprocess
import tempfile
import time
from pathlib import Path

from harvestbench.experiments import RunConfig, run_experiment
from harvestbench.records import RECORDS, read_records
from harvestbench.report.build import build_report


def fake_model_records(base: list[dict], n: int) -> list[dict]:
    reply = json.dumps({"trajectory_steps_meters": {"Arm_1": [[0.0, 3.0, 0.0]] * 8, "Arm_2": [], "Arm_3": []}})
    out = []
    for i in range(n):
        rec = json.loads(json.dumps(base[i % len(base)]))
        rec["key"] = f"bench{i:06d}"
        rec["sample"].update(kind="model", method=f"model-{i % 7}", variant=f"V{1 + i % 6}", repeat=i)
        plan = {"trajectory_steps_meters": {"Arm_1": [[0.0, 3.0, 0.0]] * 8, "Arm_2": [], "Arm_3": []}}
        rec.update(plan=plan, reply=reply * 3, usage={"total_tokens": 1500}, cost_usd=0.004, solver=None)
        out.append(rec)
    return out


def load_ms(chromium: str, html: Path, profile: Path) -> float:
    flags = ["--headless", "--no-sandbox", "--disable-gpu", "--no-first-run", "--disable-background-networking",
             "--disable-component-update", "--disable-sync", f"--user-data-dir={profile}", "--dump-dom"]  # fmt: skip
    t0 = time.perf_counter()
    out = subprocess.run([chromium, *flags, html.as_uri()], capture_output=True, text=True, timeout=300).stdout
    assert 'data-rendered="yes"' in out
    return (time.perf_counter() - t0) * 1000


def main() -> None:
    tmp = Path(tempfile.mkdtemp())
    cfg = RunConfig(name="bench", datasets=["synthetic-apple", "synthetic-citrus"], limit=30, planners=["zone"],
                    models=[], figures=["harvested_vs_delta"])  # fmt: skip
    run_experiment(cfg, tmp / "base", [], argv=["bench"])
    base = [r.to_json() for r in read_records(tmp / "base")]
    chromium = shutil.which("chromium")
    print("| samples | report build s | report.html MB | Chromium load+render ms |")
    print("|---|---|---|---|")
    first = None
    for n in (100, 3000):
        d = tmp / f"run{n}"
        d.mkdir()
        shutil.copy(tmp / "base" / "config.yaml", d / "config.yaml")
        with (d / RECORDS).open("w") as fh:
            for rec in [*base, *fake_model_records(base, n - len(base))]:
                fh.write(json.dumps(rec) + "\n")
        t0 = time.perf_counter()
        html = build_report(d)
        build = time.perf_counter() - t0
        ms = load_ms(chromium, html, tmp / f"profile{n}") if chromium else float("nan")
        first = first or ms
        print(f"| {n} | {build:.1f} | {html.stat().st_size / 2**20:.1f} | {ms:.0f} ({ms / first:.2f}x) |")
    shutil.rmtree(tmp, ignore_errors=True)


if __name__ == "__main__":
    main()
