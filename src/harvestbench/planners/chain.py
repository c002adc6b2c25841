"""Plans at a level by chained single-arm schedules (on every instance; on dense borders the one
search that reaches blocks too long for the interaction model).

One arm (the anchor) runs a fastest order of its block without a wait; then, outwards from it,
each next arm gets the order and start times that finish its block earliest while never coming
closer than Delta to the arm fixed before it: a Held-Karp-style program over (fruit picked,
last fruit) whose label is the earliest end of the last pick, each step started at the first
tick at which it and the wait before it are clear of the fixed neighbour (`_arm_program`); it is
exact over every order and wait but for the one-label rule below. The occupancy of an arm is the
lower level's (`timing.step_segments`): each X move cut into its pieces, each stay at a fruit's X
from the end of the move to the start of the next, the last one for ever, on the same integer
ticks, so a chain found here is a feasible schedule of the lower level's model (its
solution, timed again there from these starts, is never later).

It is a plan finder: a label keeps only the earliest end (a later one can matter where a wait at
the last fruit's X is not clear of the neighbour), and each arm ignores the arms not yet fixed,
so finding nothing proves nothing; a chain that ends at the bound is a proof (the caller times
it, and keeps the chain's own schedule where CP-SAT returns worse: `timing.schedule_timing`)."""

from __future__ import annotations

from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np

from harvestbench.planners.budget import Budget
from harvestbench.planners.instance import Instance
from harvestbench.planners.relaxation import partitions_below
from harvestbench.planners.timing import FIRST_PLAN_S, step_segments

if TYPE_CHECKING:
    from harvestbench.planners.relaxation import BlockOracle
    from harvestbench.planners.search import Search

_FAR = 1e9  # an X no carriage reaches
_NEVER = np.iinfo(np.int32).max


@dataclass(frozen=True)
class _Track:
    """An arm's occupancy per tick: the largest and least X it occupies during tick u (u < len);
    from the last tick on, its resting X for ever."""

    hi: np.ndarray
    lo: np.ndarray


def track(inst: Instance, arm: int, seq: list[int], starts: list[int], horizon: int) -> _Track:
    """The occupancy of arm `arm` running `seq` from `starts` (ticks), over [0, horizon)."""
    hi = np.full(horizon + 1, -_FAR)
    lo = np.full(horizon + 1, _FAR)

    def put(s: int, e: int, a: float, b: float) -> None:
        s, e = max(s, 0), min(e, horizon + 1)
        if e > s:
            hi[s:e] = np.maximum(hi[s:e], b)
            lo[s:e] = np.minimum(lo[s:e], a)

    hx = inst.homes[arm][0]
    put(0, starts[0] if seq else horizon + 1, hx, hx)
    prev = -1
    for q, f in enumerate(seq):
        nxt = starts[q + 1] if q + 1 < len(seq) else horizon + 1
        for o0, o1, a, b in step_segments(inst, arm, prev, f):
            put(starts[q] + o0, nxt if o1 is None else starts[q] + o1, a, b)
        prev = f
    return _Track(hi, lo)


class _Clearance:
    """Where a segment may lie per tick next to the fixed neighbours: its X low must stay at least
    Delta right of the left neighbour's high, its X high Delta left of the right neighbour's low
    (the pair test of `timing.conflicting_pairs`); past a track, its resting X for ever."""

    def __init__(self, left: _Track | None, right: _Track | None, gap: float, size: int) -> None:
        self.lo_floor = _extend(left.hi + gap, size) if left is not None else None  # need lo >= this
        self.hi_ceil = _extend(right.lo - gap, size) if right is not None else None  # need hi <= this
        self._max: dict[int, np.ndarray] = {}
        self._min: dict[int, np.ndarray] = {}

    def bad(self, lo: float, hi: float) -> np.ndarray:
        """Per tick, whether a segment over [lo, hi] there is too close to a neighbour."""
        size = len(self.lo_floor if self.lo_floor is not None else self.hi_ceil)  # type: ignore[arg-type]
        out = np.zeros(size, bool)
        if self.lo_floor is not None:
            out |= self.lo_floor > lo + 1e-9
        if self.hi_ceil is not None:
            out |= hi > self.hi_ceil + 1e-9
        return out

    def window_bad(self, length: int, lo: float, hi: float, count: int) -> np.ndarray:
        """bad over the window [t, t + length) for t in 0..count-1 (windows may run past the end)."""
        from scipy.ndimage import maximum_filter1d, minimum_filter1d

        out = np.zeros(count, bool)
        if length <= 0:
            return out
        h = length // 2
        if self.lo_floor is not None:
            if length not in self._max:
                self._max[length] = maximum_filter1d(self.lo_floor, size=length, mode="nearest")
            out |= self._max[length][h : h + count] > lo + 1e-9
        if self.hi_ceil is not None:
            if length not in self._min:
                self._min[length] = minimum_filter1d(self.hi_ceil, size=length, mode="nearest")
            out |= hi > self._min[length][h : h + count] + 1e-9
        return out


def _extend(a: np.ndarray, size: int) -> np.ndarray:
    """`a` cut or padded with its last value to `size`."""
    if len(a) >= size:
        return a[:size].copy()
    return np.concatenate([a, np.full(size - len(a), a[-1])])


def _next_true(mask: np.ndarray) -> np.ndarray:
    """next[t] = the least u >= t with mask[u] (_NEVER when none)."""
    idx = np.where(mask, np.arange(len(mask), dtype=np.int64), _NEVER)
    out: np.ndarray = np.minimum.accumulate(idx[::-1])[::-1]
    return out


def _arm_program(
    inst: Instance,
    arm: int,
    block: list[int],
    level: int,
    left: _Track | None,
    right: _Track | None,
    budget: Budget | None = None,
) -> tuple[list[int], list[int], int] | None:
    """(order, start ticks, end) of arm `arm` over `block` ending earliest, at most at `level`,
    clear of the fixed neighbours `left` and `right` (None: no neighbour fixed on that side), or
    None. Exact over orders and waits except that each (fruit set, last fruit) keeps its earliest
    end only. Its work (ticks scanned, labels) is charged to `budget` when given."""
    b = len(block)
    gap = inst.robot.min_gap_m
    home = b
    dur = np.zeros((b + 1, b), np.int64)
    for p in range(b + 1):
        for q in range(b):
            if p != q:
                dur[p, q] = inst.step_ticks(block[p] if p < b else -1, block[q], arm)
    horizon = level + 1
    size = horizon + (int(dur.max()) if dur.size else 0) + 2
    xs = [inst.xz(f, arm)[0] for f in block] + [inst.homes[arm][0]]
    free = np.full((b + 1, b, horizon), _NEVER, np.int64)
    if left is None and right is None:  # nothing to avoid: every start is clear
        next_bad = np.full((b + 1, horizon), _NEVER, np.int64)
        free[:] = np.arange(horizon)
        return _program(block, level, dur, free, next_bad, home, budget)
    clear = _Clearance(left, right, gap, size)
    next_bad = np.stack([_next_true(clear.bad(x, x))[:horizon] for x in xs])
    steps = {
        (p, q): step_segments(inst, arm, block[p] if p < b else -1, block[q])
        for p in range(b + 1)
        for q in range(b)
        if p != q
    }
    if budget is not None:
        budget.count("tick", horizon * (len(xs) + sum(len(parts) for parts in steps.values())))
    for (p, q), parts in steps.items():
        blocked = np.zeros(horizon, bool)  # per start tick t: some segment of the step is too close
        for o0, o1, lo, hi in parts:
            e = int(dur[p, q]) if o1 is None else o1
            blocked |= clear.window_bad(e - o0, lo, hi, horizon + o0)[o0:]
        free[p, q] = _next_true(~blocked)
    return _program(block, level, dur, free, next_bad, home, budget)


def _program(
    block: list[int],
    level: int,
    dur: np.ndarray,
    free: np.ndarray,
    next_bad: np.ndarray,
    home: int,
    budget: Budget | None = None,
) -> tuple[list[int], list[int], int] | None:
    """The layered program of `_arm_program` over bit sets of block positions."""
    b = len(block)
    if b == 0:
        return ([], [], 0) if next_bad[home, 0] == _NEVER else None
    full = (1 << b) - 1
    into = np.array([min(int(dur[p, q]) for p in range(b) if p != q) if b > 1 else 0 for q in range(b)])
    sets = np.arange(1 << b, dtype=np.int64)
    rest = np.zeros(1 << b, np.int64)  # least time still needed after the fruit of a set
    for q in range(b):
        rest += ((sets >> q) & 1 == 0) * into[q]
    # layer: (set, last, end of its pick, start of its step, parent index in the previous layer)
    s0 = np.zeros(1, np.int64)
    layers = [(s0, np.full(1, home), np.zeros(1, np.int64), np.zeros(1, np.int64), np.full(1, -1))]
    for _ in range(b):
        S, last, T, _, _ = layers[-1]
        out = []
        for q in range(b):
            sel = np.nonzero((S >> q) & 1 == 0)[0]
            if sel.size == 0:
                continue
            ls, ts = last[sel], T[sel]
            t = free[ls, q, ts]
            ok = (t < _NEVER) & (next_bad[ls, ts] >= t)
            t2 = t + dur[ls, q]
            s2 = S[sel] | (1 << q)
            ok &= t2 + rest[s2] <= level
            k = np.nonzero(ok)[0]
            out.append((s2[k], np.full(k.size, q), t2[k], t[k], sel[k]))
        if not out:
            return None
        S2, L2, T2, st, par = (np.concatenate(c) for c in zip(*out, strict=True))
        if budget is not None:
            budget.count("label", S2.size)
        key = S2 * b + L2
        order = np.lexsort((T2, key))
        _, first = np.unique(key[order], return_index=True)
        pick = order[first]
        layers.append((S2[pick], L2[pick], T2[pick], st[pick], par[pick]))
    S, last, T, _, _ = layers[-1]
    done = np.nonzero((full == S) & (next_bad[last, np.minimum(T, next_bad.shape[1] - 1)] == _NEVER))[0]
    if done.size == 0:
        return None
    i = int(done[np.argmin(T[done])])
    end = int(T[i])
    seq: list[int] = []
    starts: list[int] = []
    for layer in reversed(layers[1:]):
        seq.append(block[int(layer[1][i])])
        starts.append(int(layer[3][i]))
        i = int(layer[4][i])
    return seq[::-1], starts[::-1], end


def chain_plan(
    inst: Instance, blocks: list[list[int]], level: int, anchor: int, budget: Budget | None = None
) -> tuple[list[list[int]], list[list[int]]] | None:
    """(orders, start ticks) of every arm, each ending by `level`: the anchor's fastest order
    without waits, then each arm outwards from it scheduled against the neighbour fixed before
    it (`_arm_program`, its work charged to `budget`); None where some arm cannot end by `level` so."""
    m = inst.m
    size = level + 2
    seqs: list[list[int]] = [[] for _ in range(m)]
    starts: list[list[int]] = [[] for _ in range(m)]
    tracks: dict[int, _Track] = {}
    order = [anchor, *range(anchor - 1, -1, -1), *range(anchor + 1, m)]
    for k in order:
        left = tracks.get(k - 1) if k > anchor else None
        right = tracks.get(k + 1) if k < anchor else None
        got = _arm_program(inst, k, blocks[k], level, left, right, budget)
        if got is None:
            return None
        seqs[k], starts[k], _ = got
        tracks[k] = track(inst, k, seqs[k], starts[k], size)
    return seqs, starts


def chain_search(
    inst: Instance, oracle: BlockOracle, hint_blocks: list[tuple[int, int]], state: Search, budget: Budget
) -> None:
    """Chains at levels rising from the bound (`CHAIN_LEVELS` ticks above it), on the hinted
    partition (the relaxation's) and the least partitions within the level, anchored at their
    slowest blocks, until `budget` is spent; the first chain found is timed (from its starts) and
    the search ends: at the bound it is a proof."""
    for step in CHAIN_LEVELS:
        level = state.bound_ticks + step
        best = state.best
        if best is not None and best.key(inst)[0] == 0 and best.timing.makespan_ticks <= level:
            return
        parts = [p for _, p in sorted(partitions_below(oracle, inst.m, level + 1, cap=CHAIN_SCAN))]
        parts = [hint_blocks, *(p for p in parts if p != hint_blocks)][:CHAIN_PARTS]
        for part in parts:
            values = [oracle.lower(k, i, j) if j > i else 0 for k, (i, j) in enumerate(part)]
            if max(values) > level or max(j - i for i, j in part) > CHAIN_BLOCK:
                continue
            for anchor in sorted(range(inst.m), key=lambda k: -values[k])[:CHAIN_ANCHORS]:
                if state.proven() or budget.done():
                    return
                got = chain_plan(inst, [oracle.order[i:j] for i, j in part], level, anchor, budget)
                if got is not None:
                    state.evaluate(got[0], budget.at_least(FIRST_PLAN_S), hint=got[1])
                    return


# ticks above the bound (measured on dense 60 x 4: the first chain lies 0-27 ticks above it; on
# dense 40 x 4 seed 5 it takes the level 250)
CHAIN_LEVELS = (0, 10, 30, 60, 100, 160, 250)
CHAIN_SCAN = 40  # partitions within a level looked at, the least CHAIN_PARTS - 1 taken
CHAIN_PARTS = 3
CHAIN_ANCHORS = 2
CHAIN_BLOCK = 18  # longest block (the program has up to 2^18 fruit sets)
