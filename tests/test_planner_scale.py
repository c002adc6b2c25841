"""The optimal planner at scale (issue 23): under a 1-unit budget a call spends at most the budget
and the first-plan allowances (the partition programme's floor and the first timing's), in work
units, which are deterministic; its bound stays valid and its report honest. On the code before
this test a call at 150 fruit x 12 arms spent tens of units (35.7 s against a 10 s wall stop)."""

from __future__ import annotations

import random

from harvestbench.planners import Instance
from harvestbench.planners.optimal import plan_optimal
from harvestbench.planners.relaxation import RELAX_FLOOR
from harvestbench.planners.timing import FIRST_PLAN_S
from harvestbench.robot import RobotConfig
from harvestbench.verify import execute

ALLOWANCE = RELAX_FLOOR + FIRST_PLAN_S + 0.1  # the first-plan rule's allowances, and one step's grain


def _standard(n: int, m: int, seed: int = 0) -> Instance:
    rng = random.Random(1000 * seed + 10 * n + m)
    half = 0.3 * m + 0.4
    pts = [(rng.uniform(-half, half), rng.uniform(2.5, 3.5), rng.uniform(-0.7, 0.7)) for _ in range(n)]
    return Instance.build(pts, RobotConfig.uniform(m))


def test_150_fruit_12_arms_within_the_budget_with_a_timed_plan() -> None:
    inst = _standard(150, 12)
    res = plan_optimal(inst, time_limit_s=1.0, wall_limit_s=600.0)
    rep = res.report
    assert rep.work_units <= 1.0 + ALLOWANCE
    assert rep.n_picked == inst.n and rep.stopped_by == "work_limit"
    assert 0 < rep.bound_makespan_s <= rep.makespan_s
    assert not execute(res.plan, list(inst.homes), inst.robot, inst.workspace.y_retract).collision


def test_300_fruit_12_arms_within_the_budget() -> None:
    """At 300 fruit the first plan's timing does not fit its allowance (the lower level's pair scan
    alone is about 1.1 units): the call says so instead of running on (open: a constructive first
    schedule)."""
    inst = _standard(300, 12)
    rep = plan_optimal(inst, time_limit_s=1.0, wall_limit_s=600.0).report
    assert rep.work_units <= 1.0 + ALLOWANCE
    assert rep.stopped_by == "work_limit"
    if rep.n_picked == inst.n:
        assert rep.bound_makespan_s <= rep.makespan_s
    else:
        assert rep.status == "unknown" and "no collision-free plan found" in rep.note
