"""Where the gap of the `dense` planner instances lies (issue 13): measurements, not a target.

Per seeded instance (`bench_planner.instance("dense", n, m, seed)`), after a 10 s call of the
optimal planner (a budget of 10 work units, 1 CP-SAT worker; its makespan is the incumbent U, its
bound B; the pair models below keep a wall limit and 2 threads):
- partitions: how many contiguous X-partitions have every block's valid lower bound (the
  relaxation's block oracle, exact Held-Karp values where computed) below U. Every plan better
  than U uses one of them, so when there are few the gap is a question of orders and timing
  inside a few fixed partitions, not of the partition;
- orders: on the best of them, per arm, how many orders of its block run (without waits) in
  at most U - 1 ticks, counted exactly by a depth-first walk pruned with a reverse Held-Karp
  table (capped at CAP). An enumeration of order combinations is hopeless where this is large;
- pairs: on the same partition, per pair of adjacent arms, the interaction model of
  `planners/sequencer.py` without stays, restricted to the two arms (picks of fruit closer than
  Delta at different times, with a stop-to-stop room to pass less one tick, as first measured) solved
  by CP-SAT for PAIR_S seconds: its status, best solution and proven bound, in ticks.

Run: PYTHONPATH=src .venv/bin/python benchmarks/probe_dense_gap.py [--n 40] [--m 4] [--seeds 0 1 2]
"""

from __future__ import annotations

import argparse

import numpy as np

from bench_planner import PEER_THREADS, THREADS, instance
from harvestbench.planners import Instance
from harvestbench.planners.optimal import plan_optimal
from harvestbench.planners.relaxation import BlockOracle, _hk_tables, partitions_below
from harvestbench.planners.sequencer import InteractionOrders

CAP = 100_000
PAIR_S = 2.0


def orders_within(inst: Instance, arm: int, nodes: list[int], limit: int) -> int:
    """Orders of `nodes` from the arm's home that take at most `limit` ticks (capped at CAP)."""
    t = len(nodes)
    idx = np.asarray(nodes)
    step = inst.fruit_ticks[np.ix_(idx, idx)].astype(np.int64)
    # rest[M, q]: least ticks of a path from q over M (q in M)
    rest, _ = _hk_tables(np.zeros(t, np.int64), step.T.copy())
    full = (1 << t) - 1
    count = 0

    def walk(mask: int, last: int, ticks: int) -> None:
        nonlocal count
        if mask == full:
            count += 1
            return
        for q in range(t):
            if count >= CAP:
                return
            if not mask >> q & 1:
                c = ticks + int(inst.home_ticks[arm, nodes[q]] if last < 0 else step[last, q])
                if c + rest[full ^ mask, q] <= limit:
                    walk(mask | (1 << q), q, c)

    walk(0, -1, 0)
    return count


def pair_relaxation(inst: Instance, blocks: list[list[int]], k: int, upper: int, floor: int) -> str:
    from ortools.sat.python import cp_model

    only = [blk if a in (k, k + 1) else [] for a, blk in enumerate(blocks)]
    model = InteractionOrders(inst, only, upper, floor, stays=False, room_rest=1)  # the picks-only model
    solver = cp_model.CpSolver()
    solver.parameters.max_time_in_seconds = PAIR_S
    solver.parameters.num_workers = PEER_THREADS
    status = solver.solve(model.model)
    found = status in (cp_model.OPTIMAL, cp_model.FEASIBLE)
    best = int(solver.objective_value) if found else "-"
    return f"{solver.status_name(status).lower()} {best} >= {int(solver.best_objective_bound) if found else floor}"


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--n", type=int, default=40)
    ap.add_argument("--m", type=int, default=4)
    ap.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2])
    args = ap.parse_args()
    print("| seed | U | B | gap | partitions below U | orders per arm within U - 1 | pairs: status best >= bound |")
    print("|---|---|---|---|---|---|---|")
    for seed in args.seeds:
        inst = instance("dense", args.n, args.m, seed)
        rep = plan_optimal(inst, time_limit_s=10.0, threads=THREADS).report
        upper, bound = round(rep.makespan_s / inst.tick), round(rep.bound_makespan_s / inst.tick)
        oracle = BlockOracle(inst, upper)
        parts = partitions_below(oracle, args.m, upper)
        orders, pairs = "-", "-"
        if parts:
            floor, best = parts[0]
            blocks = [oracle.order[i:j] for i, j in best]
            counts = [orders_within(inst, k, blk, upper - 1) for k, blk in enumerate(blocks)]
            orders = ", ".join(f">={c}" if c >= CAP else str(c) for c in counts)
            pairs = "; ".join(pair_relaxation(inst, blocks, k, upper, floor) for k in range(args.m - 1))
        print(f"| {seed} | {upper} | {bound} | {rep.gap:.2%} | {len(parts)} | {orders} | {pairs} |", flush=True)


if __name__ == "__main__":
    main()
