"""Planners that need no model: the optimal planner and its baselines, by name. Each plans an
`Instance`; the planner table (`harvestbench.methods.PLANNERS`) wraps them for scenes, and the
Traditional pipeline plans its perceived fruit with one of them."""

from __future__ import annotations

from typing import Any, Protocol

from harvestbench.planners.budget import Budget
from harvestbench.planners.instance import Instance
from harvestbench.planners.report import PlannerReport, PlannerResult
from harvestbench.table import Table


class InstancePlanner(Protocol):
    def __call__(
        self,
        inst: Instance,
        *,
        time_limit_s: float,
        threads: int,
        tie_break: bool,
        distance_time_s: float,
        wall_limit_s: float | None,
    ) -> PlannerResult: ...


def _optimal(inst: Instance, **kw: Any) -> PlannerResult:
    from harvestbench.planners.optimal import plan_optimal

    return plan_optimal(inst, **kw)


def _zone(inst: Instance, **_: Any) -> PlannerResult:
    from harvestbench.planners.baselines import plan_zone

    return plan_zone(inst)


def _greedy(
    inst: Instance, *, time_limit_s: float, threads: int, wall_limit_s: float | None, **_: Any
) -> PlannerResult:
    from harvestbench.planners.baselines import plan_greedy

    return plan_greedy(inst, time_limit_s=time_limit_s, threads=threads, wall_limit_s=wall_limit_s)


def _xzone_bottom_up(inst: Instance, **_: Any) -> PlannerResult:
    from harvestbench.planners.baselines import plan_zone

    return plan_zone(inst, order="bottom-up")


# The planners of an instance, by name (their rows in tables are the planner table's entries).
INSTANCE_PLANNERS: Table[InstancePlanner] = Table("planner")
for _name, _fn in (("optimal", _optimal), ("zone", _zone), ("greedy", _greedy), ("xzone-bottom-up", _xzone_bottom_up)):
    INSTANCE_PLANNERS.register(_name, _fn)


def run_planner(
    name: str,
    inst: Instance,
    time_limit_s: float = 10.0,
    threads: int = 1,
    tie_break: bool = False,
    distance_time_s: float = 2.0,
    wall_limit_s: float | None = None,
) -> PlannerResult:
    """Run an instance planner by name within a deterministic work budget of `time_limit_s`
    units (`planners.budget`), `threads` CP-SAT workers and the wall-clock safety stop
    `wall_limit_s` (None: 10 times the budget); `tie_break`, `distance_time_s`: optimal planner only.
    An arm array (rows > 1) is planned row by row (`planners.arrays`), the budget shared equally."""
    planner = INSTANCE_PLANNERS[name]
    if inst.robot.rows > 1:
        from harvestbench.planners.arrays import plan_array

        def plan_row(row: Instance, budget: float, wall: float | None) -> PlannerResult:
            return planner(row, time_limit_s=budget, threads=threads, tie_break=tie_break,
                           distance_time_s=distance_time_s / inst.robot.rows, wall_limit_s=wall)  # fmt: skip

        return plan_array(inst, plan_row, time_limit_s, wall_limit_s)
    return planner(
        inst,
        time_limit_s=time_limit_s,
        threads=threads,
        tie_break=tie_break,
        distance_time_s=distance_time_s,
        wall_limit_s=wall_limit_s,
    )


__all__ = [
    "INSTANCE_PLANNERS",
    "Budget",
    "Instance",
    "InstancePlanner",
    "PlannerReport",
    "PlannerResult",
    "run_planner",
]
