"""Contiguous X-partitions and single-arm sequencing: the warm start of the optimal planner.

Any plan without an order violation gives each arm a contiguous block of the fruit sorted by
X. `partition_dp` searches every contiguous partition by dynamic programming, each block
sequenced exactly (all orders) when small and by nearest neighbour plus 2-opt otherwise,
minimising the interaction-free makespan, then the distance.
"""

from __future__ import annotations

import itertools
from collections.abc import Sequence
from typing import Any

import numpy as np

from harvestbench.planners.instance import Instance, Sequences

EXACT_BLOCK = 6


def _cost(inst: Instance, arm: int, seq: Sequence[int]) -> tuple[int, float]:
    return inst.arm_ticks(arm, seq), inst.arm_distance(arm, seq)


def nearest_neighbour(inst: Instance, arm: int, block: Sequence[int]) -> list[int]:
    left = list(block)
    seq: list[int] = []
    prev = -1
    while left:
        row = inst.home_ticks[arm] if prev < 0 else inst.fruit_ticks[prev]
        nxt = min(left, key=lambda f: (int(row[f]), f))
        seq.append(nxt)
        left.remove(nxt)
        prev = nxt
    return seq


def _two_opt(inst: Instance, arm: int, seq: list[int], max_rounds: int = 20) -> list[int]:
    """First-improvement 2-opt on (ticks, distance), at most `max_rounds` passes.

    A reversal changes the ticks of the step into it, of its inner steps (then walked
    backwards) and of the step out of it; their integer sums give the candidate's ticks exactly,
    in constant time. Only a candidate whose ticks tie with the best's has its distance summed
    (by `Instance.arm_distance`, as `_cost` does), so the same candidates win, in the same order,
    as when each is evaluated in full (O(L) each: O(L^3) a pass, minutes at 2,000 fruit)."""
    best = seq
    best_cost = _cost(inst, arm, best)
    n = len(best)
    tables = _position_ticks(inst, arm, best)
    for _ in range(max_rounds):
        improved = False
        for i in range(n - 1):
            for j in range(i + 1, n):
                home, steps, fwd, bwd = tables
                before = home if i == 0 else steps[i - 1]
                delta = before[j] - before[i] + (bwd[j] - bwd[i]) - (fwd[j] - fwd[i])
                if j + 1 < n:
                    delta += steps[i][j + 1] - steps[j][j + 1]
                if delta > 0:
                    continue
                cand = best[:i] + best[i : j + 1][::-1] + best[j + 1 :]
                c = (best_cost[0], inst.arm_distance(arm, cand)) if delta == 0 else _cost(inst, arm, cand)
                if c < best_cost:
                    best, best_cost, improved = cand, c, True
                    tables = _position_ticks(inst, arm, best)
        if not improved:
            break
    return best


def _position_ticks(
    inst: Instance, arm: int, seq: list[int]
) -> tuple[list[int], list[list[int]], list[int], list[int]]:
    """By position in `seq`: the ticks from the arm's home to each fruit, between each pair
    (steps[a][b]: seq[a] -> seq[b]), and the prefix sums of the steps walked forwards (fwd[t]:
    seq[0] -> ... -> seq[t]) and backwards (bwd[t]: seq[t] -> ... -> seq[0])."""
    home: list[int] = inst.home_ticks[arm, seq].tolist()
    steps: list[list[int]] = inst.fruit_ticks[np.ix_(seq, seq)].tolist()
    fwd, bwd = [0], [0]
    for t in range(len(seq) - 1):
        fwd.append(fwd[-1] + steps[t][t + 1])
        bwd.append(bwd[-1] + steps[t + 1][t])
    return home, steps, fwd, bwd


def best_sequence(inst: Instance, arm: int, block: Sequence[int], exact_limit: int = EXACT_BLOCK) -> list[int]:
    """The fastest (then shortest) order for one arm: exact up to `exact_limit` fruit."""
    block = list(block)
    if len(block) <= 1:
        return block
    if len(block) <= exact_limit:
        return list(min(itertools.permutations(block), key=lambda p: _cost(inst, arm, list(p))))
    return _two_opt(inst, arm, nearest_neighbour(inst, arm, block))


def x_order(inst: Instance) -> list[int]:
    return sorted(range(inst.n), key=lambda f: (float(inst.points[f, 0]), f))


def equal_count_plan(inst: Instance) -> Sequences:
    """M blocks of (nearly) equal fruit count along X, each by nearest neighbour: a quick bound."""
    order = x_order(inst)
    return [nearest_neighbour(inst, k, order[k * inst.n // inst.m : (k + 1) * inst.n // inst.m]) for k in range(inst.m)]


def partition_dp(
    inst: Instance,
    exact_limit: int = EXACT_BLOCK,
    separated: bool = True,
    tables: list[list[dict[int, tuple[int, list[int]]]]] | None = None,
) -> Sequences | None:
    """Best contiguous X-partition (interaction-free makespan, then distance), blocks sequenced.

    With `separated`, neighbouring blocks are at least Delta apart in X (times the number of
    idle arms between them, whose homes must also keep clear): every final position is then
    clear of its neighbours, so the timing level can always make the plan collision-free.
    Returns None when no such partition exists.
    """
    order = x_order(inst)
    xs = [float(inst.points[f, 0]) for f in order]
    homes = [h[0] for h in inst.homes]
    gap = inst.robot.min_gap_m - 1e-9
    n, m = inst.n, inst.m
    cache: dict[tuple[int, int, int], tuple[tuple[int, float], list[int]]] = {}
    max_block = n if n <= 24 else max(2, 3 * n // m + 2)

    def block(k: int, i: int, j: int) -> tuple[tuple[int, float], list[int]]:
        key = (k, i, j)
        if key not in cache:
            fruits = order[i:j]
            if tables is not None and j in tables[k][i]:
                seq = tables[k][i][j][1]
            elif len(fruits) <= exact_limit:
                seq = best_sequence(inst, k, fruits, exact_limit)
            else:
                seq = nearest_neighbour(inst, k, fruits)
            cache[key] = (_cost(inst, k, seq), seq)
        return cache[key]

    Val = tuple[int, float]
    # state (j fruit placed, last non-empty arm a or -1) -> (value, back-pointer)
    layer: dict[tuple[int, int], tuple[Val, tuple[int, int, int] | None]] = {(0, -1): ((0, 0.0), None)}
    history: list[dict[tuple[int, int], tuple[Val, tuple[int, int, int] | None]]] = []
    for k in range(m):
        nxt: dict[tuple[int, int], tuple[Val, tuple[int, int, int] | None]] = {}

        def offer(state: tuple[int, int], val: Val, back: tuple[int, int, int], nxt: dict[Any, Any] = nxt) -> None:
            if state not in nxt or val < nxt[state][0]:
                nxt[state] = (val, back)

        for (j0, a), (val, _) in layer.items():
            # arm k stays empty: its home must keep clear of the last block
            if not separated or a < 0 or xs[j0 - 1] <= homes[k] - (k - a) * gap:
                offer((j0, a), val, (j0, j0, a))
            for j in range(j0 + 1, min(n, j0 + max_block) + 1):
                if separated:
                    lo = xs[j0]
                    if a >= 0 and lo - xs[j0 - 1] < (k - a) * gap:
                        continue
                    if any(lo < homes[e] + (k - e) * gap for e in range(a + 1, k)):
                        continue
                c = block(k, j0, j)[0]
                offer((j, k), (max(val[0], c[0]), val[1] + c[1]), (j0, j, a))
        history.append(nxt)
        layer = nxt
    finals = [(v, st) for st, (v, _) in layer.items() if st[0] == n]
    if not finals:
        return None
    _, state = min(finals)
    seqs: Sequences = [[] for _ in range(m)]
    for k in range(m - 1, -1, -1):
        _, back = history[k][state]
        assert back is not None
        j0, j, a = back
        seqs[k] = block(k, j0, j)[1] if j > j0 else []
        state = (j0, a)
    return [_two_opt(inst, k, s) if len(s) > exact_limit else s for k, s in enumerate(seqs)]
