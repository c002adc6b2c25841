"""Planners that need no model: the optimal planner and its baselines, by name."""

from __future__ import annotations

from harvestbench.planners.budget import Budget
from harvestbench.planners.instance import Instance
from harvestbench.planners.report import PlannerReport, PlannerResult

PLANNER_NAMES = ("optimal", "zone", "greedy", "xzone-bottom-up")


def run_planner(
    name: str,
    inst: Instance,
    time_limit_s: float = 10.0,
    threads: int = 1,
    tie_break: bool = False,
    distance_time_s: float = 2.0,
    wall_limit_s: float | None = None,
) -> PlannerResult:
    """Run a planner by name on an instance within a deterministic work budget of `time_limit_s`
    units (`planners.budget`), `threads` CP-SAT workers and the wall-clock safety stop
    `wall_limit_s` (None: 10 times the budget); `tie_break`, `distance_time_s`: optimal planner only."""
    if name == "optimal":
        from harvestbench.planners.optimal import plan_optimal

        return plan_optimal(
            inst,
            time_limit_s=time_limit_s,
            threads=threads,
            tie_break=tie_break,
            distance_time_s=distance_time_s,
            wall_limit_s=wall_limit_s,
        )
    if name == "zone":
        from harvestbench.planners.baselines import plan_zone

        return plan_zone(inst)
    if name == "greedy":
        from harvestbench.planners.baselines import plan_greedy

        return plan_greedy(inst, time_limit_s=time_limit_s, threads=threads, wall_limit_s=wall_limit_s)
    if name == "xzone-bottom-up":
        from harvestbench.planners.baselines import plan_zone

        return plan_zone(inst, order="bottom-up")
    raise KeyError(f"unknown planner {name!r}; planners: {', '.join(PLANNER_NAMES)}")


__all__ = ["PLANNER_NAMES", "Budget", "Instance", "PlannerReport", "PlannerResult", "run_planner"]
