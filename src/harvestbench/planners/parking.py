"""The parking fallback: one arm picks every fruit while the others wait outside the fruit's X range."""

from __future__ import annotations

import time

import numpy as np

from harvestbench.planners.budget import Budget
from harvestbench.planners.instance import Instance, Sequences
from harvestbench.planners.report import PlannerReport, PlannerResult
from harvestbench.planners.search import simple_bound
from harvestbench.planners.timing import TimingResult, solve_timing

PARK_STEP = 1.0e-7  # work units per n^3 of the one-arm order of a parking plan (its 2-opt)


def parking_plan(inst: Instance, budget: Budget) -> tuple[Instance, Sequences, TimingResult] | None:
    """When idle arms at home leave no room (a narrow scene with many arms): one arm picks every
    fruit while each other arm first moves to a parking waypoint outside the fruit's X range
    (at the retracted plane), so that nobody stays in the way. Tried arm by arm, each try with an
    equal part of `budget`."""
    from harvestbench.planners.partition import best_sequence

    if PARK_STEP * inst.n**3 > budget.left():
        return None  # one arm's 2-opt order over every fruit grows like n^3: not within the window
    gap = inst.robot.min_gap_m + 0.02
    lo, hi = float(inst.points[:, 0].min()), float(inst.points[:, 0].max())
    centre = (lo + hi) / 2.0
    each = budget.work / inst.m
    for w in sorted(range(inst.m), key=lambda k: abs(inst.homes[k][0] - centre)):
        parks, owners = [], []
        for k in range(inst.m):
            if k == w:
                continue
            x = lo - (w - k) * gap if k < w else hi + (k - w) * gap
            parks.append((x, inst.workspace.y_retract, inst.homes[k][2]))
            owners.append(k)
        pts = [tuple(map(float, p)) for p in inst.points] + parks
        # docs/spec.md section 5: a waypoint's detach time is that of the nearest ground-truth fruit
        near = [int(np.argmin(np.linalg.norm(inst.points - np.asarray(p), axis=1))) for p in parks]
        detach = [float(d) for d in inst.detach] + [float(inst.detach[j]) for j in near]
        ext = Instance.build(pts, inst.robot, detach, inst.workspace, inst.tick)
        seqs: Sequences = [[] for _ in range(inst.m)]
        seqs[w] = best_sequence(ext, w, list(range(inst.n)))
        for i, k in enumerate(owners):
            seqs[k] = [inst.n + i]
        timing = solve_timing(ext, seqs, budget.part(each))
        if timing.status in ("optimal", "feasible"):
            return ext, seqs, timing
    return None


def parked_result(
    inst: Instance, parked: tuple[Instance, Sequences, TimingResult], t0: float, iterations: int, budget: Budget
) -> PlannerResult:
    ext, seqs, timing = parked
    dist = sum(ext.arm_distance(k, s) for k, s in enumerate(seqs))
    note = (
        "idle arms at home leave no collision-free plan: one arm picks every fruit while the others "
        "move to parking waypoints (not fruit) first; optimality not proven"
    )
    mk_ticks = timing.makespan_ticks
    bound = min(simple_bound(inst), mk_ticks)
    report = PlannerReport(
        "optimal",
        "feasible",
        mk_ticks * ext.tick,
        dist,
        inst.n,
        inst.n,
        bound * inst.tick,
        (mk_ticks - bound) / mk_ticks if mk_ticks > 0 else 0.0,
        time.perf_counter() - t0,
        iterations,
        note + "; bound: slowest single fruit and work per arm",
        {"distance_proven": False, "parking_waypoints": inst.m - 1},
        makespan_status="feasible",
        distance_status="feasible",
        bound_valid=True,
        stopped_by=budget.stopped_by(False),
        work_units=budget.total_spent,
    )
    plan = ext.to_plan(seqs, timing.starts, {"reasoning": "optimal planner (parking)", "solver": report.to_json()})
    return PlannerResult(plan, report)
