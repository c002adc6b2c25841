"""The optimal planner: exact bi-level assignment, sequencing and collision-free timing.

Upper level (CP-SAT): which arm picks which fruit (respecting the rail order: every fruit of
arm k lies left of, or level with, every fruit of arm k+1), and each arm's visiting order
(one circuit per arm with optional nodes; the arm's home is the depot, the return arc is
free), minimising, lexicographically, fruit left unpicked, the interaction-free makespan and
the trajectory distance. That value is a lower bound on every collision-free plan.

Lower level (`timing.solve_timing`): the least-makespan collision-free timing of the chosen
sequences, with waits.

The two are coupled by logic-based Benders cuts: each evaluated set of sequences is excluded
from the upper level; the loop stops when the upper level's bound reaches the best
collision-free plan found (proven optimal), or at the time limit (best plan, marked
feasible, with its gap). A dynamic programme over contiguous X-partitions gives the first
plan.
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
from harvestbench.planners.relaxation import block_tables, relaxation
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
    distance_share: float = 0.25,
) -> PlannerResult:
    """Collision-free plan minimising makespan, then distance; proven optimal when it says so.

    Stages: (1) the exact interaction-free relaxation (a proven makespan bound) and the
    partition programme give first plans, timed collision-free; if one meets the bound, its
    makespan is optimal. (2) Otherwise, and to settle the distance among plans of optimal
    makespan, the CP-SAT upper level with Benders cuts runs until proof or the time limit.
    """
    t0 = time.perf_counter()

    def left() -> float:
        return time_limit_s - (time.perf_counter() - t0)

    if inst.n == 0:
        plan = inst.to_plan([[] for _ in range(inst.m)], [[] for _ in range(inst.m)], {})
        report = PlannerReport("optimal", "optimal", 0.0, 0.0, 0, 0, 0.0, 0.0, 0.0, extra={"distance_proven": True})
        return PlannerResult(plan, report)

    # Stage 1: a quick bound, exact block tables, the relaxation and the partition plans.
    quick = equal_count_plan(inst)
    limit = max(inst.arm_ticks(k, s) for k, s in enumerate(quick))
    tables, ends, exact = block_tables(inst, limit)
    relax = relaxation(inst, ends, exact, limit)
    bound_ticks = relax.bound_ticks if relax.exact else 0
    best: _Candidate | None = None
    firsts: list[Sequences | None] = [relax.seqs] if relax.seqs else []
    firsts += [partition_dp(inst, separated=True, tables=tables), quick]
    for seqs in firsts:
        if seqs is None:
            continue
        if best is not None and best.timing.makespan_ticks <= bound_ticks:
            break
        cand = _evaluate(inst, seqs, min(left(), time_limit_s / 4), threads)
        if cand is not None and (best is None or cand.key(inst) < best.key(inst)):
            best = cand
    iterations = 0
    note = ""
    makespan_proven = best is not None and best.key(inst)[0] == 0 and best.timing.makespan_ticks <= bound_ticks
    distance_proven = False
    stage1_s = time.perf_counter() - t0
    if makespan_proven:
        # Settle the distance among plans of optimal makespan, with part of the remaining time.
        deadline = time.perf_counter() + distance_share * max(0.0, left())

        def left() -> float:
            return min(time_limit_s - (time.perf_counter() - t0), deadline - time.perf_counter())

    if inst.n <= max_upper_fruit and left() > 0.05:
        upper = _UpperModel(inst, allow_unpicked=True)
        if makespan_proven and best is not None:
            # only plans of the optimal makespan remain of interest: settle the distance
            upper.model.add(upper.makespan <= best.timing.makespan_ticks)
        while left() > 0.05:
            if best is not None:
                upper.hint(best.seqs)
            st, found, bound = upper.solve(left(), threads)
            iterations += 1
            if st == "infeasible":
                distance_proven = makespan_proven or best is not None
                makespan_proven = best is not None
                break
            if found is None:
                break
            seqs = found
            if not makespan_proven:
                bound_ticks = max(bound_ticks, _decode_ticks(upper, bound, best, inst))
            if best is not None and bound >= upper.objective_of(best.key(inst)):
                makespan_proven = distance_proven = True
                break
            cand = _evaluate(inst, seqs, left(), threads)
            if cand is not None and (best is None or cand.key(inst) < best.key(inst)):
                best = cand
            if cand is not None and st == "optimal" and upper.objective_of(cand.key(inst)) <= bound:
                makespan_proven = distance_proven = True
                break
            upper.cut(seqs)
    elif inst.n > max_upper_fruit:
        note = f"more than {max_upper_fruit} fruit: relaxation bound and partition plans only"
    elapsed = time.perf_counter() - t0
    if best is None:
        plan = inst.to_plan([[] for _ in range(inst.m)], [[] for _ in range(inst.m)], {})
        report = PlannerReport(
            "optimal",
            "infeasible",
            0.0,
            0.0,
            inst.n,
            0,
            0.0,
            1.0,
            elapsed,
            iterations,
            "no collision-free plan found",
            {"distance_proven": False},
        )
        return PlannerResult(plan, report)
    key = best.key(inst)
    picked = inst.n - key[0]
    if picked < inst.n:
        parked = _parking_plan(inst, max(0.5, left()), threads)
        if parked is not None:
            return _parked_result(inst, parked, t0, iterations)
    mk_ticks = key[1]
    if picked < inst.n:
        note = (note + "; " if note else "") + f"no collision-free plan picks every fruit: {picked} of {inst.n} picked"
        if not makespan_proven:
            bound_ticks = 0  # the relaxation bounds plans that pick every fruit
    if makespan_proven:
        bound_ticks = mk_ticks
    bound_ticks = min(bound_ticks, mk_ticks)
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
        {"distance_proven": distance_proven, "tick_s": inst.tick, "time_to_bound_proof_s": stage1_s},
    )
    plan = inst.to_plan(best.seqs, best.timing.starts, {"reasoning": "optimal planner", "solver": report.to_json()})
    return PlannerResult(plan, report)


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
    report = PlannerReport(
        "optimal",
        "feasible",
        timing.makespan_ticks * ext.tick,
        dist,
        inst.n,
        inst.n,
        0.0,
        1.0,
        time.perf_counter() - t0,
        iterations,
        note,
        {"distance_proven": False, "parking_waypoints": inst.m - 1},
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
