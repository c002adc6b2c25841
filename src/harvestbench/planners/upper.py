"""The optimal planner's upper level: CP-SAT assignment with the rail order and one circuit per
arm on the interaction-free objective, coupled to the lower level by logic-based Benders cuts."""

from __future__ import annotations

import itertools
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

from harvestbench.planners.budget import Budget
from harvestbench.planners.instance import Instance, Sequences, circuit_sequences
from harvestbench.planners.partition import x_order
from harvestbench.planners.timing import TimingResult, schedule_timing, solve_timing

if TYPE_CHECKING:
    from harvestbench.planners.search import _Search

MM = 1000.0  # distance in millimetres inside the solver


@dataclass
class _Candidate:
    seqs: Sequences
    timing: TimingResult

    def key(self, inst: Instance) -> tuple[int, int, float]:
        picked = sum(len(s) for s in self.seqs)
        dist = sum(inst.arm_distance(k, s) for k, s in enumerate(self.seqs))
        return (inst.n - picked, self.timing.makespan_ticks, round(dist * MM))


EVAL_FLOOR = 0.05  # least work (units) a timing gets


def _evaluate(inst: Instance, seqs: Sequences, budget: Budget, hint: Sequences | None = None) -> _Candidate | None:
    """Time `seqs` within `budget` (at least EVAL_FLOOR units: a timing is never given nothing)."""
    t = solve_timing(inst, seqs, budget.at_least(EVAL_FLOOR), hint=hint, fit=True)
    own = schedule_timing(inst, seqs, hint) if hint is not None else None
    if own is not None and (t.status not in ("optimal", "feasible") or own.makespan_ticks < t.makespan_ticks):
        t = own  # the hinted schedule itself: feasible for the model, and CP-SAT returned worse in its time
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


def _benders(inst: Instance, state: _Search, budget: Budget, tie_break: bool) -> int:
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
