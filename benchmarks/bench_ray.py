"""Scale-out on Ray: one planner-heavy study (the optimal planner on the synthetic scenes of more
than 10 fruit, 3 and 4 arms, 1 CP-SAT thread per task) run three times in this process: on the
local executor, on a local Ray cluster with one worker CPU, and on one with a one-CPU worker node
per core (the head node has no CPU, so every task runs on a worker node). Each Ray run is
preceded by a warm-up run of a few samples (worker processes started, modules imported).

Reports wall times, the scaling efficiency (speed-up of N worker CPUs over one, divided by N;
goal >= 0.85), the ratio to the local executor, and the per-task overhead of the one-CPU cluster
(its wall time minus the planning time the records report, per task). Checks that the three
runs give the same metrics.

Run: .venv/bin/python benchmarks/bench_ray.py [--samples 48] [--time-limit 2]
"""

from __future__ import annotations

import argparse
import json
import os
import tempfile
import time
from pathlib import Path
from typing import Any

# Ray would replace 127.0.0.1 by the machine's address; the clusters here stay on loopback.
os.environ.setdefault("RAY_ENABLE_WINDOWS_OR_OSX_CLUSTER", "0")

LOOPBACK: dict[str, Any] = {"node_ip_address": "127.0.0.1"}


def _config(root: Path, name: str, time_limit_s: float) -> Any:
    from harvestbench.experiments.config import load_config

    cfg = {
        "name": name,
        "datasets": ["synthetic-apple", "synthetic-citrus"],
        "fruit_groups": [">10"],
        "planners": ["optimal"],
        "models": [],
        "arms": [3, 4],
        "threads": 1,
        "time_limit_s": time_limit_s,
    }
    path = root / f"{name}.yaml"
    path.write_text(json.dumps(cfg))
    return load_config(path)


def _run(cfg: Any, run_dir: Path, executor: Any, samples: list[Any]) -> tuple[float, list[Any]]:
    """Wall time of running `samples`, and their records (emitted to a list; no progress bar)."""
    from harvestbench.experiments.executors import RunContext

    records: list[Any] = []
    t = time.perf_counter()
    executor.run(samples, RunContext(cfg), records.append)
    return time.perf_counter() - t, records


def _cluster(worker_cpus: int) -> Any:
    import ray
    from ray.cluster_utils import Cluster

    c = Cluster(initialize_head=True, head_node_args={"num_cpus": 0, "include_dashboard": False, **LOOPBACK})
    for _ in range(worker_cpus):
        c.add_node(num_cpus=1, **LOOPBACK)
    c.wait_for_nodes()
    ray.init(address=c.address, log_to_driver=False)
    return c


def main(n_samples: int = 48, time_limit_s: float = 2.0) -> None:
    import ray

    from harvestbench.data.samples import samples_of
    from harvestbench.experiments.executors.local import LocalExecutor
    from harvestbench.experiments.executors.ray_executor import RayExecutor

    cores = len(os.sched_getaffinity(0))
    root = Path(tempfile.mkdtemp(prefix="bench-ray-"))
    cfg = _config(root, "bench-ray", time_limit_s)
    all_samples = samples_of(cfg, [])
    samples, warm = all_samples[:n_samples], all_samples[n_samples : n_samples + 2 * cores]
    if len(samples) < n_samples:
        raise SystemExit(f"the study has only {len(samples)} samples")
    print(f"Ray scale-out: {len(samples)} optimal-planner samples (scenes > 10 fruit, 3-4 arms), "
          f"{time_limit_s:g} s limit, 1 CP-SAT thread per task, {cores} cores, ray {ray.__version__}")  # fmt: skip

    t_local, local = _run(cfg, root / "local", LocalExecutor(), samples)
    plan_s = sum(r.latency_s for r in local)
    print(f"  local executor           : {t_local:6.1f} s ({plan_s:.1f} s in the planner, "
          f"{plan_s / len(local):.2f} s per sample, mean)")  # fmt: skip
    walls: dict[int, float] = {}
    runs: dict[int, list[Any]] = {}
    for worker_cpus in sorted({1, cores}):
        t0 = time.perf_counter()
        cluster = _cluster(worker_cpus)
        started = time.perf_counter() - t0
        try:
            executor = RayExecutor(cpus_per_task=1)
            _run(cfg, root / f"warm-{worker_cpus}", executor, warm)
            walls[worker_cpus], runs[worker_cpus] = _run(cfg, root / f"ray-{worker_cpus}", executor, samples)
        finally:
            ray.shutdown()
            cluster.shutdown()
        in_tasks = sum(r.latency_s for r in runs[worker_cpus])
        print(f"  ray, {worker_cpus} worker CPU(s)       : {walls[worker_cpus]:6.1f} s "
              f"({in_tasks:.1f} s in the planner; cluster start {started:.1f} s, not counted)")  # fmt: skip
    one, many = walls[1], walls[cores]
    speedup = one / many
    overhead = (one - sum(r.latency_s for r in runs[1])) / len(samples)
    print(f"  speed-up {cores} worker CPUs over 1: {speedup:.2f}x; scaling efficiency {speedup / cores:.2f} "
          f"(goal >= 0.85)")  # fmt: skip
    print(f"  ratio to the local executor: {t_local / many:.2f}x ({cores} worker CPUs), {t_local / one:.2f}x (1)")
    print(f"  per-task overhead (1 worker CPU: wall minus planner time, per task): {overhead * 1000:.0f} ms")
    _compare(local, runs)


def _compare(local: list[Any], runs: dict[int, list[Any]]) -> None:
    """Which samples got other metrics on Ray than on the local executor, and why they may: a
    search stopped by its time limit (makespan or distance not proven) depends on timing."""
    by_key = {r.key: r for r in local}

    def settled(r: Any) -> bool:
        solver = r.solver.to_json() if r.solver else {}
        return bool(solver.get("status") == "optimal" and solver.get("distance_proven"))

    proven = {k for k, r in by_key.items() if settled(r)}
    differ: dict[str, set[str]] = {}
    for rs in runs.values():
        for r in rs:
            mine = r.metrics.to_json() if r.metrics else {}
            theirs = by_key[r.key].metrics.to_json() if by_key[r.key].metrics else {}
            keys = {k for k in mine.keys() | theirs.keys() if mine.get(k) != theirs.get(k)}
            if keys:
                differ.setdefault(r.key, set()).update(keys)
    fields = sorted({k for ks in differ.values() for k in ks})
    print(
        f"  metrics equal to the local executor's: {len(proven - differ.keys())}/{len(proven)} samples with "
        f"makespan and distance proven; of the {len(by_key) - len(proven)} others (time limit reached), "
        f"{len(differ.keys() - proven)} differ in {', '.join(fields) or 'nothing'}"
    )


if __name__ == "__main__":
    ap = argparse.ArgumentParser()
    ap.add_argument("--samples", type=int, default=48)
    ap.add_argument("--time-limit", type=float, default=2.0)
    args = ap.parse_args()
    main(args.samples, args.time_limit)
