"""The exact interaction-free relaxation: a proven lower bound on the optimal makespan.

Any plan without an order violation gives each arm a contiguous block of the fruit sorted by
X. Ignoring the arms' interactions, a block's best time is an open-path travelling-salesman
problem from the arm's home, solved exactly here by Held-Karp, grown one fruit at a time
(the table for a block is a sub-table of the next). Block times never fall as a block grows
(the tick-rounded step times obey the triangle inequality), so growing stops as soon as a
block exceeds the incumbent makespan. A dynamic programme over partitions then gives the
least interaction-free makespan: no collision-free plan can beat it.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np

from harvestbench.planners.instance import Instance, Sequences
from harvestbench.planners.partition import x_order

HK_MAX = 12
_W = 10**9  # combined cost: ticks * _W + distance in micrometres (both additive along a path)


@dataclass(frozen=True)
class Relaxation:
    bound_ticks: int  # proven lower bound on any plan's makespan that picks every fruit
    seqs: Sequences  # a partition attaining it, each block sequenced optimally
    exact: bool  # False when a block beyond HK_MAX fruit could not be ruled out


def _costs(inst: Instance, arm: int, nodes: list[int]) -> tuple[np.ndarray, np.ndarray]:
    """Combined step costs: from the home to each node, and between nodes."""
    idx = np.asarray(nodes)
    start = inst.home_ticks[arm, idx] * _W + np.round(inst.home_dist[arm, idx] * 1e6).astype(np.int64)
    pair = inst.fruit_ticks[np.ix_(idx, idx)] * _W + np.round(inst.fruit_dist[np.ix_(idx, idx)] * 1e6).astype(np.int64)
    return start, pair


def _blocks_for(
    inst: Instance,
    arm: int,
    start: int,
    order: list[int],
    limit: int,
    ends_out: dict[int, dict[int, tuple[int, list[int]]]] | None = None,
) -> tuple[dict[int, tuple[int, list[int]]], bool]:
    """Exact best (ticks, sequence) of every block order[start:j] for this arm, up to `limit`."""
    out: dict[int, tuple[int, list[int]]] = {start: (0, [])}
    ends = ends_out if ends_out is not None else {}
    # a cheap bound on a block's time: its pick times alone; stop growing past the limit
    t_max, picks = 0, 0
    for f in order[start:]:
        if t_max >= HK_MAX or picks > limit:
            break
        picks += min(int(inst.fruit_ticks[:, f].min()) if inst.n > 1 else 10**9, int(inst.home_ticks[arm, f]))
        t_max += 1
    nodes = order[start : start + t_max]
    t = len(nodes)
    if t == 0:
        return out, True
    c_start, c_pair = _costs(inst, arm, nodes)
    big = np.iinfo(np.int64).max // 4
    size = 1 << t
    dp = np.full((size, t), big, np.int64)
    parent = np.full((size, t), -1, np.int64)
    for s in range(t):
        dp[1 << s, s] = c_start[s]
    masks = np.arange(size)
    popcount = np.array([bin(x).count("1") for x in range(size)])
    for p in range(2, t + 1):
        level = masks[popcount == p]
        for s in range(t):
            sel = level[(level >> s) & 1 == 1]
            if sel.size == 0:
                continue
            before = sel ^ (1 << s)
            cand = dp[before] + c_pair[:, s][None, :]
            q = np.argmin(cand, axis=1)
            dp[sel, s] = cand[np.arange(sel.size), q]
            parent[sel, s] = q
    exact = True
    for j in range(1, t + 1):
        full = (1 << j) - 1
        per_last = {}
        for last in range(j):
            cost = int(dp[full, last])
            seq, mask, cur = [], full, last
            while mask:
                seq.append(nodes[cur])
                nxt = int(parent[mask, cur])
                mask ^= 1 << cur
                cur = nxt
            per_last[nodes[last]] = (cost // _W, seq[::-1])
        ticks, best_seq = min(per_last.values(), key=lambda v: (v[0], inst.arm_distance(arm, v[1])))
        out[start + j] = (ticks, best_seq)
        ends[start + j] = per_last
        if ticks > limit:
            return out, True
    if start + t < len(order):
        exact = False  # a longer block might still fit under the limit
    return out, exact


BlockTables = list[list[dict[int, tuple[int, list[int]]]]]
EndTables = list[list[dict[int, dict[int, tuple[int, list[int]]]]]]


def block_tables(inst: Instance, limit: int) -> tuple[BlockTables, EndTables, bool]:
    """tables[k][i][j]: exact best (ticks, sequence) of block order[i:j] on arm k, up to `limit`;
    ends[k][i][j][f]: the same, ending at fruit f."""
    order = x_order(inst)
    tables: BlockTables = []
    ends: EndTables = []
    exact = True
    for k in range(inst.m):
        row, erow = [], []
        for i in range(inst.n + 1):
            e: dict[int, dict[int, tuple[int, list[int]]]] = {}
            blocks, ok = _blocks_for(inst, k, i, order, limit, e)
            exact &= ok
            row.append(blocks)
            erow.append(e)
        tables.append(row)
        ends.append(erow)
    return tables, ends, exact


def relaxation(inst: Instance, ends: EndTables, exact: bool, limit: int) -> Relaxation:
    """The least interaction-free makespan over order-respecting plans picking every fruit.

    Besides the rail order it keeps two conditions every collision-free plan meets: carriages
    at rest for ever (a finished arm at its last fruit, an idle arm at home) stay Delta apart,
    and an idle arm's neighbours keep Delta clear of its home.
    """
    n, m = inst.n, inst.m
    order = x_order(inst)
    xs = [float(inst.points[f, 0]) for f in order]
    homes = [h[0] for h in inst.homes]
    gap = inst.robot.min_gap_m - 1e-9
    # state: (fruit placed j, final X of the previous arm, was it idle) -> (value, path)
    State = tuple[int, float, bool]
    layer: dict[State, tuple[int, list[tuple[int, int, int]]]] = {(0, -float("inf"), False): (0, [])}
    for k in range(m):
        nxt: dict[State, tuple[int, list[tuple[int, int, int]]]] = {}

        def offer(state: State, val: int, path: list[tuple[int, int, int]], nxt: dict[Any, Any] = nxt) -> None:
            if state not in nxt or val < nxt[state][0]:
                nxt[state] = (val, path)

        for (j0, f_prev, idle_prev), (val, path) in layer.items():
            # arm k idle at home for ever
            if homes[k] - f_prev >= gap and (idle_prev or j0 == 0 or xs[j0 - 1] <= homes[k] - gap):
                offer((j0, homes[k], True), val, [*path, (j0, j0, -1)])
            if idle_prev and j0 < n and xs[j0] < f_prev + gap:
                continue  # the next fruit lies within Delta of the idle neighbour's home
            for j, per_last in ends[k][j0].items():
                for last, (ticks, _) in per_last.items():
                    x_last = float(inst.points[last, 0])
                    if x_last - f_prev < gap:
                        continue
                    offer((j, x_last, False), max(val, ticks), [*path, (j0, j, last)])
        layer = nxt
    finals = [(v, p) for (j, _, _), (v, p) in layer.items() if j == n]
    # The tables hold every block up to `limit`: a solution at or under it is exact; none means
    # every plan exceeds the limit.
    if not finals:
        return Relaxation(limit + 1, [], exact)
    value, path = min(finals, key=lambda t: t[0])
    seqs: Sequences = [ends[k][j0][j][last][1] if j > j0 else [] for k, (j0, j, last) in enumerate(path)]
    return Relaxation(min(int(value), limit + 1), seqs, exact)
