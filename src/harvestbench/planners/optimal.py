"""The optimal planner: least-makespan collision-free plans with a proven bound at every size.

Bound (`relaxation`): the interaction-free optimum over contiguous X-partitions (exact
Held-Karp blocks where computed, valid block bounds elsewhere, refined on demand), with the
resting conditions every collision-free plan meets. It holds for every plan that picks every
fruit, so the reported gap is always to a proven bound.

Plans: chained single-arm schedules at or just above the bound (`chain`: first where neighbours
meet on many border fruit, else after the relaxation's own plan); the relaxation's partition with
its fastest orders and with border-staged orders
(fruit near a block's left end first, near its right end last, so neighbours reach a shared
border at different times), each timed collision-free by the lower level
(`timing.solve_timing`); then, while the gap is open and for the whole budget, a local search
over per-arm border choices and one-fruit boundary moves, and (up to `max_upper_fruit` fruit)
the CP-SAT upper level (assignment with the rail order + one circuit per arm) coupled to the
lower level by logic-based Benders cuts, which also raises the bound. The call returns as
soon as the makespan is proven; the distance tie-break among plans of the proven makespan
runs only when asked (`tie_break`) and for at most `distance_time_s` units.

Every limit is the one `Budget` of the call (`budget`): `time_limit_s` deterministic work units
(about a second each of one core here), `threads` CP-SAT workers, and a wall-clock safety stop
(`wall_limit_s`, default 10 times the budget); stages take shares of what is left. So a call
repeats itself, plan and report (the wall-time fields aside), on any machine and under any
load, unless the wall stop fires (`stopped_by` says `wall_limit`).
"""

from __future__ import annotations

import time
from typing import Any

from harvestbench.planners.budget import COST, Budget
from harvestbench.planners.chain import chain_search
from harvestbench.planners.instance import Instance, Sequences
from harvestbench.planners.interaction import at_bound_search, climb_bound, interaction_search, meets_often
from harvestbench.planners.parking import parked_result, parking_plan
from harvestbench.planners.partition import equal_count_plan, partition_dp
from harvestbench.planners.relaxation import BlockOracle, hk_ops, relaxation
from harvestbench.planners.report import PlannerReport, PlannerResult, PlanStatus
from harvestbench.planners.search import BORDER_M, MM, Search, benders, local_search, simple_bound, staged_plans
from harvestbench.planners.timing import FIRST_PLAN_S

__all__ = ["PlanStatus", "PlannerReport", "PlannerResult", "plan_optimal"]

CHAIN_SHARE = 0.3  # the chained plans end by this share of the budget
RELAX_SHARE = 0.5  # the relaxation ends by this share of the budget
STAGED_2OPT = 25  # "hk" steps per (fruit^3) of a staged order's 2-opt over a block above 13 fruit
DP_STEP = 1.0e-7  # work units of one nearest-neighbour step of the partition DP's block orders


def plan_optimal(
    inst: Instance,
    time_limit_s: float = 10.0,
    threads: int = 1,
    max_upper_fruit: int = 40,
    tie_break: bool = False,
    distance_time_s: float = 2.0,
    wall_limit_s: float | None = None,
) -> PlannerResult:
    """Collision-free plan of least makespan; proven optimal when `makespan_status` says so.

    Stages: (1) the interaction-free relaxation (a proven makespan bound at every size) and
    first plans built on its partition, timed collision-free; a plan that meets the bound is
    optimal and the call returns at once. (2) While the gap is open, for the whole budget: a
    local search over border-staged sequences and partition moves (every candidate timed by
    the lower level), then, up to `max_upper_fruit` fruit, the CP-SAT upper level with Benders
    cuts, which also raises the bound. (3) Only with `tie_break`, and for at most
    `distance_time_s` units after the makespan proof, the distance among plans of optimal
    makespan is settled (`distance_status`).

    `time_limit_s` is the deterministic work budget (units), `threads` the CP-SAT workers,
    `wall_limit_s` the wall-clock safety stop (None: 10 times the budget, in seconds).
    """
    budget = Budget(time_limit_s, threads, wall_limit_s)
    if inst.n == 0:
        return _no_fruit_result(inst)
    state = Search(inst, budget)
    oracle, relax = _first_plans(inst, state, budget)
    iterations, note = _close_gap(inst, state, oracle, relax, budget, max_upper_fruit)
    makespan_proven = state.proven()
    distance_status = "feasible" if tie_break else "not_requested"
    if makespan_proven and tie_break and inst.n <= max_upper_fruit:
        distance = budget.part(max(0.0, distance_time_s))
        distance_status = "optimal" if benders(inst, state, distance, tie_break=True) < 0 else distance_status
    return _result(inst, state, relax, iterations, note, distance_status)


def _no_fruit_result(inst: Instance) -> PlannerResult:
    plan = inst.to_plan([[] for _ in range(inst.m)], [[] for _ in range(inst.m)], {})
    report = PlannerReport(
        "optimal", "optimal", 0.0, 0.0, 0, 0, 0.0, 0.0, 0.0, makespan_status="optimal", distance_status="optimal",
        proof_time_s=0.0, bound_valid=True, extra={"distance_proven": True}, stopped_by="proved",
    )  # fmt: skip
    return PlannerResult(plan, report)


def _first_plans(inst: Instance, state: Search, budget: Budget) -> tuple[Any, Any]:
    """Stage 1: a quick plan (the limit of the block tables), the relaxation (the bound, within
    RELAX_SHARE of the budget) and the plans built on its partition, each timed collision-free."""
    quick = equal_count_plan(inst)
    limit = max(inst.arm_ticks(k, s) for k, s in enumerate(quick))
    oracle = BlockOracle(inst, limit, budget)
    relax = relaxation(inst, oracle, budget.part(RELAX_SHARE * budget.work))
    # not one run of the partition programme fitted its window (large instances): the simple bound
    state.raise_bound(relax.bound_ticks if relax.blocks or relax.exact else simple_bound(inst))
    # chained plans at (or just above) the bound (`chain`): first where neighbours meet on many
    # border fruit (the timing of the other first plans is slow there), else after the
    # relaxation's own plan; the chain ends by CHAIN_SHARE of the budget
    dense = bool(relax.blocks) and meets_often(inst, oracle, relax.blocks)
    chain_work = CHAIN_SHARE * budget.work
    if dense:
        chain_search(inst, oracle, relax.blocks, state, budget.part(chain_work - budget.spent))
    firsts: list[Sequences] = [relax.seqs] if relax.seqs else []
    firsts += _costly_firsts(inst, oracle, relax.blocks, budget)
    firsts.append(quick)
    for n, seqs in enumerate(firsts):
        if state.proven() or (budget.done(0.02) and state.best is not None):
            break
        # the first plan is timed even past the budget (a tiny budget): a call returns a plan,
        # and its report says what it spent
        floor = FIRST_PLAN_S if state.best is None else 0.0
        state.evaluate(seqs, budget.part(max(0.5, budget.work / 4)).at_least(floor))
        if n == 0 and not dense and relax.blocks and not state.proven():
            chain_search(inst, oracle, relax.blocks, state, budget.part(chain_work - budget.spent))
    return oracle, relax


def _costly_firsts(inst: Instance, oracle: Any, blocks: list[tuple[int, int]], budget: Budget) -> list[Sequences]:
    """The border-staged plans and the separated partition's plan, each charged before it is
    built and left out when it would overrun what is left (at least `FIRST_PLAN_S` for the
    partition: a first plan); both grow faster than n^2 in Python loops at large sizes."""
    out: list[Sequences] = []
    if blocks:
        staged = sum(hk_ops(min(j - i, 13)) for i, j in blocks) * len(BORDER_M)
        longer = sum((j - i) ** 3 for i, j in blocks if j - i > 13) * len(BORDER_M) * STAGED_2OPT
        if (staged + longer) * COST["hk"] <= budget.left():
            budget.count("hk", staged + longer)
            out += staged_plans(inst, oracle, blocks)
    if dp_estimate(inst) <= max(budget.left(), FIRST_PLAN_S):
        sep = partition_dp(inst, separated=True)
        budget.count("dp", inst.n * inst.n * inst.m)
        if sep is not None:
            out.append(sep)
    return out


def dp_estimate(inst: Instance) -> float:
    """Work units of `partition_dp` (bounded above): every (arm, start, length) block ordered by
    nearest neighbour, about length^2 steps each, and the programme's n^2 m states."""
    n, m = inst.n, inst.m
    longest = n if n <= 24 else max(2, 3 * n // m + 2)
    return n * m * longest**3 / 3 * DP_STEP + n * n * m * COST["dp"]


def _close_gap(
    inst: Instance, state: Search, oracle: Any, relax: Any, budget: Budget, max_upper_fruit: int
) -> tuple[int, str]:
    """Stage 2: close the gap while it is open, with the whole budget; (Benders iterations, note)."""
    iterations = 0
    note = ""
    if not state.proven() and relax.blocks and not budget.done(0.05) and meets_often(inst, oracle, relax.blocks):
        # the bound raised where the interaction model has no plan, a plan at the bound (a proof
        # when found), then the search for better plans; up to max_upper_fruit the Benders loop,
        # the only other proof, keeps most of the budget
        climb_bound(inst, oracle, state, budget.share(0.25))
        at_bound_search(inst, oracle, state, budget.share(0.6))
        interaction_search(
            inst, oracle, relax.blocks, relax.seqs, state, budget.share(0.4 if inst.n <= max_upper_fruit else 0.75)
        )
    if not state.proven() and relax.blocks and not budget.done(0.05):
        local_search(inst, oracle, relax.blocks, state, budget.share(1.0 if inst.n > max_upper_fruit else 0.5))
    if not state.proven() and inst.n <= max_upper_fruit and not budget.done(0.05):
        iterations = benders(inst, state, budget, tie_break=False)
        if not state.proven() and relax.blocks and not budget.done(0.1):
            local_search(inst, oracle, relax.blocks, state, budget)  # the upper level gave up early
    elif not state.proven() and inst.n > max_upper_fruit:
        note = f"more than {max_upper_fruit} fruit: relaxation bound and local search (no upper level)"
    return iterations, note


def _result(
    inst: Instance, state: Search, relax: Any, iterations: int, note: str, distance_status: str
) -> PlannerResult:
    """The plan and its report: statuses, bound, gap, what stopped the call, the work spent and
    the time (wall seconds and work units) of the first plan and of the final proof."""
    makespan_proven = state.proven()
    budget = state.budget
    best = state.best
    if best is None:  # no first plan could be timed: parking, else no plan (not a result)
        parked = parking_plan(inst, budget.at_least(FIRST_PLAN_S))
        if parked is not None:
            return parked_result(inst, parked, state.t0, iterations, budget)
        elapsed = time.perf_counter() - state.t0
        plan = inst.to_plan([[] for _ in range(inst.m)], [[] for _ in range(inst.m)], {})
        report = PlannerReport(
            "optimal", "unknown", 0.0, 0.0, inst.n, 0, simple_bound(inst) * inst.tick, 1.0, elapsed, iterations,
            f"no collision-free plan found in {budget.total_spent:.2f} work units (the first plans' timing, "
            "given at least the first-plan allowance, found none; at this size the lower level's model "
            "may not fit it)", makespan_status="unknown",
            distance_status="unknown", proof_time_s=None, bound_valid=True, extra={"distance_proven": False},
            stopped_by=budget.stopped_by(False), work_units=budget.total_spent,
        )  # fmt: skip
        return PlannerResult(plan, report)
    key = best.key(inst)
    picked = inst.n - key[0]
    if picked < inst.n:
        parked = parking_plan(inst, budget.at_least(0.5))
        if parked is not None:
            return parked_result(inst, parked, state.t0, iterations, budget)
        note = (note + "; " if note else "") + f"no collision-free plan picks every fruit: {picked} of {inst.n} picked"
    mk_ticks = key[1]
    bound_ticks = min(state.bound_ticks, mk_ticks) if picked == inst.n else min(simple_bound(inst), mk_ticks)
    if makespan_proven:
        bound_ticks = mk_ticks
    mk = mk_ticks * inst.tick
    bound_s = bound_ticks * inst.tick
    gap = (mk - bound_s) / mk if mk > 0 else 0.0
    status: PlanStatus = "optimal" if makespan_proven else "feasible"
    elapsed = time.perf_counter() - state.t0
    report = PlannerReport(
        "optimal",
        status,
        mk,
        key[2] / MM,
        inst.n,
        picked,
        bound_s,
        gap,
        elapsed,
        iterations,
        note,
        makespan_status=status,
        distance_status=distance_status,
        proof_time_s=state.proof_time if makespan_proven else None,
        bound_valid=True,
        extra={
            "distance_proven": distance_status == "optimal",
            "tick_s": inst.tick,
            "bound_exact_relaxation": relax.exact,
            "time_to_first_plan_s": state.first_plan_time,
            "work_to_first_plan": state.first_plan_work,
            "proof_work_units": state.proof_work if makespan_proven else None,
        },
        stopped_by=budget.stopped_by(makespan_proven),
        work_units=budget.total_spent,
    )
    plan = inst.to_plan(best.seqs, best.timing.starts, {"reasoning": "optimal planner", "solver": report.to_json()})
    return PlannerResult(plan, report)
