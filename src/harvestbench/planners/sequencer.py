"""Interaction-aware sequencing of a fixed partition: candidate orders for the lower level.

The staged orders and the local search choose each arm's order without looking at its
neighbours. Here one CP-SAT model chooses all arms' orders at once for a fixed contiguous
partition, with a cheap picture of the interactions: every fruit has an end time (end of its
retraction); a fruit's pick (extension, detach, retraction) occupies its X; two fruit of
different arms whose X are closer than the arms' least separation (Delta per arm between
them) are picked at different times, with the time the carriages need to make room between
the two picks. Travel and the exact carriage geometry are left out, so the model's optimum is
neither a bound nor a plan: every solution it finds is only a candidate, timed collision-free
by the lower level (`timing.solve_timing`) like every other plan. It finds plans the
neighbour-blind orders miss where arms meet on every border (the `dense` benchmark family).
"""

from __future__ import annotations

import math
from typing import Any

from harvestbench.planners.instance import Instance, Sequences, circuit_sequences


class InteractionOrders:
    """The model for one fixed partition (blocks: per arm, fruit indices); `solve` returns new
    orders, best relaxed value first, and `exclude` rules an order set out of later solves."""

    def __init__(self, inst: Instance, blocks: list[list[int]], upper_ticks: int, floor_ticks: int = 0) -> None:
        from ortools.sat.python import cp_model

        self.cp = cp_model
        self.inst = inst
        self.floor = floor_ticks
        model = cp_model.CpModel()
        self.model = model
        horizon = max(1, upper_ticks)
        end = {f: model.new_int_var(0, horizon, f"e{f}") for blk in blocks for f in blk}
        self.makespan = model.new_int_var(min(floor_ticks, horizon), horizon, "makespan")
        self.arcs: list[list[tuple[int, int, Any]]] = []
        self.back: dict[tuple[int, int], Any] = {}
        self.end = end
        self.firsts: list[tuple[int, int, Any]] = []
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
                for g in blk:
                    if g != f:
                        lit = model.new_bool_var("")
                        circuit.append((f + 1, g + 1, lit))
                        arcs.append((f, g, lit))
                        model.add(end[g] >= end[f] + int(inst.fruit_ticks[f, g])).only_enforce_if(lit)
                model.add(self.makespan >= end[f])
            if circuit:
                model.add_circuit(circuit)
            self.arcs.append(arcs)
        pick = {f: max(0, math.floor(inst.pick_s(f) / inst.tick - 1e-9)) for f in end}
        gap = inst.robot.min_gap_m
        for k in range(len(blocks)):
            for q in range(k + 1, len(blocks)):
                need = (q - k) * gap
                for f in blocks[k]:
                    for g in blocks[q]:
                        dx = float(inst.points[g, 0] - inst.points[f, 0])
                        if dx >= need - 1e-9:
                            continue
                        # the carriages move (need - dx) apart between the two picks; one tick
                        # less, so that every collision-free tick schedule satisfies it
                        room = max(0, math.floor(inst.robot.x_axis.move_time(need - dx) / inst.tick - 1e-9) - 1)
                        first = model.new_bool_var("")
                        self.firsts.append((f, g, first))
                        model.add(end[g] - pick[g] >= end[f] + room).only_enforce_if(first)
                        model.add(end[f] - pick[f] >= end[g] + room).only_enforce_if(first.negated())
        model.minimize(self.makespan)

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
        time_limit_s: float,
        threads: int,
        hint: Sequences | None = None,
        hint_ends: dict[int, int] | None = None,
    ) -> tuple[bool, list[tuple[int, Sequences]]]:
        """(exhausted: no order is left, new (relaxed value, orders), best first)."""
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

        solver = cp_model.CpSolver()
        solver.parameters.max_time_in_seconds = max(0.05, time_limit_s)
        solver.parameters.num_workers = max(1, threads)
        status = solver.solve(self.model, _Collect())
        out: list[tuple[int, Sequences]] = []
        for value, seqs in sorted(found, key=lambda t: t[0]):
            if all(seqs != o for _, o in out):
                out.append((value, seqs))
        return status == cp_model.INFEASIBLE, out
