"""Interaction-aware plan search for dense borders: where adjacent arms meet on many border fruit,
every arm's order is chosen at once with the interactions in view (`sequencer`), each candidate
timed by the lower level. It finds plans; it proves nothing (the bound is the relaxation's), but
a plan it finds at the bound is optimal (`at_bound_search`)."""

from __future__ import annotations

import itertools
from typing import Any

from harvestbench.planners.budget import Budget
from harvestbench.planners.instance import Instance, Sequences
from harvestbench.planners.partition import best_sequence
from harvestbench.planners.relaxation import BlockOracle, partitions_below
from harvestbench.planners.search import EVAL_CAP, Search


def meets_often(inst: Instance, oracle: BlockOracle, blocks: list[tuple[int, int]]) -> bool:
    """Neighbours meet on many border fruit: at least one pair of fruit of adjacent blocks
    closer than Delta per two fruit (the `dense` family; the standard one has a few)."""
    gap = inst.robot.min_gap_m - 1e-9
    pairs = 0
    for (i, j), (i2, j2) in itertools.pairwise(blocks):
        left = oracle.xs[i:j]
        right = oracle.xs[i2:j2]
        pairs += sum(1 for a in left for b in right if b - a < gap)
    return 2 * pairs >= inst.n


def interaction_search(
    inst: Instance,
    oracle: BlockOracle,
    blocks: list[tuple[int, int]],
    hint: Sequences,
    state: Search,
    budget: Budget,
) -> None:
    """Orders chosen for all arms at once with the interactions in view (`sequencer`), on the
    relaxation's partition, the incumbent's (starting from the incumbent itself) and the
    relaxation's one-fruit border shifts, each candidate timed."""
    from harvestbench.planners.sequencer import InteractionOrders

    if state.best is None:
        return
    inc = state.best
    pos = {f: p for p, f in enumerate(oracle.order)}
    inc_blocks: list[tuple[int, int]] = []
    for seq in inc.seqs:
        if seq:
            i, j = min(pos[f] for f in seq), max(pos[f] for f in seq) + 1
            inc_blocks.append((i, j) if j - i == len(seq) else (-1, -1))
        else:
            inc_blocks.append((-1, -1))
    contiguous = all(b[0] >= 0 for b in inc_blocks) and all(a[1] == b[0] for a, b in itertools.pairwise(inc_blocks))
    inc_ends: dict[int, int] = {}
    for k, seq in enumerate(inc.seqs):
        for q, f in enumerate(seq):
            inc_ends[f] = inc.timing.starts[k][q] + inst.step_ticks(seq[q - 1] if q else -1, f, k)
    parts = [list(blocks)]
    if contiguous and inc_blocks != list(blocks):
        parts.append(inc_blocks)
    shifted = []
    for a in range(inst.m - 1):
        (ia, ja), (ic, jc) = blocks[a], blocks[a + 1]
        for shift in (-1, 1):
            cut = ja + shift
            if ja == ic and ia <= cut <= jc:
                bl = list(blocks)
                bl[a], bl[a + 1] = (ia, cut), (cut, jc)
                value = max(oracle.lower(k, i, j) for k, (i, j) in enumerate(bl) if j > i) if inst.n else 0
                shifted.append((value, bl))
    parts += [bl for _, bl in sorted(shifted)]
    for bl in parts:
        if state.proven() or budget.done() or state.best is None:
            return
        upper = state.best.timing.makespan_ticks
        if max((oracle.lower(k, i, j) for k, (i, j) in enumerate(bl) if j > i), default=0) >= upper:
            continue
        # picks alone occupy their X, rest-to-rest room (measured: more candidates that time well
        # here than the model with stays, or one capped below the incumbent)
        blks = [oracle.order[i:j] for i, j in bl]
        model = InteractionOrders(inst, blks, 3 * oracle.limit, state.bound_ticks, stays=False, room_rest=1)
        budget.charge_model(model.model)
        idle = 0
        first_hint: Sequences | None = hint if bl == list(blocks) else None
        first_ends: dict[int, int] | None = None
        if contiguous and bl == inc_blocks:
            first_hint, first_ends = inc.seqs, inc_ends
        while not state.proven() and not budget.done() and idle < 2:
            exhausted, orders = model.solve(budget.part(INTERACTION_SOLVE), first_hint, first_ends)
            first_hint, first_ends = None, None
            if exhausted:
                break
            before = state.best.timing.makespan_ticks
            for value, seqs in orders[:3]:
                if state.proven() or budget.done():
                    return
                model.exclude(seqs)
                if value < state.best.timing.makespan_ticks:  # timed is never below relaxed
                    state.evaluate(seqs, budget.part(EVAL_CAP))
            idle = 0 if state.best.timing.makespan_ticks < before else idle + 1


def at_bound_search(inst: Instance, oracle: BlockOracle, state: Search, budget: Budget) -> None:
    """A plan of the bound's makespan. Its partition has every block within the bound, and every
    arm whose block's exact value equals the bound (a critical arm) runs a fastest order of it
    without a wait. So, per such partition and per fastest order of its critical arms, those
    orders are fixed and the interaction model, capped at the bound, chooses the other arms'
    orders; each solution is timed, and one timed at the bound is a proof. The model is tried
    with the room to pass taken as a full stop-to-stop move (the tighter relaxation, so its
    solutions more often time at the bound) over every partition, then as the least time to
    cover it (`ROOMS`), each try for at least AT_BOUND_TRY units or its share of the budget (at
    most AT_BOUND_TRY, and the first room only, where no arm is critical: above the
    interaction-free bound, after the climb). Fastest orders are those of the block tables (one
    per last fruit), so finding nothing proves nothing."""
    from harvestbench.planners.sequencer import InteractionOrders

    bound = state.bound_ticks
    if inst.n > inst.m * AT_BOUND_BLOCK:
        return  # some block is longer than AT_BOUND_BLOCK in every partition
    parts = partitions_below(oracle, inst.m, bound + 1, cap=AT_BOUND_PARTS)
    parts = [(v, p) for v, p in parts if max(j - i for i, j in p) <= AT_BOUND_BLOCK]
    # with no critical arm (the bound raised by the climb) only the first room (measured: the
    # second found nothing on dense 40 x 4 and took the time of the search for better plans)
    tries = [
        (rest, part, fixed)
        for rest in ROOMS
        for _, part in parts
        for fixed in _fastest_orders(oracle, part, bound)
        if fixed or rest == ROOMS[0]
    ]
    for n, (room_rest, part, fixed) in enumerate(tries):
        if state.proven() or budget.done():
            return
        blocks = [oracle.order[i:j] for i, j in part]
        model = InteractionOrders(inst, blocks, bound, bound, room_rest=room_rest, prune=True)
        for k, seq in fixed.items():
            model.fix_order(k, seq)
        budget.charge_model(model.model)
        # the hint: each block's fastest order; each try gets at least its share of the budget
        hint = [fixed.get(k) or _fastest(oracle, k, i, j) for k, (i, j) in enumerate(part)]
        share = max(AT_BOUND_TRY, budget.left() / (len(tries) - n))
        share = share if fixed else min(share, AT_BOUND_TRY)  # no critical arm: a long shot
        _time_solutions(model, state, budget.part(share), hint)


def climb_bound(inst: Instance, oracle: BlockOracle, state: Search, budget: Budget) -> None:
    """Raise the bound above the interaction-free one. The interaction model with stays and a
    stop-to-stop move to make room is a relaxation of every plan on its partition (`sequencer`),
    so where it has no solution capped at c on any partition whose blocks fit within c, no plan
    is faster than c + 1. Levels gallop up from the bound (c = bound + 0, 1, 3, 7, ..., the
    step doubling while levels have no solution and halving when one has), each level's solves
    short (an unfinished one counts as a solution), until a level just at the bound has one; a
    solution found on the way is timed."""
    from harvestbench.planners.sequencer import InteractionOrders

    def top() -> int:  # the incumbent's makespan, or the horizon while no plan picks every fruit
        best = state.best
        return best.timing.makespan_ticks if best is not None and best.key(inst)[0] == 0 else 3 * oracle.limit

    # the block tables hold every block within their limit, so the partitions are all known up
    # to a level of that limit
    lo, hi, step = state.bound_ticks, min(top() - 1, oracle.limit), 1
    while lo <= hi and not state.proven() and not budget.done():
        mid = min(lo + step - 1, hi)
        parts = partitions_below(oracle, inst.m, mid + 1, cap=CLIMB_PARTS + 1)
        none = len(parts) <= CLIMB_PARTS
        for _, part in parts if none else []:
            if budget.done():
                return
            model = InteractionOrders(inst, [oracle.order[i:j] for i, j in part], mid, mid, room_rest=0, prune=True)
            budget.charge_model(model.model)
            exhausted, orders = model.solve(budget.part(CLIMB_SOLVE))
            if not exhausted:
                none = False
                for _, seqs in orders[:2]:
                    state.evaluate(seqs, budget.part(EVAL_CAP))
                break
        if none:
            state.raise_bound(mid + 1)
            lo, step = mid + 1, 2 * step
        elif step == 1:
            return  # a plan at the bound may exist: the at-bound search's part
        else:
            hi, step = min(mid, top()) - 1, step // 2


CLIMB_PARTS = 12  # partitions the climb takes on at one level (beyond, it proves nothing there)
CLIMB_SOLVE = 0.35  # a level's solve per partition, units (measured: infeasible ones end in 0.05-0.3 s)
INTERACTION_SOLVE = 2.5  # most work (units) of one solve of the search for better plans


AT_BOUND_PARTS = 12  # partitions tried by the at-bound search
# rooms tried, each over every partition: stop-to-stop, then the least (measured on dense 40 x 4:
# which first yields a solution timed at the bound differs from seed to seed; adding stop-to-stop
# less 1 tick as a third proved 4 and 5 of 10 in two runs, against 5 and 5 with these two)
ROOMS = (0, None)
AT_BOUND_TRY = 3.5  # least work (units) a try gets (measured: seed 6 of dense 40 x 4 needs 2.1-2.9 s)
AT_BOUND_BLOCK = 13  # longest block it takes on (measured: beyond, CP-SAT finds no solution in time)
AT_BOUND_ORDERS = 4  # combinations of the critical arms' fastest orders per partition


def _fastest_orders(oracle: BlockOracle, part: list[tuple[int, int]], bound: int) -> list[dict[int, list[int]]]:
    """Per combination of fastest orders (at most AT_BOUND_ORDERS), the critical arms' orders;
    none where a critical block is known only by a bound."""
    choices: list[list[tuple[int, list[int]]]] = []
    for k, (i, j) in enumerate(part):
        if j > i and oracle.lower(k, i, j) >= bound:
            if not oracle.is_exact(k, i, j):
                return []
            choices.append([(k, seq) for ticks, seq in oracle.ends[k][i][j].values() if ticks <= bound])
    combos = itertools.islice(itertools.product(*choices), AT_BOUND_ORDERS)
    return [dict(c) for c in combos]


def _fastest(oracle: BlockOracle, k: int, i: int, j: int) -> list[int]:
    if j == i:
        return []
    if oracle.is_exact(k, i, j):
        return min(oracle.ends[k][i][j].values())[1]
    return best_sequence(oracle.inst, k, oracle.order[i:j])


def _time_solutions(model: Any, state: Search, budget: Budget, hint: Sequences) -> None:
    """Solve (from the hint), time the best two solutions and exclude them, until the model has
    none left, a solve finds none, the makespan is proven or `budget` is spent."""
    first: Sequences | None = hint
    while not state.proven() and not budget.done():
        exhausted, orders = model.solve(budget, first)
        first = None
        if exhausted or not orders:
            return
        for _, seqs in orders[:2]:
            if state.proven() or budget.done():
                return
            model.exclude(seqs)
            state.evaluate(seqs, budget.part(EVAL_CAP))
