"""What a planner found and how sure it is: the report every planner returns with its plan."""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any, Literal

from harvestbench.plan import Plan

PlanStatus = Literal["optimal", "feasible", "infeasible", "unknown"]  # unknown: no plan found in the budget

# The report fields that measure wall time: they vary from run to run (machine, load); every
# other field of a call's report is the same for the same instance and budget, unless the
# wall-clock safety stop fired (`stopped_by == "wall_limit"`).
TIME_FIELDS = ("solve_time_s", "proof_time_s", "time_to_first_plan_s")


@dataclass
class PlannerReport:
    """What the planner found and how sure it is."""

    planner: str
    status: PlanStatus
    makespan_s: float
    distance_m: float
    n_fruit: int
    n_picked: int
    bound_makespan_s: float
    gap: float
    solve_time_s: float
    iterations: int = 0
    note: str = ""
    extra: dict[str, Any] = field(default_factory=dict)
    # what is proven: the makespan (optimal / feasible / infeasible), the distance tie-break
    # (optimal / feasible / not_requested), and when the final makespan proof was obtained
    makespan_status: str = "feasible"
    distance_status: str = "feasible"
    proof_time_s: float | None = None
    bound_valid: bool = False  # True: bound_makespan_s is a proven lower bound, gap is meaningful
    # what ended the call: "proved" (it ended on its own: the optimal planner's makespan proven, a
    # baseline's plan complete), "work_limit" (its deterministic budget spent: reproducible) or
    # "wall_limit" (the wall-clock safety stop: not reproducible); and the work it spent (units)
    stopped_by: str = "proved"
    work_units: float = 0.0

    def to_json(self) -> dict[str, Any]:
        return {
            "planner": self.planner,
            "status": self.status,
            "makespan_s": self.makespan_s,
            "distance_m": self.distance_m,
            "n_fruit": self.n_fruit,
            "n_picked": self.n_picked,
            "objective_bound_makespan_s": self.bound_makespan_s,
            "gap": self.gap,
            "solve_time_s": self.solve_time_s,
            "iterations": self.iterations,
            "note": self.note,
            "makespan_status": self.makespan_status,
            "distance_status": self.distance_status,
            "proof_time_s": self.proof_time_s,
            "bound_valid": self.bound_valid,
            "stopped_by": self.stopped_by,
            "work_units": self.work_units,
            **self.extra,
        }


@dataclass(frozen=True)
class PlannerResult:
    plan: Plan
    report: PlannerReport
