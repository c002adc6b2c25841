"""How the planner's deterministic work units relate to seconds (docs/performance.md, "Deterministic
budgets").

Part 1 (`costs`): the work outside CP-SAT, per kind of `planners.budget.COST`: the CPU seconds of
one counted operation, timed here (process time, best of three, so another process on the machine
does not count), against the cost the budget charges for it.
Part 2 (`ratio`): whole planner calls (one CP-SAT worker) on seeded benchmark instances: the work
units a call spent against its wall seconds and its CPU seconds (median and spread of seconds per
unit), and within that, CP-SAT's own deterministic time against the wall time CP-SAT reports.

Run: .venv/bin/python benchmarks/probe_budget.py [--part costs|ratio|all] [--limit 10]
"""

from __future__ import annotations

import argparse
import statistics
import time
from collections.abc import Callable
from typing import Any

from bench_planner import instance
from harvestbench.planners import budget as budget_mod
from harvestbench.planners.budget import COST, Budget
from harvestbench.planners.chain import chain_plan
from harvestbench.planners.optimal import plan_optimal
from harvestbench.planners.partition import equal_count_plan, partition_dp, x_order
from harvestbench.planners.relaxation import BlockOracle, held_karp, hk_ops, relaxation
from harvestbench.planners.sequencer import InteractionOrders


def _best(fn: Callable[[], Any], repeats: int = 3) -> float:
    """CPU seconds of this process (one core's work, whatever else the machine runs), best of 3."""
    out = []
    for _ in range(repeats):
        t = time.process_time()
        fn()
        out.append(time.process_time() - t)
    return min(out)


def costs() -> None:
    print("| kind | counted ops | CPU s (best of 3) | s per op | charged per op | charged / CPU s |")
    print("|---|---:|---:|---:|---:|---:|")
    inst = instance("dense", 40, 4, 1)
    order = x_order(inst)

    def row(kind: str, ops: float, wall: float) -> None:
        charged = ops * COST[kind]
        print(f"| {kind} | {ops:.3g} | {wall:.3f} | {wall / ops:.2e} | {COST[kind]:.2e} | {charged / wall:.2f} |")

    for t in (12, 14):
        row("hk", hk_ops(t), _best(lambda t=t: held_karp(inst, 0, order[:t])))
    # the chain programme: labels and ticks together, as charged
    oracle = BlockOracle(inst, max(inst.arm_ticks(k, s) for k, s in enumerate(equal_count_plan(inst))))
    relax = relaxation(inst, oracle)
    blocks = [oracle.order[i:j] for i, j in relax.blocks]
    meter = Budget(1e9)
    wall = _best(lambda: chain_plan(inst, blocks, relax.bound_ticks + 30, 0, meter))
    charged = meter.spent / 3
    print(f"| chain (label + tick) | - | {wall:.3f} | - | - | {charged / wall:.2f} |")
    m = InteractionOrders(inst, blocks, 3 * oracle.limit, relax.bound_ticks, stays=False, room_rest=1)
    n_con = len(m.model.proto.constraints)
    row(
        "constraint",
        n_con,
        _best(lambda: InteractionOrders(inst, blocks, 3 * oracle.limit, relax.bound_ticks, stays=False, room_rest=1)),
    )
    row("dp", inst.n * inst.n * inst.m, _best(lambda: partition_dp(inst, separated=True)))


def ratio(limit: float) -> None:
    solves: list[tuple[float, float]] = []
    plain = budget_mod.Budget.solve

    def spy(self: Budget, solver: Any, model: Any, callback: Any = None, floor: float = 0.0) -> Any:
        status = plain(self, solver, model, callback, floor)
        solves.append((float(solver.deterministic_time), float(solver.wall_time)))
        return status

    budget_mod.Budget.solve = spy  # type: ignore[method-assign]
    rows = [("standard", 20, 4), ("standard", 30, 4), ("standard", 40, 4), ("dense", 40, 4)]
    print("| instance | stopped by | work units | wall s | CPU s | CPU s per unit | CP-SAT det | CP-SAT wall s |")
    print("|---|---|---:|---:|---:|---:|---:|---:|")
    per_unit: list[float] = []
    wall_per_unit: list[float] = []
    cp_per_unit: list[float] = []
    for family, n, m in rows:
        for seed in range(3):
            solves.clear()
            cpu = time.process_time()
            rep = plan_optimal(instance(family, n, m, seed), time_limit_s=limit).report
            cpu = time.process_time() - cpu
            det = sum(d for d, _ in solves)
            cp_wall = sum(w for _, w in solves)
            per_unit.append(cpu / rep.work_units)
            wall_per_unit.append(rep.solve_time_s / rep.work_units)
            if det > 0:
                cp_per_unit.append(cp_wall / det)
            print(
                f"| {family} {n} x {m} seed {seed} | {rep.stopped_by} | {rep.work_units:.2f} | {rep.solve_time_s:.2f} "
                f"| {cpu:.2f} | {cpu / rep.work_units:.2f} | {det:.2f} | {cp_wall:.2f} |",
                flush=True,
            )
    for name, vals in (("CPU", per_unit), ("wall", wall_per_unit)):
        q = statistics.quantiles(vals, n=4)
        print(
            f"\n{name} s per work unit: median {statistics.median(vals):.2f}, quartiles {q[0]:.2f} / {q[2]:.2f}, "
            f"range {min(vals):.2f} - {max(vals):.2f} ({len(vals)} calls)"
        )
    print(
        f"CP-SAT wall s per deterministic unit: median {statistics.median(cp_per_unit):.2f}, "
        f"range {min(cp_per_unit):.2f} - {max(cp_per_unit):.2f}"
    )


if __name__ == "__main__":
    ap = argparse.ArgumentParser()
    ap.add_argument("--part", choices=["costs", "ratio", "all"], default="all")
    ap.add_argument("--limit", type=float, default=10.0)
    args = ap.parse_args()
    if args.part in ("costs", "all"):
        costs()
    if args.part in ("ratio", "all"):
        ratio(args.limit)
