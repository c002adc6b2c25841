"""The optimal planner: time to a proven optimum, and what coordination buys.

Part 1: time to a proven optimal makespan (stage 1 or the Benders loop) versus fruit count and
arm count, median and worst over seeds, on 2 solver threads, 10 s limit per instance.
Part 2: makespan of optimal / zone / greedy on the synthetic suites, by fruit-count group and
arm count, as ratios in the same run (zone and greedy over optimal, on scenes where all three
pick every fruit; zone plans that collide at zone borders are kept and counted).

Run: .venv/bin/python benchmarks/bench_planner.py [--quick]
"""

from __future__ import annotations

import random
import statistics
import sys
import time

from harvestbench.data.suites import fruit_group, load_suite
from harvestbench.metrics import score_plan
from harvestbench.planners import Instance, run_planner
from harvestbench.planners.optimal import plan_optimal
from harvestbench.robot import RobotConfig

LIMIT_S = 10.0


def proof_times(fruits: list[int], arms: list[int], seeds: int) -> None:
    print(f"time to a proven optimal makespan, {seeds} seeds, limit {LIMIT_S:.0f} s, 2 threads")
    print("  fruit x arms : median s / worst s / proven")
    for n in fruits:
        for m in arms:
            times, proven = [], 0
            for seed in range(seeds):
                rng = random.Random(1000 * seed + 10 * n + m)
                width = 0.3 * m + 0.4
                pts = [(rng.uniform(-width, width), rng.uniform(2.5, 3.5), rng.uniform(-0.7, 0.7)) for _ in range(n)]
                inst = Instance.build(pts, RobotConfig.uniform(m))
                t = time.perf_counter()
                rep = plan_optimal(inst, time_limit_s=LIMIT_S, threads=2).report
                elapsed = time.perf_counter() - t
                if rep.status == "optimal":
                    proven += 1
                    times.append(rep.extra.get("time_to_bound_proof_s", elapsed))
                else:
                    times.append(LIMIT_S)
            print(
                f"  {n:>5d} x {m:<4d}: {statistics.median(times):6.2f} / {max(times):6.2f} / {proven}/{seeds}",
                flush=True,
            )


def coordination(n_scenes: int, arms: list[int]) -> None:
    print(f"\nmakespan by planner on the synthetic suites ({n_scenes} scenes each), ratio to optimal")
    print("  arms group   n   optimal s   zone/opt  greedy/opt  zone collisions")
    for m in arms:
        robot = RobotConfig.uniform(m)
        rows: dict[str, list[tuple[float, float, float, bool]]] = {}
        for suite in ("synthetic-apple", "synthetic-citrus"):
            for scene in load_suite(suite, n_scenes):
                inst = Instance.from_scene(scene, robot)
                scores = {}
                for name in ("optimal", "zone", "greedy"):
                    res = run_planner(name, inst, time_limit_s=3.0)
                    scores[name] = (score_plan(scene, res.plan, robot), res.report.n_picked)
                if any(p < inst.n for _, p in scores.values()):
                    continue
                z = scores["zone"][0]
                rows.setdefault(fruit_group(inst.n), []).append(
                    (
                        scores["optimal"][0].makespan_s,
                        z.makespan_s,
                        scores["greedy"][0].makespan_s,
                        z.kinematic_collision,
                    )
                )
        for group in ("<5", "5-10", ">10"):
            r = rows.get(group, [])
            if not r:
                continue
            opt = statistics.mean(a for a, _, _, _ in r)
            zr = statistics.mean(b / a for a, b, _, _ in r)
            gr = statistics.mean(c / a for a, _, c, _ in r)
            coll = sum(d for *_, d in r)
            print(
                f"  {m:>4d} {group:>5s} {len(r):>3d}  {opt:9.2f}  {zr:9.3f}  {gr:10.3f}  {coll:>4d}/{len(r)}",
                flush=True,
            )


if __name__ == "__main__":
    quick = "--quick" in sys.argv
    proof_times([5, 10, 20] if quick else [5, 10, 20, 30, 40], [2, 4] if quick else [2, 3, 4, 6], 3 if quick else 5)
    coordination(6 if quick else 30, [2, 3] if quick else [2, 3, 4])
