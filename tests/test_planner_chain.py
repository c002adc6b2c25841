"""Chained single-arm schedules (`planners/chain.py`): exact without neighbours, feasible for the
lower level's model with them (checked against `timing`'s own segments and by the exact timed
check), and proofs at orchard density."""

from __future__ import annotations

import itertools
import random
import time

import pytest

from harvestbench.planners import optimal
from harvestbench.planners.budget import Budget
from harvestbench.planners.chain import _arm_program, chain_plan, track
from harvestbench.planners.instance import Instance, ceil_ticks
from harvestbench.planners.optimal import plan_optimal
from harvestbench.planners.timing import schedule_timing, solve_timing
from harvestbench.robot import RobotConfig
from test_planner_sequencer import _assert_collision_free, _assert_plan_collision_free, _dense, _planner_state


def _lower_level_clash(inst: Instance, seqs: list[list[int]], starts: list[list[int]]) -> bool:
    """Whether the schedule breaks a constraint of the lower level's model (`timing.schedule_timing`,
    itself checked against CP-SAT's solutions below)."""
    return schedule_timing(inst, seqs, starts) is None


def _seed1_chain() -> tuple[Instance, tuple[list[list[int]], list[list[int]]], int]:
    """The benchmark's dense 60 x 4 seed 1 and a chain of it at its interaction-free bound."""
    from harvestbench.planners.relaxation import relaxation

    inst = _dense(60, 4, 1000 * 1 + 10 * 60 + 4)
    oracle, _ = _planner_state(inst, threads=1)
    relax = relaxation(inst, oracle, Budget(10.0))
    blocks = [oracle.order[i:j] for i, j in relax.blocks]
    got = chain_plan(inst, blocks, relax.bound_ticks, 0) or chain_plan(inst, blocks, relax.bound_ticks, 1)
    assert got is not None
    return inst, got, relax.bound_ticks


def test_schedule_timing_accepts_the_lower_levels_solutions_and_rejects_clashes() -> None:
    inst, (seqs, _), _bound = _seed1_chain()
    solved = solve_timing(inst, seqs, 5.0)  # CP-SAT's own schedule of these orders
    assert solved.status in ("optimal", "feasible")
    own = schedule_timing(inst, seqs, solved.starts)
    assert own is not None and own.makespan_ticks == solved.makespan_ticks
    # two arms at fruit 5 cm apart at the same time: a clash; CP-SAT's timing of the same orders passes
    pair = Instance.build(
        [(0.0, 3.0, 0.0), (-0.5, 3.0, 0.0), (0.05, 3.0, 0.0), (0.6, 3.0, 0.0)], RobotConfig.uniform(2)
    )
    orders = [[0, 1], [2, 3]]
    together = [[0, pair.step_ticks(-1, 0, 0)], [0, pair.step_ticks(-1, 2, 1)]]
    assert schedule_timing(pair, orders, together) is None
    timed = solve_timing(pair, orders, 5.0)
    kept = schedule_timing(pair, orders, timed.starts)
    assert kept is not None and kept.makespan_ticks == timed.makespan_ticks
    # a step that starts before the previous one ends
    bad = [list(r) for r in solved.starts]
    k = next(k for k, r in enumerate(bad) if len(r) > 1)
    bad[k][1] = bad[k][0]
    assert schedule_timing(inst, seqs, bad) is None


def test_a_chain_is_kept_where_cp_sat_returns_worse(monkeypatch: pytest.MonkeyPatch) -> None:
    import harvestbench.planners.search as search
    from harvestbench.planners.timing import TimingResult

    inst, got, bound = _seed1_chain()
    monkeypatch.setattr(search, "solve_timing", lambda *a, **k: TimingResult("unknown", [], 0, 0))
    cand = search._evaluate(inst, got[0], Budget(1.0), hint=got[1])
    assert cand is not None and cand.timing.makespan_ticks <= bound
    _assert_collision_free(inst, cand)


def _orchard(seed: int) -> Instance:
    """The benchmark's orchard row, 100 fruit x 12 arms, X over 6 m (`bench_planner.instance`)."""
    rng = random.Random(1000 * seed + 10 * 100 + 12)
    pts = [(rng.uniform(-3.0, 3.0), rng.uniform(2.5, 3.5), rng.uniform(-0.7, 0.7)) for _ in range(100)]
    return Instance.build(pts, RobotConfig.uniform(12))


def _ends(inst: Instance, seqs: list[list[int]], starts: list[list[int]]) -> list[int]:
    """The end tick of each non-empty arm's last pick."""
    out = []
    for k, (seq, st) in enumerate(zip(seqs, starts, strict=True)):
        if seq:
            out.append(st[-1] + inst.step_ticks(seq[-2] if len(seq) > 1 else -1, seq[-1], k))
    return out


def test_without_neighbours_the_program_is_the_exact_single_arm_optimum() -> None:
    inst = _dense(40, 4, 1000 * 1 + 10 * 40 + 4)
    oracle, _ = _planner_state(inst, threads=1)
    checked = 0
    for k in range(inst.m):
        for i, j in ((0, 7), (5, 14), (10, 20)):
            if not oracle.is_exact(k, i, j):
                continue
            block = oracle.order[i:j]
            got = _arm_program(inst, k, block, 10**5, None, None)
            assert got is not None
            seq, starts, end = got
            assert sorted(seq) == sorted(block) and end == inst.arm_ticks(k, seq)
            assert end == oracle.lower(k, i, j)  # the block table's Held-Karp value
            assert starts[0] == 0  # no neighbour: no wait
            checked += 1
    assert checked >= 6
    # a level below the optimum leaves nothing
    block = oracle.order[0:7]
    assert _arm_program(inst, 0, block, oracle.lower(0, 0, 7) - 1, None, None) is None


def test_a_neighbour_resting_within_delta_for_ever_leaves_no_schedule_and_one_leaving_forces_a_wait() -> None:
    # arm 0 picks at x = 0.00 and then (or not) far left; arm 1's fruit at x = 0.05 lies within
    # Delta of it, its other fruit far right
    pts = [(0.0, 3.0, 0.0), (-0.5, 3.0, 0.0), (0.05, 3.0, 0.0), (0.6, 3.0, 0.0)]
    inst = Instance.build(pts, RobotConfig.uniform(2))
    level = 6000
    for left_seq in ([0], [0, 1]):
        starts0 = [0]
        for prev, f in itertools.pairwise(left_seq):
            starts0.append(starts0[-1] + inst.step_ticks(prev, f, 0))
        got = _arm_program(inst, 1, [2, 3], level, track(inst, 0, left_seq, starts0, level + 2), None)
        if left_seq == [0]:
            assert got is None  # arm 0 rests 5 cm from fruit 2 for ever
            continue
        assert got is not None
        seq, starts, end = got
        assert sorted(seq) == [2, 3] and end <= level
        assert not _lower_level_clash(inst, [left_seq, seq], [starts0, starts])
        q = seq.index(2)
        x_from = inst.xz(seq[q - 1] if q else -1, 1)[0]
        arrive = ceil_ticks(inst.robot.x_axis.move_time(0.05 - x_from), inst.tick)
        assert starts[q] + arrive > starts0[1]  # at fruit 2 only once arm 0 has set off to the left
        prev_end = starts[q - 1] + inst.step_ticks(seq[q - 2] if q > 1 else -1, seq[q - 1], 1) if q else 0
        sooner = [*starts[:q], starts[q] - 1, *starts[q + 1 :]]
        assert starts[q] == prev_end or _lower_level_clash(inst, [left_seq, seq], [starts0, sooner])


@pytest.mark.parametrize("seed", [1, 3])
def test_chains_are_feasible_for_the_lower_level_and_pass_the_exact_check(seed: int) -> None:
    inst = _dense(60, 4, 1000 * seed + 10 * 60 + 4)
    oracle, _ = _planner_state(inst, threads=1)
    from harvestbench.planners.relaxation import relaxation

    relax = relaxation(inst, oracle, Budget(10.0))
    blocks = [oracle.order[i:j] for i, j in relax.blocks]
    found = 0
    for level in (relax.bound_ticks, relax.bound_ticks + 60):
        for anchor in range(2):
            got = chain_plan(inst, blocks, level, anchor)
            if got is None:
                continue
            seqs, starts = got
            ends = _ends(inst, seqs, starts)
            assert max(ends) <= level
            assert sorted(f for s in seqs for f in s) == list(range(inst.n))
            assert not _lower_level_clash(inst, seqs, starts)
            timed = solve_timing(inst, seqs, 5.0, hint=starts)
            assert timed.status in ("optimal", "feasible") and timed.makespan_ticks <= max(ends)
            _assert_plan_collision_free(inst, inst.to_plan(seqs, timed.starts, {}))
            found += 1
    assert found >= 2


def test_the_chain_proves_dense_60_x_4_instances(monkeypatch: pytest.MonkeyPatch) -> None:
    """The benchmark's dense 60 x 4 seed 1: the chain at the interaction-free bound is a plan of
    that makespan, so a proof (before the chain this row was proven on 0 of 10 instances)."""
    inst = _dense(60, 4, 1000 * 1 + 10 * 60 + 4)
    calls: list[int] = []
    chain = optimal.chain_search
    monkeypatch.setattr(optimal, "chain_search", lambda *a: calls.append(1) or chain(*a))
    res = plan_optimal(inst, time_limit_s=10)
    rep = res.report
    assert calls and rep.makespan_status == "optimal" and rep.gap == 0.0
    assert rep.proof_time_s is not None and rep.extra["proof_work_units"] < 10  # proven within the budget
    assert rep.makespan_s == pytest.approx(rep.bound_makespan_s)
    _assert_plan_collision_free(inst, res.plan)
    assert rep.n_picked == 60


def test_partitions_below_is_every_partition_under_the_level_and_fast_with_many_arms() -> None:
    import itertools as it

    from harvestbench.planners.relaxation import partitions_below

    inst = _dense(14, 5, 3)
    oracle, state = _planner_state(inst, threads=1)
    # up to the block tables' limit (beyond it blocks longer than their tables are left out)
    for upper in (state.bound_ticks + 1, (state.bound_ticks + oracle.limit) // 2, oracle.limit + 1):
        brute = set()
        for cuts in it.combinations_with_replacement(range(inst.n + 1), inst.m - 1):
            ends = [0, *cuts, inst.n]
            part = tuple((ends[k], ends[k + 1]) for k in range(inst.m))
            if all(j == i or oracle.lower(k, i, j) < upper for k, (i, j) in enumerate(part)):
                brute.add(part)
        got = {tuple(p) for _, p in partitions_below(oracle, inst.m, upper)}
        assert got == brute
    # 100 fruit x 12 arms (the benchmark's orchard row): the walk ends at once (it took minutes
    # without the record of the starts from which nothing completes)
    big = _orchard(0)
    oracle, state = _planner_state(big, threads=1)
    t = time.perf_counter()
    partitions_below(oracle, big.m, state.bound_ticks + 1, cap=40)
    assert time.perf_counter() - t < 5.0


def test_the_chain_proves_an_orchard_row_of_twelve_arms() -> None:
    """The benchmark's orchard 100 x 12 seed 2 (X over 6 m): proven at the interaction-free bound
    (before the chain: gap 0.1-4.9 % after the full 30 s on most seeds)."""
    inst = _orchard(2)
    res = plan_optimal(inst, time_limit_s=30)
    rep = res.report
    assert rep.makespan_status == "optimal" and rep.extra["proof_work_units"] < 15  # within half the budget
    assert rep.n_picked == 100
    _assert_plan_collision_free(inst, res.plan)


def test_an_arm_without_fruit_rests_at_home_and_blocks_a_neighbour_there() -> None:
    # three arms, homes at x = 0.03, 0.30, 0.57: arm 1 idle at home is within Delta of fruit 1
    inst = Instance.build([(0.0, 3.0, 0.0), (0.3, 3.0, 0.1), (0.6, 3.0, 0.0)], RobotConfig.uniform(3))
    assert abs(inst.homes[1][0] - 0.3) < 1e-9
    assert chain_plan(inst, [[0, 1], [], [2]], 10_000, 0) is None
    got = chain_plan(inst, [[0], [1], [2]], 10_000, 1)
    assert got is not None and got[0] == [[0], [1], [2]]
    assert not _lower_level_clash(inst, *got)
