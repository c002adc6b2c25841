"""A rerun with nothing to do: `harvestbench run` on a finished run folder, timed as a user sees it.

One real run is made first through the command line: the synthetic-apple suite's first 10 scenes,
one openai-compatible model answering from a loopback server (bench_query's, 10 ms a call), the
repeats making up `--samples` model samples (default 8,000), concurrency 256, then its report.
Then the same command again, in a fresh process, several times: it reads the config, finds every
sample done in the records, checks the report's stamp and leaves the report as it is. Reported:
the wall time of each rerun command (interpreter start and imports included), its CPU seconds
(user + system: what a loaded machine does not inflate), its peak RSS, and
that it printed "report up to date". Target (issue 25): under 3 s at 8,000 samples.

Run: .venv/bin/python benchmarks/bench_rerun.py [--samples 8000] [--reruns 5]
"""

from __future__ import annotations

import argparse
import multiprocessing
import os
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import bench_query

SCENES = 10


def _write_inputs(tmp: Path, url: str, samples: int) -> tuple[Path, Path]:
    registry = tmp / "models.yaml"
    registry.write_text(
        f"models:\n  load:\n    provider: openai-compatible\n    model_id: fake\n    base_url: {url}/v1\n"
    )
    config = tmp / "rerun.yaml"
    config.write_text(
        f"name: rerun\ndatasets: [synthetic-apple]\nlimit: {SCENES}\nmodels: [load]\n"
        f"repeats: {samples // SCENES}\nconcurrency: 256\ntimeout_s: 60\n"
    )
    return config, registry


def _command(config: Path, registry: Path, run_dir: Path) -> list[str]:
    exe = Path(sys.executable).with_name("harvestbench")
    return [str(exe), "run", str(config), "--out", str(run_dir), "--registry", str(registry), "--no-cache"]


def _timed(cmd: list[str], env: dict[str, str], log: Path) -> tuple[float, float, float, str]:
    """Wall seconds, the child's own CPU seconds and peak RSS (MiB, from `wait4`), its output."""
    with log.open("w") as fh:
        t = time.perf_counter()
        proc = subprocess.Popen(cmd, stdout=fh, stderr=subprocess.STDOUT, env=env)
        _, status, usage = os.wait4(proc.pid, 0)
        wall = time.perf_counter() - t
    proc.returncode = os.waitstatus_to_exitcode(status)
    out = log.read_text()
    if proc.returncode != 0:
        raise SystemExit(f"exit {proc.returncode}: {out}")
    return wall, usage.ru_utime + usage.ru_stime, usage.ru_maxrss / 1024, out


def main(samples: int = 8000, reruns: int = 5) -> dict[str, float]:
    bench_query.DELAY = 0.01  # the server process is forked after this: it answers in 10 ms
    port_q: multiprocessing.Queue = multiprocessing.Queue()  # type: ignore[type-arg]
    stop = multiprocessing.Event()
    server = multiprocessing.Process(target=bench_query._serve, args=(port_q, stop), daemon=True)
    server.start()
    url = port_q.get(timeout=30)
    try:
        with tempfile.TemporaryDirectory() as tmp_name:
            tmp = Path(tmp_name)
            config, registry = _write_inputs(tmp, url, samples)
            env = {**os.environ, "HARVESTBENCH_CACHE": str(tmp / "cache")}
            cmd = _command(config, registry, tmp / "run")
            first, _, _, out = _timed(cmd, env, tmp / "log")
            assert f"{samples} samples" in out, out
            walls, cpus, peaks = [], [], []
            for _ in range(reruns):
                wall, cpu, peak, out = _timed(cmd, env, tmp / "log")
                assert "report up to date" in out and f"{samples} already done" in out, out
                walls.append(wall)
                cpus.append(cpu)
                peaks.append(peak)
    finally:
        stop.set()
        server.join(timeout=10)
    med = statistics.median(walls)
    print(f"rerun of a finished {samples:,}-sample run (first run with its report: {first:.1f} s)")
    print(f"  wall s per rerun: median {med:.2f} (runs {', '.join(f'{w:.2f}' for w in walls)}); target < 3 s")
    each = ", ".join(f"{c:.2f}" for c in cpus)
    print(f"  CPU s per rerun (user + system): median {statistics.median(cpus):.2f} (runs {each})")
    print(f"  peak RSS of the rerun command: {max(peaks):.0f} MiB")
    return {"first_s": first, "rerun_median_s": med, "rerun_cpu_s": statistics.median(cpus)}


if __name__ == "__main__":
    ap = argparse.ArgumentParser()
    ap.add_argument("--samples", type=int, default=8000)
    ap.add_argument("--reruns", type=int, default=5)
    a = ap.parse_args()
    main(a.samples, a.reruns)
