"""The interaction-free relaxation: a proven lower bound on the optimal makespan at every size.

Any plan without an order violation gives each arm a contiguous block of the fruit sorted by
X. Ignoring the arms' interactions, a block's best time is an open-path travelling-salesman
problem from the arm's home. The least, over contiguous partitions, of the slowest block's
time (with the resting conditions below) is a lower bound on every collision-free plan.

Block times come from a `BlockOracle`:

- exact values by Held-Karp over the first L fruit of a block start (one run gives every
  prefix block and every last fruit), L up to `HK_MAX` at first and up to `HK_LAZY_MAX` on
  demand;
- for a longer block, a valid lower bound: the largest exact value of any block it contains
  (a sub-block's best path is never slower: tick-rounded step times obey the triangle
  inequality, so skipping fruit never costs time) and the in-arc bound (every fruit is
  entered once, from the home or from another fruit of the block, at the cheapest such step).

`relaxation` runs the partition programme on these values and refines lazily: while its
optimal partition uses a block known only by its bound, that block is made exact (Held-Karp
grown to its length) and the programme runs again. When every block of the optimum is exact
the value is the exact interaction-free optimum (`exact`); otherwise (a block beyond
`HK_LAZY_MAX`, or the end of its budget) it is still a valid lower bound, never zero.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from harvestbench.planners.budget import Budget
from harvestbench.planners.instance import Instance, Sequences
from harvestbench.planners.partition import best_sequence, nearest_neighbour, x_order
from harvestbench.planners.staged import COST_SCALE, arm_costs, hk_path, hk_tables
from harvestbench.planners.staged import staged_sequence as staged_sequence  # re-exported

HK_MAX = 12  # Held-Karp length computed up front for every block start
HK_LAZY_MAX = 17  # longest block made exact on demand
LONG_BLOCK = 40  # a block longer than this (known by a bound only) is ordered by nearest neighbour
RELAX_FLOOR = 1.0  # least work (units) the partition programme gets, past the budget if need be

PerLast = dict[int, tuple[int, list[int]]]  # last fruit -> (ticks, sequence)


@dataclass(frozen=True)
class Relaxation:
    bound_ticks: int  # proven lower bound on any plan's makespan that picks every fruit
    seqs: Sequences  # a partition attaining it (blocks known only by a bound: heuristic order)
    exact: bool  # True: bound_ticks is the exact interaction-free optimum
    blocks: list[tuple[int, int]]  # the partition, per arm (i, j) positions in the X order
    refinements: int = 0


def held_karp(inst: Instance, arm: int, nodes: list[int], limit: int | None = None) -> list[PerLast]:
    """Exact fastest (then shortest) open paths from the arm's home: out[j - 1] is the table
    of the prefix nodes[:j], per last fruit. Stops after the first prefix slower than `limit`."""
    t = len(nodes)
    if t == 0:
        return []
    dp, parent = hk_tables(*arm_costs(inst, arm, nodes))
    out: list[PerLast] = []
    for j in range(1, t + 1):
        full = (1 << j) - 1
        per_last: PerLast = {}
        for last in range(j):
            seq = [nodes[i] for i in hk_path(parent, full, last)]
            per_last[nodes[last]] = (int(dp[full, last]) // COST_SCALE, seq)
        out.append(per_last)
        if limit is not None and min(v[0] for v in per_last.values()) > limit:
            break
    return out


def blocks_for(
    inst: Instance,
    arm: int,
    start: int,
    order: list[int],
    limit: int,
    ends_out: dict[int, PerLast] | None = None,
) -> tuple[dict[int, tuple[int, list[int]]], bool]:
    """Exact best (ticks, sequence) of every block order[start:j] for this arm, up to HK_MAX
    fruit or the first block slower than `limit`; False when a longer block might still fit."""
    nodes = order[start : start + HK_MAX]
    tables = held_karp(inst, arm, nodes, limit)
    out: dict[int, tuple[int, list[int]]] = {start: (0, [])}
    for j, per_last in enumerate(tables, start=1):
        out[start + j] = min(per_last.values(), key=lambda v: (v[0], inst.arm_distance(arm, v[1])))
        if ends_out is not None:
            ends_out[start + j] = per_last
    closed = len(tables) < len(nodes) or start + len(nodes) >= len(order)
    if tables and min(v[0] for v in tables[-1].values()) > limit:
        closed = True
    return out, closed


class BlockOracle:
    """Exact block tables where computed, valid lower bounds elsewhere, per arm and block."""

    def __init__(self, inst: Instance, limit: int, budget: Budget | None = None) -> None:
        self.inst = inst
        self.limit = limit
        self.budget = budget  # charged for every table grown and partition walk (None: not counted)
        self.order = x_order(inst)
        self.xs = [float(inst.points[f, 0]) for f in self.order]
        n, m = inst.n, inst.m
        # ends[k][i][j]: exact per-last table of block order[i:j] on arm k
        self.ends: list[list[dict[int, PerLast]]] = [[{} for _ in range(n + 1)] for _ in range(m)]
        self.length = [[0] * (n + 1) for _ in range(m)]  # fruit covered by Held-Karp at start i
        self.closed = [[False] * (n + 1) for _ in range(m)]  # no block beyond `length` fits the limit
        self.exact_min = [[0] * (n + 2) for _ in range(m)]  # best exact value of the longest block at i
        self._inarc_cache: dict[tuple[int, int, int], int] = {}
        self._lower_cache: dict[tuple[int, int, int], int] = {}
        self._done = [[False] * (n + 1) for _ in range(m)]
        f_ticks = inst.fruit_ticks.astype(np.int64).copy()
        if n > 1:
            np.fill_diagonal(f_ticks, np.iinfo(np.int64).max // 4)
            self._entry = f_ticks.min(axis=0)  # cheapest step into each fruit from another fruit
        else:
            self._entry = np.zeros(n, np.int64)

    def _row(self, k: int, i: int) -> None:
        if not self._done[k][i]:
            self._done[k][i] = True
            self._grow(k, i, HK_MAX)

    def _trim(self, k: int, nodes: list[int]) -> list[int]:
        """Drop the tail of `nodes` beyond the first prefix whose cheap bound passes the limit."""
        if not nodes:
            return nodes
        idx = np.asarray(nodes)
        entry = self._entry[idx]
        first = np.minimum.accumulate(self.inst.home_ticks[k, idx] - entry)
        lb = np.cumsum(entry) + first
        over = np.nonzero(lb > self.limit)[0]
        return nodes if over.size == 0 else nodes[: int(over[0]) + 1]

    def _grow(self, k: int, i: int, length: int) -> None:
        n = self.inst.n
        nodes = self._trim(k, self.order[i : min(n, i + length)])
        tables = held_karp(self.inst, k, nodes, self.limit)
        self.count("hk", hk_ops(len(nodes)))
        e = self.ends[k][i]
        for j, per_last in enumerate(tables, start=1):
            e[i + j] = per_last
        self.length[k][i] = len(tables)
        over = bool(tables) and min(v[0] for v in tables[-1].values()) > self.limit
        self.closed[k][i] = over or i + len(tables) >= n or len(tables) == 0
        self.exact_min[k][i] = min(v[0] for v in tables[-1].values()) if tables else 0

    def count(self, kind: str, ops: float) -> None:
        if self.budget is not None:
            self.budget.count(kind, ops)

    def max_end(self, k: int, i: int) -> int:
        """Largest j worth considering for a block starting at i on arm k."""
        self._row(k, i)
        if self.closed[k][i]:
            return i + self.length[k][i]
        return self.inst.n

    def is_exact(self, k: int, i: int, j: int) -> bool:
        self._row(k, i)
        return j <= i + self.length[k][i]

    def best_exact(self, k: int, i: int, j: int) -> int:
        return min(v[0] for v in self.ends[k][i][j].values())

    def _inarc(self, k: int, i: int, j: int) -> int:
        key = (k, i, j)
        if key not in self._inarc_cache:
            idx = np.asarray(self.order[i:j])
            self.count("hk", len(idx) ** 2)
            sub = self.inst.fruit_ticks[np.ix_(idx, idx)].astype(np.int64)
            np.fill_diagonal(sub, np.iinfo(np.int64).max // 4)
            entry = (
                np.minimum(sub.min(axis=0), self.inst.home_ticks[k, idx])
                if len(idx) > 1
                else self.inst.home_ticks[k, idx]
            )
            self._inarc_cache[key] = int(entry.sum())
        return self._inarc_cache[key]

    def lower(self, k: int, i: int, j: int) -> int:
        """A valid lower bound on block order[i:j] on arm k (exact when computed)."""
        if self.is_exact(k, i, j):
            return self.best_exact(k, i, j)
        key = (k, i, j)
        if key not in self._lower_cache:
            lb = self._inarc(k, i, j)
            self.count("label", j - i)
            for s in range(i, j):
                self._row(k, s)
                end = min(j, s + self.length[k][s])
                if end > s:
                    lb = max(lb, self.exact_min[k][s] if end == s + self.length[k][s] else self.best_exact(k, s, end))
            self._lower_cache[key] = lb
        return self._lower_cache[key]

    def refine(self, k: int, i: int, j: int) -> bool:
        """Make block order[i:j] exact when it is short enough; False when it cannot be."""
        if self.is_exact(k, i, j):
            return True
        if j - i > HK_LAZY_MAX:
            return False
        self._done[k][i] = True
        self._grow(k, i, j - i)
        self._lower_cache.clear()
        return True


def hk_ops(t: int) -> int:
    """The work counted for a Held-Karp table over t nodes: its (subset, last, previous) steps."""
    return (1 << t) * t * t if t > 0 else 0


def relaxation(inst: Instance, oracle: BlockOracle, budget: Budget | None = None) -> Relaxation:
    """The least interaction-free makespan over order-respecting plans picking every fruit.

    Besides the rail order it keeps two conditions every collision-free plan meets: carriages
    at rest for ever (a finished arm at its last fruit, an idle arm at home) stay Delta apart,
    and an idle arm's neighbours keep Delta clear of its home. A block known only by a bound
    takes the most permissive resting position (its leftmost fruit towards the right
    neighbour, its rightmost towards the left one), so the value stays a lower bound.
    """
    refinements = 0
    unrefinable: set[tuple[int, int, int]] = set()
    # the programme itself stops when its window (at least RELAX_FLOOR units: a first bound is
    # given room even under a tiny budget) is spent; a stopped run leaves the last finished one
    hard = None if budget is None else budget.at_least(RELAX_FLOOR)
    last: tuple[int, list[tuple[int, int, int]], int] | None = None
    while True:
        try:
            value, path = _partition_programme(inst, oracle, hard)
        except _Stopped:
            if last is not None:
                return _as_relaxation(inst, oracle, *last, exact=False)
            # not one run finished: no partition bound (the caller falls back to a simpler one)
            return Relaxation(0, [], False, [], refinements)
        if path is None:
            # every plan exceeds the limit (the quick plan's makespan): the limit itself is
            # attained by the quick plan, so limit + 1 is never returned for a feasible instance
            return Relaxation(oracle.limit + 1, [], True, [], refinements)
        pending = [(k, i, j) for k, (i, j, _) in enumerate(path) if j > i and not oracle.is_exact(k, i, j)]
        todo = [b for b in pending if b not in unrefinable]
        timed_out = budget is not None and budget.done()
        if not pending or not todo or timed_out:
            return _as_relaxation(inst, oracle, value, path, refinements, exact=not pending)
        last = (value, path, refinements)
        for b in todo:
            if not oracle.refine(*b):
                unrefinable.add(b)
            else:
                refinements += 1


def _as_relaxation(
    inst: Instance, oracle: BlockOracle, value: int, path: list[tuple[int, int, int]], refinements: int, exact: bool
) -> Relaxation:
    """The programme's partition as a relaxation: its value (a valid bound) and block orders."""
    seqs: Sequences = []
    for k, (i, j, last) in enumerate(path):
        if j == i:
            seqs.append([])
        elif oracle.is_exact(k, i, j) and last in oracle.ends[k][i][j]:
            seqs.append(oracle.ends[k][i][j][last][1])
        elif j - i <= LONG_BLOCK:
            seqs.append(best_sequence(inst, k, oracle.order[i:j]))
        else:  # 2-opt grows like the cube of the block: nearest neighbour only (counted)
            oracle.count("label", (j - i) ** 2)
            seqs.append(nearest_neighbour(inst, k, oracle.order[i:j]))
    blocks = [(i, j) for i, j, _ in path]
    return Relaxation(min(int(value), oracle.limit + 1), seqs, exact, blocks, refinements)


class _Stopped(Exception):  # the partition programme's window is spent
    pass


def partitions_below(
    oracle: BlockOracle, m: int, upper: int, cap: int | None = None
) -> list[tuple[int, list[tuple[int, int]]]]:
    """(largest block bound, blocks), least first, of the contiguous partitions whose every
    block's valid lower bound is below `upper` (every plan faster than `upper` uses one of
    them; resting conditions left out); the first `cap` found when capped."""
    n = oracle.inst.n
    out: list[tuple[int, list[tuple[int, int]]]] = []
    dead: set[tuple[int, int]] = set()  # (arm, start) from which no partition completes below upper

    def walk(k: int, i: int, value: int, path: list[tuple[int, int]]) -> None:
        oracle.count("label", 1)
        if (cap is not None and len(out) >= cap) or (k, i) in dead:
            return
        if k == m:
            if i == n:
                out.append((value, path))
            return
        found = len(out)
        last = n if k == m - 1 else oracle.max_end(k, i)
        for j in range(n if k == m - 1 else i, last + 1):
            bound = oracle.lower(k, i, j) if j > i else 0
            if bound >= upper:
                if j > i:
                    break  # a longer block is no faster
                continue
            walk(k + 1, j, max(value, bound), [*path, (i, j)])
        if len(out) == found:
            dead.add((k, i))  # whatever the path before, nothing completes from here

    walk(0, 0, 0, [])
    return sorted(out)


def _partition_programme(
    inst: Instance, oracle: BlockOracle, stop: Budget | None = None
) -> tuple[int, list[tuple[int, int, int]] | None]:
    """Min over partitions of the slowest block (exact values or bounds), with the resting
    conditions; per arm (i, j, last fruit or -1). Raises `_Stopped` once `stop` is spent (checked
    at every state: the block tables grown on the way are charged as they are grown)."""
    n, m = inst.n, inst.m
    xs = oracle.xs
    homes = [h[0] for h in inst.homes]
    gap = inst.robot.min_gap_m - 1e-9
    limit = oracle.limit
    # state: (fruit placed j, final X of the previous arm, was it idle) -> (value, back)
    State = tuple[int, float, bool]
    Back = tuple[State, tuple[int, int, int]] | None
    layer: dict[State, tuple[int, Back]] = {(0, -float("inf"), False): (0, None)}
    history: list[dict[State, tuple[int, Back]]] = []
    for k in range(m):
        nxt: dict[State, tuple[int, Back]] = {}

        def offer(state: State, val: int, back: Back, nxt: dict[State, tuple[int, Back]] = nxt) -> None:
            if val <= limit and (state not in nxt or val < nxt[state][0]):
                nxt[state] = (val, back)

        for state, (val, _) in layer.items():
            if stop is not None and stop.done():
                raise _Stopped
            j0, f_prev, idle_prev = state
            # arm k idle at home for ever
            if homes[k] - f_prev >= gap and (idle_prev or j0 == 0 or xs[j0 - 1] <= homes[k] - gap):
                offer((j0, homes[k], True), val, (state, (j0, j0, -1)))
            if j0 >= n or (idle_prev and xs[j0] < f_prev + gap):
                continue  # no fruit left, or the next fruit lies within Delta of an idle home
            for j in range(j0 + 1, oracle.max_end(k, j0) + 1):
                if oracle.is_exact(k, j0, j):
                    for last, (ticks, _) in oracle.ends[k][j0][j].items():
                        x_last = float(inst.points[last, 0])
                        if x_last - f_prev < gap:
                            continue
                        offer((j, x_last, False), max(val, ticks), (state, (j0, j, last)))
                else:
                    if stop is not None and stop.done():
                        raise _Stopped
                    lb = oracle.lower(k, j0, j)
                    if lb > limit:
                        break  # longer blocks are slower still
                    if xs[j - 1] - f_prev < gap:
                        continue
                    offer((j, xs[j0], False), max(val, lb), (state, (j0, j, -1)))
        # Pareto pruning: for the same (j, idle), a state with a smaller resting X and no larger
        # value is at least as good for every later arm.
        pruned: dict[State, tuple[int, Back]] = {}
        groups: dict[tuple[int, bool], list[tuple[State, tuple[int, Back]]]] = {}
        for st, v in nxt.items():
            groups.setdefault((st[0], st[2]), []).append((st, v))
        for items in groups.values():
            items.sort(key=lambda it: (it[0][1], it[1][0]))
            best_val = None
            for st, v in items:
                if best_val is None or v[0] < best_val:
                    pruned[st] = v
                    best_val = v[0]
        history.append(pruned)
        oracle.count("label", len(nxt))
        layer = pruned
    finals = [(v, st) for st, (v, _) in layer.items() if st[0] == n]
    if not finals:
        return limit + 1, None
    value, state = min(finals, key=lambda t: (t[0], t[1][1]))
    path: list[tuple[int, int, int]] = [(0, 0, -1)] * m
    for k in range(m - 1, -1, -1):
        _, back = history[k][state]
        assert back is not None
        state, step = back
        path[k] = step
    return value, path
