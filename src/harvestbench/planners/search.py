"""The optimal planner's search while the gap is open: the incumbent and the bound (`_Search`),
border-staged orders and the local search over per-arm border choices and boundary moves."""

from __future__ import annotations

import time
from typing import Any

from harvestbench.planners.budget import Budget
from harvestbench.planners.instance import Instance, Sequences
from harvestbench.planners.relaxation import BlockOracle
from harvestbench.planners.staged import staged_sequence
from harvestbench.planners.upper import _Candidate, _evaluate


class _Search:
    """The incumbent, the proven bound, the call's budget, and when (wall seconds, which vary
    from run to run, and work units, which do not) the first plan and the proof were obtained."""

    def __init__(self, inst: Instance, budget: Budget) -> None:
        self.inst = inst
        self.budget = budget
        self.t0 = time.perf_counter()
        self.best: _Candidate | None = None
        self.bound_ticks = 0
        self.proof_time: float | None = None
        self.proof_work: float | None = None
        self.first_plan_time: float | None = None
        self.first_plan_work: float | None = None
        self.evaluated: set[tuple[tuple[int, ...], ...]] = set()

    def _check(self) -> None:
        if self.proof_time is None and self.proven():
            self.proof_time = time.perf_counter() - self.t0
            self.proof_work = self.budget.total_spent

    def proven(self) -> bool:
        b = self.best
        return b is not None and b.key(self.inst)[0] == 0 and b.timing.makespan_ticks <= self.bound_ticks

    def raise_bound(self, ticks: int) -> None:
        if ticks > self.bound_ticks:
            self.bound_ticks = ticks
            self._check()

    def evaluate(self, seqs: Sequences, budget: Budget, hint: Sequences | None = None) -> _Candidate | None:
        """Time `seqs` within `budget` (from the start ticks `hint`, a schedule known to be
        feasible, if given); each candidate looked at is charged, timed or not."""
        budget.count("candidate", 1)
        sig = tuple(tuple(s) for s in seqs)
        if sig in self.evaluated:
            return None
        self.evaluated.add(sig)
        cand = _evaluate(self.inst, seqs, budget, hint)
        if cand is not None and (self.best is None or cand.key(self.inst) < self.best.key(self.inst)):
            self.best = cand
            if self.first_plan_time is None:
                self.first_plan_time = time.perf_counter() - self.t0
                self.first_plan_work = self.budget.total_spent
            self._check()
        return cand


BORDER_M = (0.15, 0.1, 0.2, 0.3, 0.05)


def _staged_arm(inst: Instance, k: int, block: list[int], border: float | None) -> list[int]:
    """Arm k's order over its block: fruit within `border` of the left end first and within
    `border` of the right end last (so neighbours meet at a border at different times), each
    stage fastest; None: the fastest order without stages."""
    if border is None or not block:
        return staged_sequence(inst, k, [block])
    x0 = float(inst.points[block[0], 0])
    x1 = float(inst.points[block[-1], 0])
    first = [f for f in block if k > 0 and float(inst.points[f, 0]) < x0 + border]
    last = [f for f in block if k < inst.m - 1 and f not in first and float(inst.points[f, 0]) > x1 - border]
    middle = [f for f in block if f not in first and f not in last]
    return staged_sequence(inst, k, [first, middle, last])


def _staged_plans(inst: Instance, oracle: BlockOracle, blocks: list[tuple[int, int]]) -> list[Sequences]:
    return [[_staged_arm(inst, k, oracle.order[i:j], b) for k, (i, j) in enumerate(blocks)] for b in BORDER_M]


EVAL_CAP = 2.0  # most work (units) one candidate's timing gets in a search


def _local_search(
    inst: Instance, oracle: BlockOracle, blocks: list[tuple[int, int]], state: _Search, budget: Budget
) -> None:
    """Per-arm border choices and one-fruit boundary moves, each candidate timed (first
    improvement), from the relaxation's partition; when it stalls, again from a random
    perturbation of the incumbent (seeded), until proven or the budget is spent."""
    import random

    if state.best is None:
        return
    rng = random.Random(inst.n * 7919 + inst.m)
    cache: dict[tuple[int, int, int, float | None], list[int]] = {}
    start_blocks = list(blocks)
    start_border: list[float | None] = [BORDER_M[0]] * inst.m
    for b0 in BORDER_M:
        seqs0 = [_staged_arm(inst, k, oracle.order[i:j], b0) for k, (i, j) in enumerate(start_blocks)]
        if [list(s) for s in seqs0] == state.best.seqs:
            start_border = [b0] * inst.m
            break
    best_blocks, best_border = start_blocks, start_border
    while not state.proven() and not budget.done():
        before = state.best.key(inst)
        best_blocks, best_border = _descend(inst, oracle, best_blocks, best_border, state, budget, cache)
        if state.best.key(inst) < before:
            continue
        # stalled: perturb the incumbent's partition and border choices, then descend again
        bl = list(best_blocks)
        for _ in range(rng.randint(1, 3)):
            a = rng.randrange(max(1, inst.m - 1))
            if a + 1 < inst.m and bl[a][1] == bl[a + 1][0]:
                cut = bl[a][1] + rng.choice((-2, -1, 1, 2))
                if bl[a][0] <= cut <= bl[a + 1][1]:
                    bl[a], bl[a + 1] = (bl[a][0], cut), (cut, bl[a + 1][1])
        bd = [rng.choice([None, *BORDER_M]) if rng.random() < 0.3 else b for b in best_border]
        seqs = [_arm_cached(inst, oracle, cache, k, i, j, bd[k]) for k, (i, j) in enumerate(bl)]
        cand = state.evaluate(seqs, budget.part(EVAL_CAP))
        if cand is not None:
            _descend(inst, oracle, bl, bd, state, budget, cache, cand.key(inst))


def _arm_cached(
    inst: Instance,
    oracle: BlockOracle,
    cache: dict[tuple[int, int, int, float | None], list[int]],
    k: int,
    i: int,
    j: int,
    b: float | None,
) -> list[int]:
    key = (k, i, j, b)
    if key not in cache:
        cache[key] = _staged_arm(inst, k, oracle.order[i:j], b)
        if oracle.budget is not None:
            oracle.budget.count("hk", _staged_ops(j - i))
    return cache[key]


def _staged_ops(size: int) -> int:
    """Held-Karp steps of a staged order of `size` fruit (at most the stage limit of 13 exact)."""
    t = min(size, 13)
    return (1 << t) * t * t


def _descend(
    inst: Instance,
    oracle: BlockOracle,
    blocks: list[tuple[int, int]],
    border: list[float | None],
    state: _Search,
    budget: Budget,
    cache: dict[tuple[int, int, int, float | None], list[int]],
    start_key: tuple[int, int, float] | None = None,
) -> tuple[list[tuple[int, int]], list[float | None]]:
    """First-improvement descent from (blocks, border); returns where it ended."""
    assert state.best is not None
    choices: list[float | None] = [None, *BORDER_M]
    cur_blocks = list(blocks)
    cur_border = list(border)

    def seqs_of(bl: list[tuple[int, int]], bd: list[float | None]) -> Sequences:
        return [_arm_cached(inst, oracle, cache, k, i, j, bd[k]) for k, (i, j) in enumerate(bl)]

    cur_key = start_key if start_key is not None else state.best.key(inst)
    improved = True
    while improved and not state.proven() and not budget.done():
        improved = False
        for k in _critical_arms(inst, state, cur_blocks, cur_border, seqs_of):
            moves: list[tuple[list[tuple[int, int]], list[float | None]]] = []
            for b in choices:
                if b != cur_border[k]:
                    bd = list(cur_border)
                    bd[k] = b
                    moves.append((cur_blocks, bd))
            for nb in (k - 1, k + 1):
                if 0 <= nb < inst.m:
                    for b in choices:
                        if b != cur_border[nb]:
                            bd = list(cur_border)
                            bd[nb] = b
                            moves.append((cur_blocks, bd))
            # move one fruit across a border of arm k
            for a, c in ((k - 1, k), (k, k + 1)):
                if a >= 0 and c < inst.m:
                    (ia, ja), (ic, jc) = cur_blocks[a], cur_blocks[c]
                    if ja == ic:
                        for shift in (-1, 1):
                            cut = ja + shift
                            if ia <= cut <= jc:
                                bl = list(cur_blocks)
                                bl[a], bl[c] = (ia, cut), (cut, jc)
                                moves.append((bl, cur_border))
            for bl, bd in moves:
                if state.proven() or budget.done():
                    return cur_blocks, cur_border
                seqs = seqs_of(bl, bd)
                budget.count("candidate", 1)
                if max(inst.arm_ticks(q, s) for q, s in enumerate(seqs)) >= cur_key[1]:
                    continue  # cannot beat the incumbent even without waits
                cand = state.evaluate(seqs, budget.part(EVAL_CAP))
                if cand is not None and cand.key(inst) < cur_key:
                    cur_blocks, cur_border, cur_key = bl, bd, cand.key(inst)
                    improved = True
                    break
            if improved:
                break
    return cur_blocks, cur_border


def _critical_arms(
    inst: Instance,
    state: _Search,
    blocks: list[tuple[int, int]],
    border: list[float | None],
    seqs_of: Any,
) -> list[int]:
    """Arms by finishing time, latest first: the incumbent's timing when (blocks, border) is
    the incumbent, else the interaction-free times."""
    b = state.best
    assert b is not None
    seqs = seqs_of(blocks, border)
    finish = []
    if [list(s) for s in seqs] == b.seqs:
        for k, seq in enumerate(b.seqs):
            if seq:
                last = b.timing.starts[k][-1] + inst.step_ticks(seq[-2] if len(seq) > 1 else -1, seq[-1], k)
                finish.append((last, k))
    else:
        finish = [(inst.arm_ticks(k, s), k) for k, s in enumerate(seqs) if s]
    return [k for _, k in sorted(finish, reverse=True)]
