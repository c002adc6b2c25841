"""The optimal planner: least-makespan collision-free plans with a proven bound at every size.

Bound (`relaxation`): the interaction-free optimum over contiguous X-partitions (exact
Held-Karp blocks where computed, valid block bounds elsewhere, refined on demand), with the
resting conditions every collision-free plan meets. It holds for every plan that picks every
fruit, so the reported gap is always to a proven bound.

Plans: the relaxation's partition with its fastest orders and with border-staged orders
(fruit near a block's left end first, near its right end last, so neighbours reach a shared
border at different times), each timed collision-free by the lower level
(`timing.solve_timing`); then, while the gap is open and for the whole budget, a local search
over per-arm border choices and one-fruit boundary moves, and (up to `max_upper_fruit` fruit)
the CP-SAT upper level (assignment with the rail order + one circuit per arm) coupled to the
lower level by logic-based Benders cuts, which also raises the bound. The call returns as
soon as the makespan is proven; the distance tie-break among plans of the proven makespan
runs only when asked (`tie_break`) and for at most `distance_time_s`.
"""

from __future__ import annotations

import itertools
import time
from dataclasses import dataclass, field
from typing import Any, Literal

import numpy as np

from harvestbench.plan import Plan
from harvestbench.planners.instance import Instance, Sequences
from harvestbench.planners.partition import equal_count_plan, partition_dp, x_order
from harvestbench.planners.relaxation import BlockOracle, relaxation, staged_sequence
from harvestbench.planners.timing import TimingResult, solve_timing

PlanStatus = Literal["optimal", "feasible", "infeasible"]
MM = 1000.0  # distance in millimetres inside the solver


@dataclass
class PlannerReport:
    """What the planner found and how sure it is."""

    planner: str
    status: PlanStatus
    makespan_s: float
    distance_m: float
    n_fruit: int
    n_picked: int
    bound_makespan_s: float
    gap: float
    solve_time_s: float
    iterations: int = 0
    note: str = ""
    extra: dict[str, Any] = field(default_factory=dict)
    # what is proven: the makespan (optimal / feasible / infeasible), the distance tie-break
    # (optimal / feasible / not_requested), and when the final makespan proof was obtained
    makespan_status: str = "feasible"
    distance_status: str = "feasible"
    proof_time_s: float | None = None
    bound_valid: bool = False  # True: bound_makespan_s is a proven lower bound, gap is meaningful

    def to_json(self) -> dict[str, Any]:
        return {
            "planner": self.planner,
            "status": self.status,
            "makespan_s": self.makespan_s,
            "distance_m": self.distance_m,
            "n_fruit": self.n_fruit,
            "n_picked": self.n_picked,
            "objective_bound_makespan_s": self.bound_makespan_s,
            "gap": self.gap,
            "solve_time_s": self.solve_time_s,
            "iterations": self.iterations,
            "note": self.note,
            "makespan_status": self.makespan_status,
            "distance_status": self.distance_status,
            "proof_time_s": self.proof_time_s,
            "bound_valid": self.bound_valid,
            **self.extra,
        }


@dataclass(frozen=True)
class PlannerResult:
    plan: Plan
    report: PlannerReport


@dataclass
class _Candidate:
    seqs: Sequences
    timing: TimingResult

    def key(self, inst: Instance) -> tuple[int, int, float]:
        picked = sum(len(s) for s in self.seqs)
        dist = sum(inst.arm_distance(k, s) for k, s in enumerate(self.seqs))
        return (inst.n - picked, self.timing.makespan_ticks, round(dist * MM))


def _evaluate(inst: Instance, seqs: Sequences, time_left: float, threads: int) -> _Candidate | None:
    t = solve_timing(inst, seqs, time_limit_s=max(0.05, time_left), threads=threads)
    if t.status in ("optimal", "feasible"):
        return _Candidate([list(s) for s in seqs], t)
    return None


class _UpperModel:
    """Assignment + sequencing with the interaction-free objective; cuts are added in place."""

    def __init__(self, inst: Instance, allow_unpicked: bool) -> None:
        from ortools.sat.python import cp_model

        self.cp = cp_model
        self.inst = inst
        n, m = inst.n, inst.m
        model = cp_model.CpModel()
        self.model = model
        self.assign = [[model.new_bool_var(f"a{f}_{k}") for k in range(m)] for f in range(n)]
        self.unpicked = [model.new_bool_var(f"u{f}") for f in range(n)]
        for f in range(n):
            model.add_exactly_one([*self.assign[f], self.unpicked[f]])
            if not allow_unpicked:
                model.add(self.unpicked[f] == 0)
        # Rail order: arm index never decreases along X (level fruit may go either way).
        arm_of = [model.new_int_var(0, m - 1, f"arm{f}") for f in range(n)]
        for f in range(n):
            for k in range(m):
                model.add(arm_of[f] == k).only_enforce_if(self.assign[f][k])
        order = x_order(inst)
        for a, b in itertools.pairwise(order):
            if inst.points[b, 0] > inst.points[a, 0] + 1e-12:
                model.add(arm_of[a] <= arm_of[b])
        # One circuit per arm: node 0 is the home, node f + 1 is fruit f.
        self.arcs: list[list[tuple[int, int, Any]]] = []
        self.finals: list[Any] = []
        self.empty: list[Any] = []
        horizon = int(inst.home_ticks.max() + inst.fruit_ticks.max() * max(1, n)) + 1
        self.makespan = model.new_int_var(0, horizon, "makespan")
        dist_terms = []
        for k in range(m):
            arcs: list[tuple[int, int, Any]] = []
            time_terms = []
            empty = model.new_bool_var(f"empty{k}")
            model.add(sum(self.assign[f][k] for f in range(n)) == 0).only_enforce_if(empty)
            model.add(sum(self.assign[f][k] for f in range(n)) >= 1).only_enforce_if(empty.negated())
            circuit: list[tuple[int, int, Any]] = [(0, 0, empty)]
            back_lits: list[Any] = []
            for f in range(n):
                circuit.append((f + 1, f + 1, self.assign[f][k].negated()))
                lit = model.new_bool_var("")
                circuit.append((0, f + 1, lit))
                arcs.append((-1, f, lit))
                time_terms.append(int(inst.home_ticks[k, f]) * lit)
                dist_terms.append(round(inst.step_distance(-1, f, k) * MM) * lit)
                back = model.new_bool_var("")
                circuit.append((f + 1, 0, back))
                back_lits.append(back)
                for g in range(n):
                    if g == f:
                        continue
                    lit = model.new_bool_var("")
                    circuit.append((f + 1, g + 1, lit))
                    arcs.append((f, g, lit))
                    time_terms.append(int(inst.fruit_ticks[f, g]) * lit)
                    dist_terms.append(round(inst.step_distance(f, g, k) * MM) * lit)
            model.add_circuit(circuit)
            model.add(self.makespan >= sum(time_terms))
            self.arcs.append(arcs)
            # Where the arm rests for ever: its last fruit, or its home when it has none.
            final = model.new_int_var(-(10**9), 10**9, f"final{k}")
            model.add(final == _um(inst.homes[k][0])).only_enforce_if(empty)
            for f in range(n):
                model.add(final == _um(float(inst.points[f, 0]))).only_enforce_if(back_lits[f])
            self.finals.append(final)
            self.empty.append(empty)
        # Necessary for a collision-free timing: resting carriages keep Delta apart, and no
        # fruit lies where an idle arm's home (never left) leaves no room for its own arm.
        gap = _um(inst.robot.min_gap_m) - 1
        for k in range(m - 1):
            model.add(self.finals[k + 1] - self.finals[k] >= gap)
        for e in range(m):
            he = inst.homes[e][0]
            for f in range(n):
                xf = float(inst.points[f, 0])
                for j in range(m):
                    room = (e - j) * inst.robot.min_gap_m - 1e-9
                    if (j < e and xf > he - room) or (j > e and xf < he - room):
                        model.add_bool_or([self.empty[e].negated(), self.assign[f][j].negated()])
        dist_max = sum(
            round(max(inst.step_distance(-1, f, k) for k in range(m)) * MM)
            + round(max([inst.step_distance(g, f, 0) for g in range(n) if g != f] or [0.0]) * MM)
            for f in range(n)
        )
        self.w_time = dist_max + 1
        self.w_unpicked = self.w_time * (horizon + 1)
        model.minimize(self.w_unpicked * sum(self.unpicked) + self.w_time * self.makespan + sum(dist_terms))

    def objective_of(self, key: tuple[int, int, float]) -> int:
        return int(self.w_unpicked * key[0] + self.w_time * key[1] + key[2])

    def hint(self, seqs: Sequences) -> None:
        self.model.clear_hints()  # type: ignore[no-untyped-call]
        chosen = set()
        for k, seq in enumerate(seqs):
            prev = -1
            for f in seq:
                chosen.add((k, prev, f))
                prev = f
        on_arm = {f: k for k, seq in enumerate(seqs) for f in seq}
        for f in range(self.inst.n):
            for k in range(self.inst.m):
                self.model.add_hint(self.assign[f][k], on_arm.get(f) == k)
            self.model.add_hint(self.unpicked[f], f not in on_arm)
        for k, arcs in enumerate(self.arcs):
            for a, b, lit in arcs:
                self.model.add_hint(lit, (k, a, b) in chosen)

    def solve(self, time_limit: float, threads: int) -> tuple[str, Sequences | None, int]:
        cp = self.cp
        solver = cp.CpSolver()
        solver.parameters.max_time_in_seconds = max(0.05, time_limit)
        solver.parameters.num_workers = max(1, threads)
        status = solver.solve(self.model)
        if status == cp.INFEASIBLE:
            return "infeasible", None, 0
        bound = int(solver.best_objective_bound) if status in (cp.OPTIMAL, cp.FEASIBLE) else 0
        if status not in (cp.OPTIMAL, cp.FEASIBLE):
            return "unknown", None, bound
        seqs: Sequences = []
        for arcs in self.arcs:
            nxt = {a: b for a, b, lit in arcs if solver.boolean_value(lit)}
            seq, cur = [], -1
            while cur in nxt:
                cur = nxt[cur]
                seq.append(cur)
            seqs.append(seq)
        return ("optimal" if status == cp.OPTIMAL else "feasible"), seqs, bound

    def cut(self, seqs: Sequences) -> None:
        """Exclude exactly this set of sequences from the upper level."""
        lits = []
        chosen = {(k, a, b) for k, seq in enumerate(seqs) for a, b in zip([-1, *seq], seq, strict=False)}
        for k, arcs in enumerate(self.arcs):
            for a, b, lit in arcs:
                if (k, a, b) in chosen:
                    lits.append(lit)
        # also pin the empty arms: the same arcs with extra fruit elsewhere is a different plan
        unpicked = {f for f in range(self.inst.n)} - {f for s in seqs for f in s}
        extra = [self.unpicked[f] for f in unpicked]
        self.model.add_bool_or([lit.negated() for lit in lits] + [u.negated() for u in extra] or [self.unpicked[0]])


def plan_optimal(
    inst: Instance,
    time_limit_s: float = 10.0,
    threads: int = 2,
    max_upper_fruit: int = 40,
    tie_break: bool = False,
    distance_time_s: float = 2.0,
) -> PlannerResult:
    """Collision-free plan of least makespan; proven optimal when `makespan_status` says so.

    Stages: (1) the interaction-free relaxation (a proven makespan bound at every size) and
    first plans built on its partition, timed collision-free; a plan that meets the bound is
    optimal and the call returns at once. (2) While the gap is open, for the whole budget: a
    local search over border-staged sequences and partition moves (every candidate timed by
    the lower level), then, up to `max_upper_fruit` fruit, the CP-SAT upper level with Benders
    cuts, which also raises the bound. (3) Only with `tie_break`, and for at most
    `distance_time_s` seconds after the makespan proof, the distance among plans of optimal
    makespan is settled (`distance_status`).
    """
    t0 = time.perf_counter()
    end = t0 + time_limit_s

    def left() -> float:
        return end - time.perf_counter()

    if inst.n == 0:
        plan = inst.to_plan([[] for _ in range(inst.m)], [[] for _ in range(inst.m)], {})
        report = PlannerReport(
            "optimal",
            "optimal",
            0.0,
            0.0,
            0,
            0,
            0.0,
            0.0,
            0.0,
            makespan_status="optimal",
            distance_status="optimal",
            proof_time_s=0.0,
            bound_valid=True,
            extra={"distance_proven": True},
        )
        return PlannerResult(plan, report)

    state = _Search(inst, threads, t0)
    # Stage 1: a quick plan (the limit of the block tables), the relaxation and its plans.
    quick = equal_count_plan(inst)
    limit = max(inst.arm_ticks(k, s) for k, s in enumerate(quick))
    oracle = BlockOracle(inst, limit)
    relax = relaxation(inst, oracle, deadline=t0 + 0.5 * time_limit_s)
    state.raise_bound(relax.bound_ticks)
    firsts: list[Sequences] = [relax.seqs] if relax.seqs else []
    firsts += _staged_plans(inst, oracle, relax.blocks) if relax.blocks else []
    sep = partition_dp(inst, separated=True)
    firsts += [s for s in (sep, quick) if s is not None]
    for seqs in firsts:
        if state.proven() or left() <= 0.02:
            break
        state.evaluate(seqs, min(left(), max(0.5, time_limit_s / 4)))
    # Stage 2: close the gap while it is open, with the whole budget.
    iterations = 0
    note = ""
    if not state.proven() and relax.blocks and left() > 0.05 and _meets_often(inst, oracle, relax.blocks):
        # up to max_upper_fruit the Benders loop, the only other proof, keeps most of the time
        deadline = time.perf_counter() + (0.4 if inst.n <= max_upper_fruit else 0.75) * left()
        _interaction_search(inst, oracle, relax.blocks, relax.seqs, state, deadline, threads)
    if not state.proven() and relax.blocks and left() > 0.05:
        share = left() if inst.n > max_upper_fruit else 0.5 * left()
        _local_search(inst, oracle, relax.blocks, state, time.perf_counter() + share)
    if not state.proven() and inst.n <= max_upper_fruit and left() > 0.05:
        iterations = _benders(inst, state, end, threads, tie_break=False)
        if not state.proven() and relax.blocks and left() > 0.1:
            _local_search(inst, oracle, relax.blocks, state, end)  # the upper level gave up early
    elif not state.proven() and inst.n > max_upper_fruit:
        note = f"more than {max_upper_fruit} fruit: relaxation bound and local search (no upper level)"
    makespan_proven = state.proven()
    distance_status = "feasible" if tie_break else "not_requested"
    if makespan_proven and tie_break and inst.n <= max_upper_fruit:
        d_end = min(end, time.perf_counter() + max(0.0, distance_time_s))
        if _benders(inst, state, d_end, threads, tie_break=True) < 0:
            distance_status = "optimal"
    elapsed = time.perf_counter() - t0
    best = state.best
    if best is None:
        plan = inst.to_plan([[] for _ in range(inst.m)], [[] for _ in range(inst.m)], {})
        simple = _simple_bound(inst) * inst.tick
        report = PlannerReport(
            "optimal",
            "infeasible",
            0.0,
            0.0,
            inst.n,
            0,
            simple,
            1.0,
            elapsed,
            iterations,
            "no collision-free plan found",
            makespan_status="infeasible",
            distance_status="infeasible",
            proof_time_s=None,
            bound_valid=True,
            extra={"distance_proven": False},
        )
        return PlannerResult(plan, report)
    key = best.key(inst)
    picked = inst.n - key[0]
    if picked < inst.n:
        parked = _parking_plan(inst, max(0.5, left()), threads)
        if parked is not None:
            return _parked_result(inst, parked, t0, iterations)
        note = (note + "; " if note else "") + f"no collision-free plan picks every fruit: {picked} of {inst.n} picked"
    mk_ticks = key[1]
    bound_ticks = min(state.bound_ticks, mk_ticks) if picked == inst.n else min(_simple_bound(inst), mk_ticks)
    if makespan_proven:
        bound_ticks = mk_ticks
    mk = mk_ticks * inst.tick
    bound_s = bound_ticks * inst.tick
    gap = (mk - bound_s) / mk if mk > 0 else 0.0
    status: PlanStatus = "optimal" if makespan_proven else "feasible"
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
        },
    )
    plan = inst.to_plan(best.seqs, best.timing.starts, {"reasoning": "optimal planner", "solver": report.to_json()})
    return PlannerResult(plan, report)


class _Search:
    """The incumbent, the proven bound, and when the makespan proof was obtained."""

    def __init__(self, inst: Instance, threads: int, t0: float) -> None:
        self.inst = inst
        self.threads = threads
        self.t0 = t0
        self.best: _Candidate | None = None
        self.bound_ticks = 0
        self.proof_time: float | None = None
        self.first_plan_time: float | None = None
        self.evaluated: set[tuple[tuple[int, ...], ...]] = set()

    def _check(self) -> None:
        if self.proof_time is None and self.proven():
            self.proof_time = time.perf_counter() - self.t0

    def proven(self) -> bool:
        b = self.best
        return b is not None and b.key(self.inst)[0] == 0 and b.timing.makespan_ticks <= self.bound_ticks

    def raise_bound(self, ticks: int) -> None:
        if ticks > self.bound_ticks:
            self.bound_ticks = ticks
            self._check()

    def evaluate(self, seqs: Sequences, time_left: float) -> _Candidate | None:
        sig = tuple(tuple(s) for s in seqs)
        if sig in self.evaluated:
            return None
        self.evaluated.add(sig)
        cand = _evaluate(self.inst, seqs, time_left, self.threads)
        if cand is not None and (self.best is None or cand.key(self.inst) < self.best.key(self.inst)):
            self.best = cand
            if self.first_plan_time is None:
                self.first_plan_time = time.perf_counter() - self.t0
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


def _local_search(
    inst: Instance, oracle: BlockOracle, blocks: list[tuple[int, int]], state: _Search, deadline: float
) -> None:
    """Per-arm border choices and one-fruit boundary moves, each candidate timed (first
    improvement), from the relaxation's partition; when it stalls, again from a random
    perturbation of the incumbent (seeded), until proven or the deadline."""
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
    while not state.proven() and time.perf_counter() < deadline:
        before = state.best.key(inst)
        best_blocks, best_border = _descend(inst, oracle, best_blocks, best_border, state, deadline, cache)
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
        cand = state.evaluate(seqs, min(2.0, deadline - time.perf_counter()))
        if cand is not None:
            _descend(inst, oracle, bl, bd, state, deadline, cache, cand.key(inst))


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
    return cache[key]


def _descend(
    inst: Instance,
    oracle: BlockOracle,
    blocks: list[tuple[int, int]],
    border: list[float | None],
    state: _Search,
    deadline: float,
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
    while improved and not state.proven() and time.perf_counter() < deadline:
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
                if state.proven() or time.perf_counter() >= deadline:
                    return cur_blocks, cur_border
                seqs = seqs_of(bl, bd)
                if max(inst.arm_ticks(q, s) for q, s in enumerate(seqs)) >= cur_key[1]:
                    continue  # cannot beat the incumbent even without waits
                cand = state.evaluate(seqs, min(2.0, deadline - time.perf_counter()))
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


def _benders(inst: Instance, state: _Search, end: float, threads: int, tie_break: bool) -> int:
    """The CP-SAT upper level with Benders cuts until the makespan proof (or, with `tie_break`,
    the distance proof among plans of the proven makespan) or `end`. Returns the number of
    upper-level solves, negated when the distance was proven."""

    def left() -> float:
        return end - time.perf_counter()

    upper = _UpperModel(inst, allow_unpicked=True)
    best = state.best
    if tie_break:
        assert best is not None
        upper.model.add(upper.makespan <= best.timing.makespan_ticks)
    elif state.bound_ticks > 0:
        # the relaxation bound holds for every plan that picks every fruit
        upper.model.add(upper.makespan >= state.bound_ticks).only_enforce_if([u.negated() for u in upper.unpicked])
    iterations = 0
    while left() > 0.05:
        if state.best is not None:
            upper.hint(state.best.seqs)
        st, found, bound = upper.solve(left(), threads)
        iterations += 1
        if st == "infeasible":
            # every remaining plan is cut: the incumbent is optimal (for the objective in force)
            if not tie_break and state.best is not None:
                state.raise_bound(state.best.timing.makespan_ticks)
            return -iterations if tie_break else iterations
        if found is None:
            break
        if not tie_break:
            state.raise_bound(_decode_ticks(upper, bound, state.best, inst))
            if state.proven():
                return iterations
        b = state.best
        if b is not None and bound >= upper.objective_of(b.key(inst)):
            if not tie_break:
                state.raise_bound(b.timing.makespan_ticks)
            return -iterations if tie_break else iterations
        cand = state.evaluate(found, left())
        if cand is None:
            cand = _evaluate(inst, found, left(), threads)
        if cand is not None and st == "optimal" and upper.objective_of(cand.key(inst)) <= bound:
            if not tie_break:
                state.raise_bound(cand.timing.makespan_ticks)
            return -iterations if tie_break else iterations
        if not tie_break and state.proven():
            return iterations
        upper.cut(found)
    return iterations


def _parking_plan(inst: Instance, time_limit_s: float, threads: int) -> tuple[Instance, Sequences, TimingResult] | None:
    """When idle arms at home leave no room (a narrow scene with many arms): one arm picks every
    fruit while each other arm first moves to a parking waypoint outside the fruit's X range
    (at the retracted plane), so that nobody stays in the way. Tried arm by arm."""
    from harvestbench.planners.partition import best_sequence

    gap = inst.robot.min_gap_m + 0.02
    lo, hi = float(inst.points[:, 0].min()), float(inst.points[:, 0].max())
    centre = (lo + hi) / 2.0
    for w in sorted(range(inst.m), key=lambda k: abs(inst.homes[k][0] - centre)):
        parks, owners = [], []
        for k in range(inst.m):
            if k == w:
                continue
            x = lo - (w - k) * gap if k < w else hi + (k - w) * gap
            parks.append((x, inst.workspace.y_retract, inst.homes[k][2]))
            owners.append(k)
        pts = [tuple(map(float, p)) for p in inst.points] + parks
        # SPEC 5: a waypoint's detach time is that of the nearest ground-truth fruit
        near = [int(np.argmin(np.linalg.norm(inst.points - np.asarray(p), axis=1))) for p in parks]
        detach = [float(d) for d in inst.detach] + [float(inst.detach[j]) for j in near]
        ext = Instance.build(pts, inst.robot, detach, inst.workspace, inst.tick)
        seqs: Sequences = [[] for _ in range(inst.m)]
        seqs[w] = best_sequence(ext, w, list(range(inst.n)))
        for i, k in enumerate(owners):
            seqs[k] = [inst.n + i]
        timing = solve_timing(ext, seqs, time_limit_s=time_limit_s / inst.m, threads=threads)
        if timing.status in ("optimal", "feasible"):
            return ext, seqs, timing
    return None


def _parked_result(
    inst: Instance, parked: tuple[Instance, Sequences, TimingResult], t0: float, iterations: int
) -> PlannerResult:
    ext, seqs, timing = parked
    dist = sum(ext.arm_distance(k, s) for k, s in enumerate(seqs))
    note = (
        "idle arms at home leave no collision-free plan: one arm picks every fruit while the others "
        "move to parking waypoints (not fruit) first; optimality not proven"
    )
    mk_ticks = timing.makespan_ticks
    bound = min(_simple_bound(inst), mk_ticks)
    report = PlannerReport(
        "optimal",
        "feasible",
        mk_ticks * ext.tick,
        dist,
        inst.n,
        inst.n,
        bound * inst.tick,
        (mk_ticks - bound) / mk_ticks if mk_ticks > 0 else 0.0,
        time.perf_counter() - t0,
        iterations,
        note + "; bound: slowest single fruit and work per arm",
        {"distance_proven": False, "parking_waypoints": inst.m - 1},
        makespan_status="feasible",
        distance_status="feasible",
        bound_valid=True,
    )
    plan = ext.to_plan(seqs, timing.starts, {"reasoning": "optimal planner (parking)", "solver": report.to_json()})
    return PlannerResult(plan, report)


def _decode_ticks(upper: _UpperModel, bound: int, best: _Candidate | None, inst: Instance) -> int:
    """The makespan part of an upper-level objective bound (for plans picking every fruit)."""
    if best is not None and best.key(inst)[0] > 0:
        return 0
    return max(0, bound // upper.w_time)


def _um(x: float) -> int:
    """Metres to integer micrometres."""
    return round(x * 1e6)


def _simple_bound(inst: Instance) -> int:
    """A makespan lower bound: the slowest single fruit from its best arm, and the work per arm."""
    single = int(max(inst.home_ticks[:, f].min() for f in range(inst.n)))
    work = int(sum(inst.fruit_ticks[:, f].min() if inst.n > 1 else inst.home_ticks[:, f].min() for f in range(inst.n)))
    return max(single, work // inst.m)
