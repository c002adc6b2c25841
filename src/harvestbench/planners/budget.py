"""The planner's one limit: a deterministic work budget, with a wall clock only as a safety stop.

A `Budget` holds an allowance of deterministic work, in the unit of CP-SAT's deterministic time
(`CpSolverResponse.deterministic_time`; about one second of one core here, docs/performance.md
"Deterministic budgets"), the CP-SAT worker count, and a wall-clock safety stop. Every CP-SAT call
gets the part of the allowance left as `max_deterministic_time` (one worker, or `interleave_search`
with several: both repeat themselves) and is charged the deterministic time it reports; the work
done outside CP-SAT (Held-Karp tables, the partition and chain programmes, model building,
candidates looked at) is counted and charged at the calibrated costs of `COST`. So every decision
the planner takes depends on the instance and the budget only: the same call gives the same plan
on any machine and under any load, unless the wall-clock stop (`wall_s`, default `WALL_FACTOR`
times the allowance) fires first, which `stopped_by` then says (`wall_limit`: not reproducible).

A stage takes a part of what is left (`part`, `share`): a window over the one meter of the root,
so work charged anywhere (a lazily grown block table inside a search) counts against every
window open at the time. `at_least` opens a window that may run past its parent (the first-plan
rule: a call returns a plan even under a tiny budget); what it spends is charged all the same.
"""

from __future__ import annotations

import time
from typing import Any, Literal

StoppedBy = Literal["proved", "work_limit", "wall_limit"]

WALL_FACTOR = 10.0  # default wall-clock safety stop: this many times the allowance, in seconds

# Deterministic cost, in budget units, of one operation of each kind of work outside CP-SAT
# (calibrated so that a unit is about one second of one core here: benchmarks/probe_budget.py,
# docs/performance.md "Deterministic budgets").
COST = {
    "hk": 1.0e-8,  # one (subset, last, previous) step of a Held-Karp table
    "label": 1.7e-6,  # one label of the chain programme or state of the partition programme
    "tick": 7.0e-9,  # one tick of one occupancy window scanned by the chain programme
    "constraint": 1.8e-5,  # one constraint of a CP-SAT model built
    # one constraint of a model per CP-SAT solve: the work of a solve that its deterministic time
    # leaves out (copying and presolving the model; measured: 0.8 CPU s against 0.07 units of
    # deterministic time for a lower-level timing of 5506 constraints)
    "solved": 6.0e-5,
    "dp": 1.5e-6,  # one (block start, block end, arm) of the partition DP of the first plans
    "pair": 1.0e-6,  # one segment pair checked by a schedule check
    "candidate": 2.0e-4,  # one candidate plan looked at by a search (bookkeeping, sequencing)
}


class Budget:
    """A deterministic work allowance (`work`, in units), the CP-SAT `workers`, and the wall-clock
    safety stop (`wall_s` seconds from now; None: `WALL_FACTOR` times `work`)."""

    def __init__(self, work: float, workers: int = 1, wall_s: float | None = None) -> None:
        if work < 0:
            raise ValueError(f"a budget's work must be >= 0, got {work}")
        self.work = float(work)
        self.workers = max(1, int(workers))
        self.wall_s = WALL_FACTOR * self.work if wall_s is None else float(wall_s)
        self._root = self
        self._start = 0.0
        self._end = self.work
        self._spent = 0.0  # the meter (root only)
        self._wall_end = time.perf_counter() + self.wall_s
        self._wall_hit = False

    # -- windows -------------------------------------------------------------------------
    def _child(self, end: float, wall_end: float) -> Budget:
        child = Budget.__new__(Budget)
        child.work = max(0.0, end - self._root._spent)
        child.workers = self.workers
        child.wall_s = self.wall_s
        child._root = self._root
        child._start = self._root._spent
        child._end = end
        child._wall_end = wall_end
        return child

    def part(self, amount: float) -> Budget:
        """A window of at most `amount` units of what is left here."""
        now = self._root._spent
        return self._child(min(self._end, now + max(0.0, amount)), self._wall_end)

    def share(self, fraction: float) -> Budget:
        """A window of `fraction` of what is left here."""
        return self.part(fraction * self.left())

    def at_least(self, amount: float) -> Budget:
        """A window of what is left here but at least `amount` units (and `WALL_FACTOR` times as
        many wall seconds): the first-plan rule, past the limit if need be."""
        now = self._root._spent
        wall_end = max(self._wall_end, time.perf_counter() + WALL_FACTOR * amount)
        return self._child(max(self._end, now + amount), wall_end)

    # -- the meter -----------------------------------------------------------------------
    @property
    def spent(self) -> float:
        """Units charged since this window opened."""
        return self._root._spent - self._start

    @property
    def total_spent(self) -> float:
        """Units charged to the whole budget."""
        return self._root._spent

    def left(self) -> float:
        return max(0.0, self._end - self._root._spent)

    def charge(self, units: float) -> None:
        self._root._spent += max(0.0, units)

    def count(self, kind: str, ops: float) -> None:
        """Charge `ops` operations of a kind of `COST`."""
        self.charge(ops * COST[kind])

    # -- the wall-clock safety stop ------------------------------------------------------
    def wall_left(self) -> float:
        return self._wall_end - time.perf_counter()

    def wall_over(self) -> bool:
        """Whether the wall-clock stop has fired (sticky for the whole budget once it has)."""
        if not self._root._wall_hit and time.perf_counter() >= self._wall_end:
            self._root._wall_hit = True
        return self._root._wall_hit

    def done(self, margin: float = 0.0) -> bool:
        """No more than `margin` units left, or the wall-clock stop fired."""
        return self.left() <= margin or self.wall_over()

    # -- CP-SAT --------------------------------------------------------------------------
    def configure(self, solver: Any, floor: float = 0.0) -> None:
        """Set a CpSolver's limits: what is left here (at least `floor`) as deterministic time,
        the wall stop as `max_time_in_seconds`, and the deterministic worker setting."""
        p = solver.parameters
        p.max_deterministic_time = max(floor, self.left(), 1e-6)
        p.max_time_in_seconds = max(0.01, self.wall_left())
        p.num_workers = self.workers
        if self.workers > 1:
            p.interleave_search = True

    def solve(self, solver: Any, model: Any, callback: Any = None, floor: float = 0.0) -> Any:
        """Solve `model` within this window (`configure`) and charge what the solver spent: its
        deterministic time and the work it leaves out, counted by the model's size."""
        self.configure(solver, floor)
        status = solver.solve(model) if callback is None else solver.solve(model, callback)
        self.charge(float(solver.deterministic_time))
        self.count("solved", len(model.proto.constraints))
        if time.perf_counter() >= self._wall_end:
            self._root._wall_hit = True  # the solve may have ended by the wall, not by its work
        return status

    def charge_model(self, model: Any) -> None:
        """Charge building a CP-SAT model (its constraints)."""
        self.count("constraint", len(model.proto.constraints))

    # -- the report ----------------------------------------------------------------------
    def stopped_by(self, proven: bool) -> StoppedBy:
        """Why the call ended: `proved`, else the wall stop if it fired, else the work limit."""
        if proven:
            return "proved"
        return "wall_limit" if self.wall_over() else "work_limit"


def as_budget(limit: Budget | float, workers: int = 1, wall_s: float | None = None) -> Budget:
    """`limit` itself, or a fresh budget of `limit` units."""
    return limit if isinstance(limit, Budget) else Budget(limit, workers, wall_s)
