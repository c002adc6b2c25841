"""Planning an arm array (docs/spec.md section 3.1): R rows of C arms, each row on its own rail in
its own Z band. Rows never interact, so an array's plan is one plan per row: each row is a
one-row instance of its band's fruit (its own C arms and homes, the workspace cut to the band),
planned by any instance planner, and the row plans are joined, arm `(r - 1) C + c` being column c
of row r. The array's makespan is the largest row makespan; its least makespan is the largest of
the rows' least makespans, so the largest row bound is a proven bound of the array, and the plan
is optimal when its makespan meets it.

Each row gets an equal share of the sample's deterministic budget (and of its wall-clock stop),
so a sample's budget is the same whatever its layout.
"""

from __future__ import annotations

import dataclasses
import re
from collections.abc import Callable, Sequence
from typing import Any

import numpy as np

from harvestbench.plan import Plan
from harvestbench.planners.instance import Instance
from harvestbench.planners.report import PlannerReport, PlannerResult, PlanStatus
from harvestbench.robot import band_of
from harvestbench.verify import execute

PROOF_TOLERANCE_S = 1e-9
_FRUIT = re.compile(r"fruit_([0-9]+)")


@dataclasses.dataclass(frozen=True)
class Row:
    """One row of an array instance: the fruit of its band (indices into the array's) and its instance."""

    index: int  # 0-based, bottom first
    fruit: tuple[int, ...]
    inst: Instance


def row_instances(inst: Instance) -> list[Row]:
    """The one-row instance of every row: the fruit whose height is in the row's band (a point
    above or below the workspace goes to the top or bottom row), the row's homes, and the
    workspace cut to the band."""
    robot = inst.robot
    c = robot.cols
    members: list[list[int]] = [[] for _ in range(robot.rows)]
    for f in range(inst.n):
        members[band_of(float(inst.points[f, 2]), inst.bands)].append(f)
    one_row = dataclasses.replace(robot, num_arms=c, rows=1)
    out = []
    for r, idx in enumerate(members):
        lo, hi = inst.bands[r]
        ws = dataclasses.replace(inst.workspace, z_min=lo, z_max=hi)
        homes = inst.homes[r * c : (r + 1) * c]
        sub = Instance(inst.points[idx].reshape(-1, 3), inst.detach[idx], one_row, ws, homes, inst.tick, ((lo, hi),))
        out.append(Row(r, tuple(idx), sub))
    return out


def plan_array(
    inst: Instance, plan_row: Callable[[Instance, float, float | None], PlannerResult], time_limit_s: float,
    wall_limit_s: float | None,
) -> PlannerResult:  # fmt: skip
    """Every row planned by `plan_row(row instance, budget, wall stop)` with an equal share of the
    budget, joined into the array's plan and report."""
    rows = row_instances(inst)
    share = time_limit_s / len(rows)
    wall = None if wall_limit_s is None else wall_limit_s / len(rows)
    results = [plan_row(row.inst, share, wall) for row in rows]
    report = join_reports(inst, rows, [r.report for r in results])
    plan = join_plans(inst, rows, [r.plan for r in results], report)
    return PlannerResult(plan, report)


def _asap_starts(plan: Plan, inst: Instance) -> tuple[tuple[float, ...], ...]:
    """Each move's start when a row's plan runs as soon as it can (a row plan without a schedule)."""
    detach = [[float(inst.detach[int(np.argmin(np.linalg.norm(inst.points - np.asarray(p), axis=1)))]) for p in arm]
              for arm in plan.waypoints]  # fmt: skip
    ex = execute(plan, inst.homes, inst.robot, inst.workspace.y_retract, detach)
    starts: list[list[float]] = [[] for _ in range(plan.num_arms)]
    for pk in ex.picks:
        starts[pk.arm - 1].append(round(pk.move_start, 6))
    return tuple(tuple(s) for s in starts)


def join_plans(inst: Instance, rows: Sequence[Row], plans: Sequence[Plan], report: PlannerReport) -> Plan:
    """The array's plan: the rows' arms in order (bottom row first), their fruit renamed to the
    array's, and a schedule where some row has one (the others' moves as soon as they can)."""
    waypoints = tuple(arm for p in plans for arm in p.waypoints)
    schedule = None
    if any(p.schedule is not None for p in plans):
        schedule = tuple(
            arm for p, row in zip(plans, rows, strict=True) for arm in (p.schedule or _asap_starts(p, row.inst))
        )
    order: dict[str, Any] = {}
    c = inst.robot.cols
    for row, p in zip(rows, plans, strict=True):
        for k in range(c):
            names = p.picking_order.get(f"Arm_{k + 1}", [])
            order[f"Arm_{row.index * c + k + 1}"] = (
                [_renamed(n, row.fruit) for n in names] if isinstance(names, list) else names
            )
    return Plan(
        inst.m,
        waypoints,
        schedule,
        picking_order=order,
        workspace_metadata={"detected_width_m": round(inst.workspace.width, 6), "num_arms": inst.m},
        reasoning=f"{report.planner} planner, per row of the arm array",
        extra={"solver": report.to_json()},
    )


def _renamed(name: Any, fruit: Sequence[int]) -> Any:
    m = _FRUIT.fullmatch(name) if isinstance(name, str) else None
    if m is None or not 1 <= int(m.group(1)) <= len(fruit):
        return name
    return f"fruit_{fruit[int(m.group(1)) - 1] + 1}"


def _joined_status(values: Sequence[str], proven: bool) -> str:
    if proven:
        return "optimal"
    for worst in ("unknown", "infeasible"):
        if worst in values:
            return worst
    return values[0] if len(set(values)) == 1 and values[0] != "optimal" else "feasible"


def join_reports(inst: Instance, rows: Sequence[Row], reports: Sequence[PlannerReport]) -> PlannerReport:
    """The array's report: makespan the largest row makespan, bound the largest row bound (a
    proven bound when every row's is), proven optimal when the makespan meets it and every row
    picks all its fruit; sums of distance, fruit, time and work; each row's report under `rows`."""
    mk = max((r.makespan_s for r in reports), default=0.0)
    valid = all(r.bound_valid for r in reports)
    bound = max((r.bound_makespan_s for r in reports), default=0.0)
    picked_all = all(r.n_picked == r.n_fruit for r in reports)
    proven = valid and picked_all and mk <= bound + PROOF_TOLERANCE_S and all(r.status != "unknown" for r in reports)
    status: PlanStatus = _joined_status([r.status for r in reports], proven)  # type: ignore[assignment]
    proofs = [r.proof_time_s for r in reports]
    stops = [r.stopped_by for r in reports]
    r_n, c = inst.robot.rows, inst.robot.cols
    notes = [f"row {row.index + 1}: {r.note}" for row, r in zip(rows, reports, strict=True) if r.note]
    extra: dict[str, Any] = {
        "layout": [r_n, c],
        "partition": inst.robot.partition,
        "rows": [
            {"row": row.index + 1, "band_m": list(row.inst.bands[0]), "n_fruit": r.n_fruit, "makespan_s": r.makespan_s,
             "bound_makespan_s": r.bound_makespan_s, "status": r.status, "stopped_by": r.stopped_by}
            for row, r in zip(rows, reports, strict=True)
        ],
    }  # fmt: skip
    parks = [r.extra.get("parking_waypoints") for r in reports]
    if any(isinstance(p, int) and p > 0 for p in parks):
        extra["parking_waypoints"] = sum(p for p in parks if isinstance(p, int))
    bound_s = min(bound, mk) if valid else 0.0
    return PlannerReport(
        reports[0].planner,
        status,
        mk,
        sum(r.distance_m for r in reports),
        sum(r.n_fruit for r in reports),
        sum(r.n_picked for r in reports),
        bound_s,
        (mk - bound_s) / mk if valid and mk > 0 else 0.0,
        sum(r.solve_time_s for r in reports),
        sum(r.iterations for r in reports),
        f"{r_n} rows x {c} arms, each row planned alone" + (f"; {'; '.join(notes)}" if notes else ""),
        extra,
        makespan_status=status,
        distance_status=reports[0].distance_status if len({r.distance_status for r in reports}) == 1 else "feasible",
        proof_time_s=sum(p for p in proofs if p is not None) if proven and None not in proofs else None,
        bound_valid=valid,
        stopped_by="wall_limit" if "wall_limit" in stops else "work_limit" if "work_limit" in stops else "proved",
        work_units=sum(r.work_units for r in reports),
    )
