"""The optimal planner's search.

The upper level: CP-SAT assignment with the rail order and one circuit per arm on the
interaction-free objective, coupled to the lower level (the timing) by logic-based Benders cuts.
While the gap is open: the incumbent and the bound (`Search`), border-staged orders and the local
search over per-arm border choices and boundary moves."""

from __future__ import annotations

import itertools
import time
from dataclasses import dataclass
from typing import Any

from harvestbench.planners.budget import Budget
from harvestbench.planners.instance import Instance, Sequences, circuit_sequences
from harvestbench.planners.partition import x_order
from harvestbench.planners.relaxation import BlockOracle
from harvestbench.planners.staged import staged_sequence
from harvestbench.planners.timing import TimingResult, schedule_timing, solve_timing

MM = 1000.0  # distance in millimetres inside the solver


@dataclass
class Candidate:
    seqs: Sequences
    timing: TimingResult

    def key(self, inst: Instance) -> tuple[int, int, float]:
        picked = sum(len(s) for s in self.seqs)
        dist = sum(inst.arm_distance(k, s) for k, s in enumerate(self.seqs))
        return (inst.n - picked, self.timing.makespan_ticks, round(dist * MM))


EVAL_FLOOR = 0.05  # least work (units) a timing gets


def _evaluate(inst: Instance, seqs: Sequences, budget: Budget, hint: Sequences | None = None) -> Candidate | None:
    """Time `seqs` within `budget` (at least EVAL_FLOOR units: a timing is never given nothing)."""
    t = solve_timing(inst, seqs, budget.at_least(EVAL_FLOOR), hint=hint, fit=True)
    own = schedule_timing(inst, seqs, hint) if hint is not None else None
    if own is not None and (t.status not in ("optimal", "feasible") or own.makespan_ticks < t.makespan_ticks):
        t = own  # the hinted schedule itself: feasible for the model, and CP-SAT returned worse in its time
    if t.status in ("optimal", "feasible"):
        return Candidate([list(s) for s in seqs], t)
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
        dist_terms: list[Any] = []
        for k in range(m):
            self._arm_circuit(k, dist_terms)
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

    def _arm_circuit(self, k: int, dist_terms: list[Any]) -> None:
        """Arm k's circuit (its home the depot, a free return), its time and distance terms, and
        where it rests for ever: its last fruit, or its home when it has none."""
        inst, model, n = self.inst, self.model, self.inst.n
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

    def solve(self, budget: Budget) -> tuple[str, Sequences | None, int]:
        cp = self.cp
        solver = cp.CpSolver()
        status = budget.solve(solver, self.model)
        if status == cp.INFEASIBLE:
            return "infeasible", None, 0
        bound = int(solver.best_objective_bound) if status in (cp.OPTIMAL, cp.FEASIBLE) else 0
        if status not in (cp.OPTIMAL, cp.FEASIBLE):
            return "unknown", None, bound
        seqs = circuit_sequences(self.arcs, solver.boolean_value)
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


def benders(inst: Instance, state: Search, budget: Budget, tie_break: bool) -> int:
    """The CP-SAT upper level with Benders cuts until the makespan proof (or, with `tie_break`,
    the distance proof among plans of the proven makespan) or the end of `budget`. Returns the
    number of upper-level solves, negated when the distance was proven."""
    upper = _UpperModel(inst, allow_unpicked=True)
    budget.charge_model(upper.model)
    best = state.best
    if tie_break:
        assert best is not None
        upper.model.add(upper.makespan <= best.timing.makespan_ticks)
    elif state.bound_ticks > 0:
        # the relaxation bound holds for every plan that picks every fruit
        upper.model.add(upper.makespan >= state.bound_ticks).only_enforce_if([u.negated() for u in upper.unpicked])
    iterations = 0
    while not budget.done(EVAL_FLOOR):
        if state.best is not None:
            upper.hint(state.best.seqs)
        st, found, bound = upper.solve(budget)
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
        cand = state.evaluate(found, budget)
        if cand is None:
            cand = _evaluate(inst, found, budget)
        if cand is not None and st == "optimal" and upper.objective_of(cand.key(inst)) <= bound:
            if not tie_break:
                state.raise_bound(cand.timing.makespan_ticks)
            return -iterations if tie_break else iterations
        if not tie_break and state.proven():
            return iterations
        upper.cut(found)
    return iterations


def _decode_ticks(upper: _UpperModel, bound: int, best: Candidate | None, inst: Instance) -> int:
    """The makespan part of an upper-level objective bound (for plans picking every fruit)."""
    if best is not None and best.key(inst)[0] > 0:
        return 0
    return max(0, bound // upper.w_time)


def _um(x: float) -> int:
    """Metres to integer micrometres."""
    return round(x * 1e6)


def simple_bound(inst: Instance) -> int:
    """A makespan lower bound: the slowest single fruit from its best arm, and the work per arm."""
    single = int(max(inst.home_ticks[:, f].min() for f in range(inst.n)))
    work = int(sum(inst.fruit_ticks[:, f].min() if inst.n > 1 else inst.home_ticks[:, f].min() for f in range(inst.n)))
    return max(single, work // inst.m)


class Search:
    """The incumbent, the proven bound, the call's budget, and when (wall seconds, which vary
    from run to run, and work units, which do not) the first plan and the proof were obtained."""

    def __init__(self, inst: Instance, budget: Budget) -> None:
        self.inst = inst
        self.budget = budget
        self.t0 = time.perf_counter()
        self.best: Candidate | None = None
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

    def evaluate(self, seqs: Sequences, budget: Budget, hint: Sequences | None = None) -> Candidate | None:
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


def staged_plans(inst: Instance, oracle: BlockOracle, blocks: list[tuple[int, int]]) -> list[Sequences]:
    return [[_staged_arm(inst, k, oracle.order[i:j], b) for k, (i, j) in enumerate(blocks)] for b in BORDER_M]


EVAL_CAP = 2.0  # most work (units) one candidate's timing gets in a search


def local_search(
    inst: Instance, oracle: BlockOracle, blocks: list[tuple[int, int]], state: Search, budget: Budget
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
    state: Search,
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
    state: Search,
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
