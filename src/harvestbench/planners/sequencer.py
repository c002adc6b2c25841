"""Interaction-aware sequencing of a fixed partition: candidate orders for the lower level.

The staged orders and the local search choose each arm's order without looking at its
neighbours. Here one CP-SAT model chooses all arms' orders at once for a fixed contiguous
partition, with a picture of the interactions: every fruit has an end time (end of its
retraction). A carriage stays at a fruit's X from the moment its X axis arrives there until it
leaves for the next fruit (waits included), at its last fruit's X for ever, and at its home
until it first leaves (`stays`; without it, a fruit's pick alone occupies its X). Two stays of
different arms whose X are closer than the arms' least separation (Delta per arm between them)
do not overlap, and the second starts at least the time to make room after the first ends:
the least time to cover the missing distance from rest, or with `room_rest` (a margin in
ticks) a full stop-to-stop move over it less the margin. With stays both are valid for every
plan at margin 0: a stay ends and begins at rest (moves are stop-to-stop), so t after the
first carriage leaves it is at most D(t) from its stay, and the second at most D(T - t) from
its own, D being the distance covered from rest; at t = T/2 the two together cover at most
what a stop-to-stop move covers in T. Without stays (picks alone occupy their X) the margin
makes the model stricter than the lower level: a search aid.
With `prune`, steps that no order of the block takes within the horizon are ruled out
(`arc_floors`; worth its cost where the horizon is tight).

Travel between stays is otherwise left out, so with `stays` (and `room_rest` None or 0) the
model is a relaxation of every collision-free plan on that partition within the horizon (tests
check it against enumeration). CP-SAT rarely proves its optimum at 40 fruit, but often proves
it has no solution under a cap near the interaction-free bound: the planner's climb
(`interaction._climb_bound`) raises the bound that way. Its solutions are candidates only,
each timed collision-free by the lower level (`timing.solve_timing`) like every other plan.
It finds plans the neighbour-blind orders miss where arms meet on every border (the `dense`
benchmark family).
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from harvestbench.planners.budget import Budget
from harvestbench.planners.instance import Instance, Sequences, ceil_ticks, circuit_sequences
from harvestbench.planners.staged import hk_tables
from harvestbench.robot import AxisLimits


def reach_s(axis: AxisLimits, d: float) -> float:
    """Least time to cover `d` metres from rest (full acceleration, then full speed)."""
    v, a = axis.speed, axis.accel
    return math.sqrt(2.0 * d / a) if d <= v * v / (2.0 * a) else d / v + v / (2.0 * a)


def arc_floors(inst: Instance, arm: int, nodes: list[int]) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Least wait-free time, in ticks, of a whole order of `nodes` from the arm's home that uses a
    given step: (first fruit b, from the home) per b, (a then b) per pair, (a last) per a."""
    t = len(nodes)
    idx = np.asarray(nodes)
    home = inst.home_ticks[arm, idx].astype(np.int64)
    step = inst.fruit_ticks[np.ix_(idx, idx)].astype(np.int64)
    fwd, _ = hk_tables(home, step)  # fwd[M, a]: home, then M, ending at a
    rest, _ = hk_tables(np.zeros(t, np.int64), step.T.copy())  # rest[M, b]: from b over M
    full = (1 << t) - 1
    masks = np.arange(1 << t)
    first = rest[full, np.arange(t)] + home
    last = fwd[full, np.arange(t)]
    pair = np.full((t, t), np.iinfo(np.int64).max // 4, np.int64)
    for a in range(t):
        for b in range(t):
            if a != b:
                sel = masks[((masks >> a) & 1 == 1) & ((masks >> b) & 1 == 0)]
                pair[a, b] = int(np.min(fwd[sel, a] + rest[full ^ sel, b])) + int(step[a, b])
    return first, pair, last


PRUNE_MAX = 14  # longest block whose steps are pruned by their least whole-order time


class InteractionOrders:
    """The model for one fixed partition (blocks: per arm, fruit indices); `solve` returns new
    orders, best relaxed value first, and `exclude` rules an order set out of later solves."""

    def __init__(
        self,
        inst: Instance,
        blocks: list[list[int]],
        upper_ticks: int,
        floor_ticks: int = 0,
        stays: bool = True,
        room_rest: int | None = None,
        prune: bool = False,
    ) -> None:
        from ortools.sat.python import cp_model

        self.cp = cp_model
        self.inst = inst
        self.floor = floor_ticks
        self.model = cp_model.CpModel()
        self.horizon = max(1, upper_ticks)
        self.end = {f: self.model.new_int_var(0, self.horizon, f"e{f}") for blk in blocks for f in blk}
        self.makespan = self.model.new_int_var(min(floor_ticks, self.horizon), self.horizon, "makespan")
        self.arcs: list[list[tuple[int, int, Any]]] = []
        self.back: dict[tuple[int, int], Any] = {}
        self.firsts: list[tuple[int, int, Any]] = []
        self._circuits(blocks, stays, prune)
        self._separations(blocks, room_rest)
        self.model.minimize(self.makespan)

    def _circuits(self, blocks: list[list[int]], stays: bool, prune: bool) -> None:
        """One circuit per arm over its block, end times along the chosen steps; with `stays`, each
        fruit's X arrival and departure, and the home's departure."""
        inst, model, end, horizon = self.inst, self.model, self.end, self.horizon
        # with `stays`, a carriage occupies a fruit's X from the moment its X axis arrives there
        # (the Z axis may still be moving) until it leaves for the next fruit (waits included),
        # its last fruit's X for ever, and its home's X until it first leaves
        self.leave = {f: model.new_int_var(0, horizon, f"d{f}") for f in end} if stays else end
        self.arrive = {f: model.new_int_var(0, horizon, f"a{f}") for f in end} if stays else None
        self.home_leave = {k: model.new_int_var(0, horizon, f"h{k}") for k, b in enumerate(blocks) if b and stays}
        leave, arrive, home_leave = self.leave, self.arrive, self.home_leave

        def x_ticks(x0: float, x1: float) -> int:  # the X move, rounded up as the lower level does
            return ceil_ticks(inst.robot.x_axis.move_time(x1 - x0), inst.tick)

        for k, blk in enumerate(blocks):
            arcs: list[tuple[int, int, Any]] = []
            circuit: list[tuple[int, int, Any]] = []
            for f in blk:
                lit = model.new_bool_var("")
                circuit.append((0, f + 1, lit))
                arcs.append((-1, f, lit))
                model.add(end[f] >= int(inst.home_ticks[k, f])).only_enforce_if(lit)
                back = model.new_bool_var("")
                circuit.append((f + 1, 0, back))
                self.back[(k, f)] = back
                if arrive is not None:
                    model.add(home_leave[k] == end[f] - int(inst.home_ticks[k, f])).only_enforce_if(lit)
                    hx = inst.homes[k][0]
                    model.add(arrive[f] == home_leave[k] + x_ticks(hx, float(inst.points[f, 0]))).only_enforce_if(lit)
                    model.add(leave[f] == horizon).only_enforce_if(back)
                for g in blk:
                    if g != f:
                        lit = model.new_bool_var("")
                        circuit.append((f + 1, g + 1, lit))
                        arcs.append((f, g, lit))
                        model.add(end[g] >= end[f] + int(inst.fruit_ticks[f, g])).only_enforce_if(lit)
                        if arrive is not None:
                            model.add(leave[f] == end[g] - int(inst.fruit_ticks[f, g])).only_enforce_if(lit)
                            dx_ticks = x_ticks(float(inst.points[f, 0]), float(inst.points[g, 0]))
                            model.add(arrive[g] == leave[f] + dx_ticks).only_enforce_if(lit)
                model.add(self.makespan >= end[f])
            if circuit:
                model.add_circuit(circuit)
            self.arcs.append(arcs)
            if prune and 0 < len(blk) <= PRUNE_MAX:
                self._prune(k, blk, arcs, horizon)

    def _separations(self, blocks: list[list[int]], room_rest: int | None) -> None:
        """Stays of two arms closer than their least separation do not overlap, the second
        starting at least the time to make room after the first ends."""
        inst, model, end, leave, home_leave = self.inst, self.model, self.end, self.leave, self.home_leave
        pick = {f: max(0, math.floor(inst.pick_s(f) / inst.tick - 1e-9)) for f in end}
        # the start of a fruit's stay: the X arrival, or (without `stays`) the pick's start
        at = self.arrive if self.arrive is not None else {f: end[f] - pick[f] for f in end}
        gap = inst.robot.min_gap_m
        x_axis = inst.robot.x_axis

        def room(missing: float) -> int:
            # the carriage that left moves `missing` before the other arrives: at least the time
            # to cover it from rest at full acceleration, in whole ticks; with `room_rest` (a
            # margin in ticks) a stop-to-stop move over it, less the margin (valid at margin 0
            # with stays: both carriages are at rest where stays end and begin)
            if room_rest is not None:
                return max(0, math.floor(x_axis.move_time(missing) / inst.tick - 1e-9) - room_rest)
            return max(0, math.floor(reach_s(x_axis, missing) / inst.tick - 1e-9))

        for k in range(len(blocks)):
            for q in range(k + 1, len(blocks)):
                need = (q - k) * gap
                for f in blocks[k]:
                    for g in blocks[q]:
                        dx = float(inst.points[g, 0] - inst.points[f, 0])
                        if dx >= need - 1e-9:
                            continue
                        first = model.new_bool_var("")
                        self.firsts.append((f, g, first))
                        model.add(at[g] >= leave[f] + room(need - dx)).only_enforce_if(first)
                        model.add(at[f] >= leave[g] + room(need - dx)).only_enforce_if(first.negated())
                if k in home_leave and q in home_leave:
                    # a fruit too close to a neighbour's home is picked after that arm left it
                    hk, hq = inst.homes[k][0], inst.homes[q][0]
                    for g in blocks[q]:
                        if float(inst.points[g, 0]) - hk < need - 1e-9:
                            model.add(at[g] >= home_leave[k] + room(need - float(inst.points[g, 0]) + hk))
                    for f in blocks[k]:
                        if hq - float(inst.points[f, 0]) < need - 1e-9:
                            model.add(at[f] >= home_leave[q] + room(need - hq + float(inst.points[f, 0])))

    def _prune(self, k: int, blk: list[int], arcs: list[tuple[int, int, Any]], horizon: int) -> None:
        """Rule out the steps that no order of the block within the horizon takes (every wait
        only adds time), so the model holds every plan it held before."""
        first, pair, last = arc_floors(self.inst, k, blk)
        pos = {f: i for i, f in enumerate(blk)}
        for a, b, lit in arcs:
            floor = first[pos[b]] if a < 0 else pair[pos[a], pos[b]]
            if floor > horizon:
                self.model.add(lit == 0)
        for f in blk:
            if last[pos[f]] > horizon:
                self.model.add(self.back[(k, f)] == 0)

    def fix_order(self, k: int, seq: list[int]) -> None:
        """Arm k picks its block in exactly this order."""
        chosen = set(zip([-1, *seq], seq, strict=False))
        for a, b, lit in self.arcs[k]:
            self.model.add(lit == int((a, b) in chosen))

    def exclude(self, seqs: Sequences) -> None:
        chosen = {(k, a, b) for k, seq in enumerate(seqs) for a, b in zip([-1, *seq], seq, strict=False)}
        lits = [lit for k, arcs in enumerate(self.arcs) for a, b, lit in arcs if (k, a, b) in chosen]
        if lits:
            self.model.add_bool_or([lit.negated() for lit in lits])

    def solve(
        self,
        budget: Budget,
        hint: Sequences | None = None,
        hint_ends: dict[int, int] | None = None,
    ) -> tuple[bool, list[tuple[int, Sequences]]]:
        """(exhausted: no order is left, new (relaxed value, orders), best first), within `budget`."""
        cp_model = self.cp
        self.model.clear_hints()  # type: ignore[no-untyped-call]
        if hint is not None:
            chosen = {(k, a, b) for k, seq in enumerate(hint) for a, b in zip([-1, *seq], seq, strict=False)}
            for k, arcs in enumerate(self.arcs):
                for a, b, lit in arcs:
                    self.model.add_hint(lit, (k, a, b) in chosen)
            lasts = {(k, seq[-1]) for k, seq in enumerate(hint) if seq}
            for key, lit in self.back.items():
                self.model.add_hint(lit, key in lasts)
            if hint_ends is not None:
                # a complete hint (a timed plan's end times): the search starts from a solution
                for f, var in self.end.items():
                    self.model.add_hint(var, hint_ends[f])
                for f, g, lit in self.firsts:
                    self.model.add_hint(lit, hint_ends[f] < hint_ends[g])
                self.model.add_hint(self.makespan, max(hint_ends.values(), default=0))
        found: list[tuple[int, Sequences]] = []
        arc_lits = self.arcs
        floor = self.floor

        base: Any = cp_model.CpSolverSolutionCallback

        class _Collect(base):  # type: ignore[misc]
            def on_solution_callback(self) -> None:
                found.append((int(self.objective_value), circuit_sequences(arc_lits, self.boolean_value)))
                if self.objective_value <= floor:
                    self.stop_search()

        status = budget.solve(cp_model.CpSolver(), self.model, _Collect())
        out: list[tuple[int, Sequences]] = []
        for value, seqs in sorted(found, key=lambda t: t[0]):
            if all(seqs != o for _, o in out):
                out.append((value, seqs))
        return status == cp_model.INFEASIBLE, out
