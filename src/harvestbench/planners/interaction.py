"""Interaction-aware plan search for dense borders: where adjacent arms meet on many border fruit,
every arm's order is chosen at once with the interactions in view (`sequencer`), each candidate
timed by the lower level. It finds plans; it proves nothing (the bound is the relaxation's), but
a plan it finds at the bound is optimal (`_at_bound_search`)."""

from __future__ import annotations

import itertools
import time

from harvestbench.planners.instance import Instance, Sequences
from harvestbench.planners.relaxation import BlockOracle
from harvestbench.planners.search import _Search


def _meets_often(inst: Instance, oracle: BlockOracle, blocks: list[tuple[int, int]]) -> bool:
    """Neighbours meet on many border fruit: at least one pair of fruit of adjacent blocks
    closer than Delta per two fruit (the `dense` family; the standard one has a few)."""
    gap = inst.robot.min_gap_m - 1e-9
    pairs = 0
    for (i, j), (i2, j2) in itertools.pairwise(blocks):
        left = oracle.xs[i:j]
        right = oracle.xs[i2:j2]
        pairs += sum(1 for a in left for b in right if b - a < gap)
    return 2 * pairs >= inst.n


def _interaction_search(
    inst: Instance,
    oracle: BlockOracle,
    blocks: list[tuple[int, int]],
    hint: Sequences,
    state: _Search,
    deadline: float,
    threads: int,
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
        if state.proven() or time.perf_counter() >= deadline or state.best is None:
            return
        upper = state.best.timing.makespan_ticks
        if max((oracle.lower(k, i, j) for k, (i, j) in enumerate(bl) if j > i), default=0) >= upper:
            continue
        model = InteractionOrders(inst, [oracle.order[i:j] for i, j in bl], 3 * oracle.limit, state.bound_ticks)
        idle = 0
        first_hint: Sequences | None = hint if bl == list(blocks) else None
        first_ends: dict[int, int] | None = None
        if contiguous and bl == inc_blocks:
            first_hint, first_ends = inc.seqs, inc_ends
        while not state.proven() and time.perf_counter() < deadline and idle < 2:
            limit = min(2.5, deadline - time.perf_counter())
            exhausted, orders = model.solve(limit, threads, first_hint, first_ends)
            first_hint, first_ends = None, None
            if exhausted:
                break
            before = state.best.timing.makespan_ticks
            for value, seqs in orders[:3]:
                if state.proven() or time.perf_counter() >= deadline:
                    return
                model.exclude(seqs)
                if value < state.best.timing.makespan_ticks:  # timed is never below relaxed
                    state.evaluate(seqs, min(2.0, deadline - time.perf_counter()))
            idle = 0 if state.best.timing.makespan_ticks < before else idle + 1


def _at_bound_search(
    inst: Instance,
    oracle: BlockOracle,
    blocks: list[tuple[int, int]],
    hint: Sequences,
    state: _Search,
    deadline: float,
    threads: int,
) -> None:
    """A plan of the bound's makespan on the relaxation's partition. Such a plan runs every arm
    whose block sets the bound (its exact value equals the bound) in its fastest order without a
    wait, so those arms' orders are fixed to the relaxation's and the interaction model, capped
    at the bound, chooses the others'; each solution is timed, and one timed at the bound is a
    proof. Only the fastest order found for a critical arm is tried, so finding nothing proves
    nothing."""
    from harvestbench.planners.sequencer import InteractionOrders

    bound = state.bound_ticks
    critical = [k for k, (i, j) in enumerate(blocks) if j > i and oracle.lower(k, i, j) >= bound]
    if not critical or any(not oracle.is_exact(k, *blocks[k]) for k in critical):
        return
    model = InteractionOrders(inst, [oracle.order[i:j] for i, j in blocks], bound, bound)
    for k in critical:
        model.fix_order(k, hint[k])
    while not state.proven() and time.perf_counter() < deadline:
        exhausted, orders = model.solve(min(3.0, deadline - time.perf_counter()), threads)
        if exhausted or not orders:
            return
        for _, seqs in orders[:2]:
            if state.proven() or time.perf_counter() >= deadline:
                return
            model.exclude(seqs)
            state.evaluate(seqs, min(2.0, max(0.05, deadline - time.perf_counter())))
