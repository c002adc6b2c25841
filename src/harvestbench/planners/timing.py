"""Lower level: collision-free timing of fixed per-arm sequences (CP-SAT on integer ticks).

Each arm's carriage is described by occupancy segments: it stays at a point (home, or a
fruit's X while extending, detaching, retracting and waiting), or travels between two X
positions. A travel is cut into pieces at its acceleration, cruise and deceleration phase
boundaries and at most every `piece_s` seconds, each piece occupying the X range it sweeps
during its (tick-rounded, outward) time window. Two adjacent carriages' segments whose X
ranges come closer than Delta must not overlap in time: a disjunction per such pair. The
model is therefore collision-free by construction (conservative only while both carriages of
a pair travel at once, by at most the distance covered in one piece), and every schedule it
returns is confirmed by the exact timed check of `harvestbench.verify`.
"""

from __future__ import annotations

import itertools
import math
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Literal

from harvestbench.planners.budget import COST, Budget, as_budget
from harvestbench.planners.instance import Instance, Sequences, ceil_ticks
from harvestbench.robot import AxisLimits

TimingStatus = Literal["optimal", "feasible", "infeasible", "unknown"]
PIECE_S = 0.05


FIRST_PLAN_S = 1.0  # least work (units) a plan's first timing gets, past the planner's budget if need be


@dataclass(frozen=True)
class _Seg:
    lo: float
    hi: float
    start: tuple[int | None, int]  # (index of a start variable or None for t = 0, offset in ticks)
    end: tuple[int | None, int] | None  # None: for ever


@dataclass(frozen=True)
class TimingResult:
    status: TimingStatus
    starts: list[list[int]]  # per arm, tick start of each lateral move
    makespan_ticks: int
    bound_ticks: int


def _travelled(axis: AxisLimits, d: float, t: float) -> float:
    v, a = axis.speed, axis.accel
    total = axis.move_time(d)
    t = min(max(t, 0.0), total)
    if d <= v * v / a:
        return a * t * t / 2.0 if t <= total / 2.0 else d - a * (total - t) ** 2 / 2.0
    ta = v / a
    if t <= ta:
        return a * t * t / 2.0
    if t <= total - ta:
        return v * ta / 2.0 + v * (t - ta)
    return d - a * (total - t) ** 2 / 2.0


def travel_pieces(
    axis: AxisLimits, x0: float, x1: float, piece_s: float = PIECE_S
) -> list[tuple[float, float, float, float]]:
    """(t0, t1, x_lo, x_hi) pieces of the X move from x0 to x1 starting at t = 0."""
    d = abs(x1 - x0)
    if d == 0.0:
        return []
    total = axis.move_time(d)
    v, a = axis.speed, axis.accel
    marks = [0.0, total / 2.0, total] if d <= v * v / a else [0.0, v / a, total - v / a, total]
    times: list[float] = []
    for t0, t1 in itertools.pairwise(marks):
        k = max(1, math.ceil((t1 - t0) / piece_s - 1e-9))
        times.extend(t0 + (t1 - t0) * i / k for i in range(k))
    times.append(total)
    sgn = 1.0 if x1 > x0 else -1.0
    out = []
    for t0, t1 in itertools.pairwise(times):
        p0 = x0 + sgn * _travelled(axis, d, t0)
        p1 = x0 + sgn * _travelled(axis, d, t1)
        out.append((t0, t1, min(p0, p1), max(p0, p1)))
    return out


def step_segments(
    inst: Instance, arm: int, prev: int, f: int, piece_s: float = PIECE_S
) -> list[tuple[int, int | None, float, float]]:
    """The occupancy of arm `arm`'s step from `prev` (-1: home) to `f`: (start, end or None = until
    the next step starts, X low, X high), ticks from the step's start. The X move's pieces, each
    over its outward-rounded window, then the stay at f's X from the X axis's arrival."""
    x0, _ = inst.xz(prev, arm)
    x1, _ = inst.xz(f, arm)
    out: list[tuple[int, int | None, float, float]] = [
        (math.floor(t0 / inst.tick + 1e-9), ceil_ticks(t1, inst.tick), lo, hi)
        for t0, t1, lo, hi in travel_pieces(inst.robot.x_axis, x0, x1, piece_s)
    ]
    out.append((ceil_ticks(inst.robot.x_axis.move_time(x1 - x0), inst.tick), None, x1, x1))
    return out


def _segments(inst: Instance, seqs: Sequences, piece_s: float) -> tuple[list[list[_Seg]], list[list[int]]]:
    """Occupancy segments per arm, and each step's duration in ticks; variable ids are global."""
    segs: list[list[_Seg]] = []
    durations: list[list[int]] = []
    var = 0
    for k, seq in enumerate(seqs):
        hx = inst.homes[k][0]
        arm: list[_Seg] = []
        durs: list[int] = []
        if not seq:
            arm.append(_Seg(hx, hx, (None, 0), None))
        else:
            arm.append(_Seg(hx, hx, (None, 0), (var, 0)))
            prev = -1
            for j, f in enumerate(seq):
                s = var + j
                nxt = (s + 1, 0) if j + 1 < len(seq) else None
                for o0, o1, lo, hi in step_segments(inst, k, prev, f, piece_s):
                    arm.append(_Seg(lo, hi, (s, o0), nxt if o1 is None else (s, o1)))
                durs.append(inst.step_ticks(prev, f, k))
                prev = f
            var += len(seq)
        segs.append(arm)
        durations.append(durs)
    return segs, durations


def _pair_checks(segs: list[list[_Seg]]) -> int:
    """Segment pairs `conflicting_pairs` looks at (the work counted for it)."""
    return sum(len(a) * len(b) for a, b in itertools.pairwise(segs))


def conflicting_pairs(inst: Instance, segs: list[list[_Seg]]) -> list[tuple[_Seg, _Seg]]:
    gap = inst.robot.min_gap_m
    out = []
    for k in range(len(segs) - 1):
        right = segs[k + 1]
        for a in segs[k]:
            for b in right:
                if a.hi + gap > b.lo + 1e-9:
                    out.append((a, b))
    return out


def _fitting_pairs(
    inst: Instance, segs: list[list[_Seg]], n_vars: int, budget: Budget, fit: bool
) -> list[tuple[_Seg, _Seg]] | None:
    """The conflicting pairs, the scan charged before it is done; None (with `fit`) when the scan
    or the model (about three constraints a pair) would overrun the window."""
    checks = _pair_checks(segs)
    if fit and n_vars and checks * COST["pair"] > budget.left():
        return None
    budget.count("pair", checks)
    pairs = conflicting_pairs(inst, segs)
    if fit and n_vars and (n_vars + 3 * len(pairs)) * COST["constraint"] > budget.left():
        return None
    return pairs


def solve_timing(
    inst: Instance,
    seqs: Sequences,
    budget: Budget | float = 5.0,
    *,
    piece_s: float = PIECE_S,
    hint: Sequence[Sequence[int]] | None = None,
    fit: bool = False,
) -> TimingResult:
    """Start ticks that make the fixed sequences collision-free with the least makespan, within
    `budget` (a `Budget`, or units); `fit`: `unknown` untried when it would overrun the window."""
    from ortools.sat.python import cp_model

    budget = as_budget(budget)
    segs, durations = _segments(inst, seqs, piece_s)
    n_vars = sum(len(d) for d in durations)
    # charged before it is done, and not done when it would overrun the window (large plans:
    # the pair scan and the model grow with the square of the steps)
    pairs = _fitting_pairs(inst, segs, n_vars, budget, fit)
    if pairs is None:
        return TimingResult("unknown", [], 0, 0)
    total = sum(sum(d) for d in durations)
    if n_vars == 0:
        ok = not pairs
        return TimingResult("optimal" if ok else "infeasible", [[] for _ in seqs], 0, 0)
    horizon = 4 * total + 1000
    model = cp_model.CpModel()
    starts = [model.new_int_var(0, horizon, f"s{i}") for i in range(n_vars)]

    def expr(ref: tuple[int | None, int]) -> cp_model.LinearExprT:
        idx, off = ref
        return off if idx is None else starts[idx] + off

    makespan = model.new_int_var(0, horizon + max(max(d) for d in durations if d), "makespan")
    var = 0
    lower_bound = 0
    for durs in durations:
        for j, d in enumerate(durs):
            if j + 1 < len(durs):
                model.add(starts[var + j + 1] >= starts[var + j] + d)
        if durs:
            model.add(makespan >= starts[var + len(durs) - 1] + durs[-1])
            lower_bound = max(lower_bound, sum(durs))
        var += len(durs)
    for a, b in pairs:
        if a.end is None and b.end is None:
            return TimingResult("infeasible", [], 0, lower_bound)
        if a.end is None:
            assert b.end is not None
            model.add(expr(b.end) <= expr(a.start))
        elif b.end is None:
            model.add(expr(a.end) <= expr(b.start))
        else:
            first = model.new_bool_var("")
            model.add(expr(a.end) <= expr(b.start)).only_enforce_if(first)
            model.add(expr(b.end) <= expr(a.start)).only_enforce_if(first.negated())
    model.minimize(makespan)
    if hint is not None:
        flat = [s for arm in hint for s in arm]
        if len(flat) == n_vars:
            for v, h in zip(starts, flat, strict=True):
                model.add_hint(v, h)
    budget.charge_model(model)
    solver = cp_model.CpSolver()
    status = budget.solve(solver, model)
    if status not in (cp_model.OPTIMAL, cp_model.FEASIBLE):
        st: TimingStatus = "infeasible" if status == cp_model.INFEASIBLE else "unknown"
        return TimingResult(st, [], 0, lower_bound)
    values = [int(solver.value(s)) for s in starts]
    out: list[list[int]] = []
    var = 0
    for durs in durations:
        out.append(values[var : var + len(durs)])
        var += len(durs)
    return TimingResult(
        "optimal" if status == cp_model.OPTIMAL else "feasible",
        out,
        int(solver.value(makespan)),
        int(solver.best_objective_bound),
    )


def schedule_timing(inst: Instance, seqs: Sequences, starts: Sequence[Sequence[int]]) -> TimingResult | None:
    """The given start ticks as a timing of `seqs` when they meet every constraint of the model of
    `solve_timing` (each step after the previous one's end; no pair of adjacent arms' segments
    closer than Delta overlapping in time), else None. A schedule built elsewhere on the same
    occupancy (the chained plans) is so kept even where CP-SAT, hinted with it, returns worse in
    its time."""
    segs, durations = _segments(inst, seqs, PIECE_S)
    if [len(s) for s in starts] != [len(d) for d in durations]:
        return None
    for st, durs in zip(starts, durations, strict=True):
        if (st and st[0] < 0) or any(st[j + 1] < st[j] + durs[j] for j in range(len(durs) - 1)):
            return None
    flat = [s for arm in starts for s in arm]

    def at(ref: tuple[int | None, int] | None) -> float:
        if ref is None:
            return math.inf
        idx, off = ref
        return float(off if idx is None else flat[idx] + off)

    for a, b in conflicting_pairs(inst, segs):
        if at(a.start) < at(b.end) and at(b.start) < at(a.end):
            return None
    ends = [st[-1] + durs[-1] for st, durs in zip(starts, durations, strict=True) if durs]
    bound = max((sum(d) for d in durations if d), default=0)
    return TimingResult("feasible", [list(s) for s in starts], max(ends, default=0), bound)
