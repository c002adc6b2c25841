"""Interaction-aware orders (`sequencer`): candidates only, every plan timed and every proof real."""

import itertools
import random
from typing import Any

import pytest

from harvestbench.planners import optimal
from harvestbench.planners.budget import Budget
from harvestbench.planners.instance import Instance
from harvestbench.planners.optimal import plan_optimal
from harvestbench.planners.partition import equal_count_plan, x_order
from harvestbench.planners.relaxation import BlockOracle, relaxation
from harvestbench.planners.search import Candidate, Search
from harvestbench.planners.sequencer import InteractionOrders
from harvestbench.planners.timing import solve_timing
from harvestbench.robot import RobotConfig
from harvestbench.verify import execute, order_violation


def _dense(n: int, m: int, seed: int) -> Instance:
    """X spread 0.25 m per arm (neighbours meet on every border), as the benchmark's dense family."""
    rng = random.Random(seed)
    half = 0.125 * m
    pts = [(rng.uniform(-half, half), rng.uniform(2.5, 3.5), rng.uniform(-0.7, 0.7)) for _ in range(n)]
    return Instance.build(pts, RobotConfig.uniform(m))


def _planner_state(inst: Instance, threads: int, limit: int | None = None) -> tuple[BlockOracle, Search]:
    """The planner's block tables (limit: the quick plan's value unless given) and a search state
    holding the interaction-free bound, as `plan_optimal` builds them."""
    quick = equal_count_plan(inst)
    oracle = BlockOracle(inst, limit or max(inst.arm_ticks(k, s) for k, s in enumerate(quick)))
    state = Search(inst, Budget(1000.0, threads))
    state.raise_bound(relaxation(inst, oracle).bound_ticks)
    return oracle, state


def _assert_collision_free(inst: Instance, cand: Candidate) -> None:
    _assert_plan_collision_free(inst, inst.to_plan(cand.seqs, cand.timing.starts, {}))


def _assert_plan_collision_free(inst: Instance, plan: dict[str, Any]) -> None:
    """The exact timed check of a plan: no collision and no order violation."""
    ex = execute(plan, list(inst.homes), inst.robot, inst.workspace.y_retract)
    assert not ex.collision and order_violation(plan) is None


def _enumerated_optimum(inst: Instance) -> int:
    """Least lower-level makespan over every contiguous partition and every order per arm."""
    order = x_order(inst)
    cands = []
    for cuts in itertools.combinations_with_replacement(range(inst.n + 1), inst.m - 1):
        ends = [0, *cuts, inst.n]
        blocks = [order[ends[k] : ends[k + 1]] for k in range(inst.m)]
        for perms in itertools.product(*(itertools.permutations(b) for b in blocks)):
            seqs = [list(p) for p in perms]
            cands.append((max(inst.arm_ticks(k, s) for k, s in enumerate(seqs)), seqs))
    best = 10**9
    for free, seqs in sorted(cands, key=lambda c: c[0]):
        if free >= best:
            break  # waits only add time: no later candidate can be faster
        t = solve_timing(inst, seqs, 10.0)
        assert t.status in ("optimal", "infeasible")
        if t.status == "optimal":
            best = min(best, t.makespan_ticks)
    return best


def test_orders_are_permutations_of_the_blocks_and_excluded_orders_do_not_return() -> None:
    inst = _dense(10, 2, 1)
    order = x_order(inst)
    blocks = [order[:5], order[5:]]
    model = InteractionOrders(inst, blocks, 10_000)
    _, found = model.solve(Budget(5.0))
    assert found
    values = [v for v, _ in found]
    assert values == sorted(values)
    for _, seqs in found:
        assert [sorted(s) for s in seqs] == [sorted(b) for b in blocks]
    model.exclude(found[0][1])
    _, again = model.solve(Budget(5.0))
    assert all(seqs != found[0][1] for _, seqs in again)


@pytest.mark.parametrize("seed", [3, 5])
def test_proofs_with_the_interaction_search_match_enumeration(seed: int, monkeypatch: pytest.MonkeyPatch) -> None:
    # dense 7 x 2 instances whose collision-free optimum lies above the interaction-free bound
    inst = _dense(7, 2, seed)
    monkeypatch.setattr(optimal, "meets_often", lambda *_: True)
    res = plan_optimal(inst, time_limit_s=20)
    rep = res.report
    best = _enumerated_optimum(inst)
    tick = inst.tick
    assert rep.bound_makespan_s <= best * tick + 1e-9  # the bound is never above the true optimum
    assert rep.makespan_s >= best * tick - 1e-9
    if rep.makespan_status == "optimal":
        assert rep.makespan_s == pytest.approx(best * tick)
    ex = execute(res.plan, list(inst.homes), inst.robot, inst.workspace.y_retract)
    assert not ex.collision and order_violation(res.plan) is None


def test_dense_instances_take_the_interaction_search_and_stay_collision_free(monkeypatch: pytest.MonkeyPatch) -> None:
    inst = _dense(16, 4, 2)
    calls: list[int] = []
    search = optimal.interaction_search
    monkeypatch.setattr(optimal, "meets_often", lambda *_: True)
    monkeypatch.setattr(optimal, "interaction_search", lambda *a: calls.append(1) or search(*a))
    monkeypatch.setattr(optimal, "chain_search", lambda *a: None)  # it may prove the instance first
    res = plan_optimal(inst, time_limit_s=4)
    assert calls
    rep = res.report
    assert rep.n_picked == 16 and rep.bound_valid
    assert 0 < rep.bound_makespan_s <= rep.makespan_s + 1e-9
    assert (rep.proof_time_s is not None) == (rep.makespan_status == "optimal")
    ex = execute(res.plan, list(inst.homes), inst.robot, inst.workspace.y_retract)
    assert not ex.collision and order_violation(res.plan) is None
    assert ex.makespan_s <= rep.makespan_s + 1e-9


def test_a_plan_at_the_bound_proves_a_dense_instance() -> None:
    """Dense 40 x 4 (the benchmark's seed 1): the interaction-free bound is attained. The arm that
    sets it keeps its fastest order without a wait, the others' orders come from the interaction
    model capped at the bound, and the plan timed at the bound is a proof (the search before this
    step ended at gaps of 0.9-2.2 % on this instance)."""
    from harvestbench.planners.interaction import at_bound_search

    inst = _dense(40, 4, 1000 * 1 + 10 * 40 + 4)
    oracle, state = _planner_state(inst, threads=1)
    free = state.bound_ticks
    at_bound_search(inst, oracle, state, Budget(20.0))
    assert state.proven() and state.best is not None
    assert state.best.timing.makespan_ticks == free
    _assert_collision_free(inst, state.best)
    assert sorted(f for s in state.best.seqs for f in s) == list(range(inst.n))


def test_the_climb_and_a_plan_at_its_bound_prove_a_dense_instance(monkeypatch: pytest.MonkeyPatch) -> None:
    """Dense 40 x 4 (the benchmark's seed 6): no plan attains the interaction-free bound (37.24 s),
    the climb proves none is faster than 37.31 s, and the interaction model capped there gives a
    plan timed at 37.31 s: a proof (the planner before the climb ended at 37.52 s, unproven)."""
    import harvestbench.planners.interaction as interaction

    monkeypatch.setattr(interaction, "CLIMB_SOLVE", 1.0)  # every level settled
    inst = _dense(40, 4, 1000 * 6 + 10 * 40 + 4)
    oracle, state = _planner_state(inst, threads=1)
    assert state.bound_ticks == 3724
    state.evaluate(equal_count_plan(inst), Budget(5.0))
    interaction.climb_bound(inst, oracle, state, Budget(30.0))
    assert state.bound_ticks == 3731
    interaction.at_bound_search(inst, oracle, state, Budget(30.0))
    assert state.proven() and state.best is not None and state.best.timing.makespan_ticks == 3731
    _assert_collision_free(inst, state.best)


@pytest.mark.parametrize("room", [None, 0])
@pytest.mark.parametrize("seed", [0, 3, 5])
def test_the_interaction_model_with_stays_is_a_relaxation_of_each_partition(seed: int, room: int | None) -> None:
    """With stays (a carriage occupies a fruit's X from its X arrival until it leaves, its last
    fruit's X for ever) and the time to make room (the least from rest, or a full stop-to-stop
    move: both carriages are at rest where stays end and begin), the model's optimum on a fixed
    partition is never above the lower level's best plan on that partition (by enumeration), and
    the pruning of steps by their least whole-order time keeps that true; on two of the three
    seeds it lies above the interaction-free optimum."""
    from ortools.sat.python import cp_model

    inst = _dense(6, 2, seed)
    order = x_order(inst)
    above_free = False  # the stays lift the optimum above the interaction-free one somewhere
    for cut in range(inst.n + 1):
        blocks = [order[:cut], order[cut:]]
        best = 10**9
        combos = sorted(
            (max(inst.arm_ticks(k, s) for k, s in enumerate(seqs)), seqs)
            for seqs in (
                [list(a), list(b)] for a in itertools.permutations(blocks[0]) for b in itertools.permutations(blocks[1])
            )
        )
        for free, seqs in combos:
            if free >= best:
                break
            t = solve_timing(inst, seqs, 10.0)
            if t.status == "optimal":
                best = min(best, t.makespan_ticks)
        if best == 10**9:
            continue
        model = InteractionOrders(inst, blocks, best, room_rest=room, prune=True)  # capped: pruning bites
        solver = cp_model.CpSolver()
        solver.parameters.max_time_in_seconds = 20
        status = solver.solve(model.model)
        assert status == cp_model.OPTIMAL, (cut, solver.status_name(status))
        assert solver.objective_value <= best, (cut, solver.objective_value, best)
        above_free = above_free or solver.objective_value > combos[0][0]
    # measured: seed 3 cut 2, free 1264, model 1295 (stop-to-stop room 1302), best plan 1302;
    # seed 5 cut 3, 1440 / 1525 (1533) / 1539
    assert above_free == (seed in (3, 5))


def test_arc_floors_are_the_least_whole_order_time_through_each_step() -> None:
    from harvestbench.planners.sequencer import arc_floors

    inst = _dense(7, 2, 3)
    nodes = [0, 2, 3, 5, 6]
    first, pair, last = arc_floors(inst, 1, nodes)
    want_first: dict[int, int] = {}
    want_pair: dict[tuple[int, int], int] = {}
    want_last: dict[int, int] = {}
    for perm in itertools.permutations(range(len(nodes))):
        ticks = inst.arm_ticks(1, [nodes[i] for i in perm])
        want_first[perm[0]] = min(want_first.get(perm[0], 10**9), ticks)
        want_last[perm[-1]] = min(want_last.get(perm[-1], 10**9), ticks)
        for a, b in itertools.pairwise(perm):
            want_pair[(a, b)] = min(want_pair.get((a, b), 10**9), ticks)
    assert {b: int(first[b]) for b in want_first} == want_first
    assert {a: int(last[a]) for a in want_last} == want_last
    assert {ab: int(pair[ab]) for ab in want_pair} == want_pair


@pytest.mark.parametrize(("seed", "limit"), [(0, "above"), (6, "above"), (4, "quick")])
def test_the_climb_raises_the_bound_but_never_above_the_optimum(
    seed: int, limit: str, monkeypatch: pytest.MonkeyPatch
) -> None:
    """The climb (the interaction model with stays and stop-to-stop room has no solution at a
    level on any partition, so no plan is that fast) on dense 6 x 3: with block tables above the
    optimum it lifts the bound from the interaction-free one to the enumerated optimum (seed 0)
    or part of the way (seed 6), never past it; with the planner's own tables (limit: the quick
    plan's value, below the optimum of seed 4) it stops at their limit, where partitions with a
    longer block are unknown (measured: without that stop it claimed 1443 against an optimum of
    1105)."""
    import harvestbench.planners.interaction as interaction

    monkeypatch.setattr(interaction, "CLIMB_SOLVE", 10.0)  # every level settled
    inst = _dense(6, 3, seed)
    opt = _enumerated_optimum(inst)
    oracle, state = _planner_state(inst, threads=1, limit=opt + 200 if limit == "above" else None)
    cap, free = oracle.limit, state.bound_ticks
    interaction.climb_bound(inst, oracle, state, Budget(60.0))
    assert state.bound_ticks <= opt
    if limit == "above":
        # measured: seed 0 820 -> 1165 (the optimum), seed 6 1072 -> 1339 (optimum 1414)
        assert free < state.bound_ticks
        assert (state.bound_ticks == opt) == (seed == 0)
    else:
        assert cap < opt and state.bound_ticks <= cap + 1
