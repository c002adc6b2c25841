"""The two baselines of the optimal planner: `zone` and `greedy`."""

from __future__ import annotations

import time
from typing import Literal

from harvestbench.planners.budget import Budget
from harvestbench.planners.instance import Instance, Sequences
from harvestbench.planners.partition import best_sequence
from harvestbench.planners.relaxation import HK_MAX, blocks_for
from harvestbench.planners.report import PlannerReport, PlannerResult
from harvestbench.planners.timing import FIRST_PLAN_S, solve_timing


def _sequence_exact(inst: Instance, arm: int, fruits: list[int]) -> list[int]:
    """Fastest (then shortest) order of a zone: Held-Karp up to HK_MAX fruit, else 2-opt."""
    if len(fruits) <= 1:
        return list(fruits)
    if len(fruits) <= HK_MAX:
        order = sorted(fruits, key=lambda f: (float(inst.points[f, 0]), f))
        table, _ = blocks_for(inst, arm, 0, order, 1 << 62)
        return table[len(order)][1]
    return best_sequence(inst, arm, fruits)


def _report(name: str, inst: Instance, seqs: Sequences, makespan_ticks: int, t0: float, note: str) -> PlannerReport:
    dist = sum(inst.arm_distance(k, s) for k, s in enumerate(seqs))
    picked = sum(len(s) for s in seqs)
    return PlannerReport(
        name,
        "feasible",
        makespan_ticks * inst.tick,
        dist,
        inst.n,
        picked,
        0.0,
        0.0,
        time.perf_counter() - t0,
        note=note,
    )


def plan_zone(inst: Instance, order: Literal["optimal", "bottom-up"] = "optimal") -> PlannerResult:
    """Equal X segments, one per arm, run as soon as possible: each sequenced optimally (`zone`),
    or visited bottom to top (`xzone-bottom-up`, the simplest baseline).

    No coordination beyond the zones: the plan carries no schedule, and collisions at zone
    borders (arms reaching into each other's clearance) are part of what it shows.
    """
    t0 = time.perf_counter()
    ws = inst.workspace
    width = ws.width / inst.m
    zones: list[list[int]] = [[] for _ in range(inst.m)]
    for f in range(inst.n):
        k = int((float(inst.points[f, 0]) - ws.x_min) / width) if width > 0 else 0
        zones[min(max(k, 0), inst.m - 1)].append(f)
    if order == "optimal":
        name, note = "zone", "equal X zones, optimal order per zone, no timing"
        seqs = [_sequence_exact(inst, k, z) for k, z in enumerate(zones)]
    else:
        name, note = "xzone-bottom-up", "equal X zones, bottom to top, no timing"
        seqs = [sorted(z, key=lambda f: (float(inst.points[f, 2]), float(inst.points[f, 0]))) for z in zones]
    mk = max((inst.arm_ticks(k, s) for k, s in enumerate(seqs)), default=0)
    report = _report(name, inst, seqs, mk, t0, note)
    plan = inst.to_plan(seqs, None, {"reasoning": f"{name} baseline", "solver": report.to_json()})
    return PlannerResult(plan, report)


def greedy_sequences(inst: Instance) -> Sequences:
    """Nearest feasible fruit first.

    The earliest-free arm takes the unpicked fruit it reaches soonest among the feasible ones:
    between its neighbours' current positions (Delta clear of each), and keeping the rail
    order, with Delta to spare, against every fruit already given to another arm. An arm with
    no feasible fruit waits until a neighbour moves; fruit no arm can take stay unpicked.
    """
    gap = inst.robot.min_gap_m
    seqs: Sequences = [[] for _ in range(inst.m)]
    free = [0] * inst.m
    pos = [h[0] for h in inst.homes]
    lo = [float("-inf")] * inst.m  # max X given to each arm
    hi = [float("inf")] * inst.m  # min X given to each arm
    left = set(range(inst.n))
    blocked = [False] * inst.m
    while left and not all(blocked):
        k = min((a for a in range(inst.m) if not blocked[a]), key=lambda a: (free[a], a))
        low = max(
            [lo[a] + (k - a) * gap for a in range(k)] + ([pos[k - 1] + gap] if k > 0 else []),
            default=float("-inf"),
        )
        high = min(
            [hi[a] - (a - k) * gap for a in range(k + 1, inst.m)] + ([pos[k + 1] - gap] if k + 1 < inst.m else []),
            default=float("inf"),
        )
        options = [f for f in left if low <= float(inst.points[f, 0]) <= high]
        if not options:
            blocked[k] = True
            continue
        prev = seqs[k][-1] if seqs[k] else -1
        f = min(options, key=lambda g: (inst.step_ticks(prev, g, k), g))
        seqs[k].append(f)
        left.discard(f)
        x = float(inst.points[f, 0])
        lo[k], hi[k], pos[k] = max(lo[k], x), min(hi[k], x), x
        free[k] += inst.step_ticks(prev, f, k)
        blocked = [False] * inst.m
    return seqs


def plan_greedy(
    inst: Instance, time_limit_s: float = 5.0, threads: int = 1, wall_limit_s: float | None = None
) -> PlannerResult:
    """Greedy sequences, then the least-makespan collision-free waits (CP-SAT timing), within a
    deterministic work budget of `time_limit_s` units (`threads` CP-SAT workers, `wall_limit_s`
    the wall-clock safety stop, as the optimal planner's).

    When the greedy sequences are proven impossible to time collision-free, the last pick of the
    arm with the most picks is dropped until they can; the report says how many fruit were
    picked. Sequences the lower level could not time within the budget are given `FIRST_PLAN_S`
    more; still untimed, the report's status is `unknown` (no plan: not a result).
    """
    t0 = time.perf_counter()
    budget = Budget(time_limit_s, threads, wall_limit_s)
    seqs = greedy_sequences(inst)
    budget.count("candidate", inst.n * inst.m)
    picked_all = sum(len(s) for s in seqs)
    while True:
        given = max(0.1, budget.left())
        timing = solve_timing(inst, seqs, budget.at_least(0.1))
        if timing.status == "unknown" and given < FIRST_PLAN_S:  # past the budget, once
            timing = solve_timing(inst, seqs, budget.at_least(FIRST_PLAN_S))
        if timing.status != "infeasible" or not any(seqs):
            break
        k = max(range(inst.m), key=lambda a: (len(seqs[a]), a))
        seqs[k] = seqs[k][:-1]
    if timing.status == "unknown":
        report = _report("greedy", inst, [[] for _ in seqs], 0, t0, "no collision-free timing found in the budget")
        report.status = report.makespan_status = "unknown"
        report.stopped_by, report.work_units = budget.stopped_by(False), budget.total_spent
        return PlannerResult(inst.to_plan([[] for _ in seqs], [[] for _ in seqs], {}), report)
    starts = timing.starts if timing.status in ("optimal", "feasible") else [[] for _ in seqs]
    if not timing.starts:
        seqs = [[] for _ in seqs]
    picked = sum(len(s) for s in seqs)
    note = "" if picked == inst.n else f"greedy sequences picked {picked} of {inst.n} fruit collision-free"
    if picked_all < inst.n:
        note = note or f"greedy left {inst.n - picked_all} fruit without a rail-order-feasible arm"
    report = _report("greedy", inst, seqs, timing.makespan_ticks, t0, note)
    report.stopped_by, report.work_units = budget.stopped_by(timing.status == "optimal"), budget.total_spent
    plan = inst.to_plan(seqs, starts, {"reasoning": "greedy baseline", "solver": report.to_json()})
    return PlannerResult(plan, report)
