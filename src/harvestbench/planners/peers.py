"""Peers of the optimal planner for the benchmark: two textbook models of its relaxation.

Both solve the interaction-free problem (rail order, every fruit picked, each arm an open
path from its home, minimise the slowest arm) on the same tick-rounded step times as the
optimal planner, with no inter-arm timing, so their optimum is a lower bound on the
collision-free optimum (and at most the optimal planner's own relaxation bound, which adds
the resting conditions):

- `milp_relaxation`: a textbook MILP (arc variables per arm, Miller-Tucker-Zemlin subtour
  elimination) solved by HiGHS through `scipy.optimize.milp`;
- `cpsat_relaxation`: a direct CP-SAT model (one circuit per arm with optional nodes).
"""

from __future__ import annotations

import itertools
import time
from dataclasses import dataclass
from typing import Any

import numpy as np

from harvestbench.planners.instance import Instance
from harvestbench.planners.partition import x_order


@dataclass(frozen=True)
class PeerResult:
    name: str
    proven: bool  # optimum of the relaxation proven within the limit
    makespan_ticks: int | None  # best relaxation solution found (None: none)
    bound_ticks: int  # the solver's proven bound
    time_s: float  # wall time to the proof (or to the limit)


def _mtz_model(inst: Instance) -> tuple[Any, list[float], list[float], int, int, int]:
    """The MTZ arc model's constraint matrix and bounds: (matrix, lower, upper, variables, index
    of the makespan, index of the first MTZ order variable)."""
    from scipy.sparse import coo_matrix

    n, m = inst.n, inst.m
    # variables: x[k, i, j] (i in 0..n: 0 = home, i = fruit i-1; j in fruit 0..n-1, i != j+1),
    # y[k, f], u[f] (MTZ order), C (makespan)
    arcs = [(k, i, j) for k in range(m) for i in range(n + 1) for j in range(n) if i != j + 1]
    nx = len(arcs)
    y0 = nx
    u0 = y0 + m * n
    c_idx = u0 + n
    nvar = c_idx + 1
    rows: list[int] = []
    cols: list[int] = []
    vals: list[float] = []
    lo: list[float] = []
    hi: list[float] = []
    r = 0

    def add(entries: list[tuple[int, float]], lb: float, ub: float) -> None:
        nonlocal r
        for c, v in entries:
            rows.append(r)
            cols.append(c)
            vals.append(v)
        lo.append(lb)
        hi.append(ub)
        r += 1

    into: dict[tuple[int, int], list[int]] = {}
    out: dict[tuple[int, int], list[int]] = {}
    time_terms: dict[int, list[tuple[int, float]]] = {k: [] for k in range(m)}
    for a, (k, i, j) in enumerate(arcs):
        into.setdefault((k, j), []).append(a)
        out.setdefault((k, i), []).append(a)
        t = inst.home_ticks[k, j] if i == 0 else inst.fruit_ticks[i - 1, j]
        time_terms[k].append((a, float(t)))
    for f in range(n):
        add([(y0 + k * n + f, 1.0) for k in range(m)], 1, 1)
        for k in range(m):
            add([(a, 1.0) for a in into[(k, f)]] + [(y0 + k * n + f, -1.0)], 0, 0)
            add([(a, 1.0) for a in out.get((k, f + 1), [])] + [(y0 + k * n + f, -1.0)], -np.inf, 0)
    for k in range(m):
        add([(a, 1.0) for a in out[(k, 0)]], 0, 1)
        add([*time_terms[k], (c_idx, -1.0)], -np.inf, 0)
    # MTZ: u_j >= u_i + 1 - n (1 - sum_k x[k, i, j]) for fruit i != j
    pair: dict[tuple[int, int], list[int]] = {}
    for a, (_, i, j) in enumerate(arcs):
        if i > 0:
            pair.setdefault((i - 1, j), []).append(a)
    for (i, j), lst in pair.items():
        add([(u0 + j, 1.0), (u0 + i, -1.0)] + [(a, -float(n)) for a in lst], 1 - n, np.inf)
    # rail order: arm index never decreases along X
    order = x_order(inst)
    for a_f, b_f in itertools.pairwise(order):
        if inst.points[b_f, 0] > inst.points[a_f, 0] + 1e-12:
            add(
                [(y0 + k * n + b_f, float(k)) for k in range(m)] + [(y0 + k * n + a_f, -float(k)) for k in range(m)],
                0,
                np.inf,
            )
    a_mat = coo_matrix((vals, (rows, cols)), shape=(r, nvar)).tocsr()
    return a_mat, lo, hi, nvar, c_idx, u0


def milp_relaxation(inst: Instance, time_limit_s: float = 10.0) -> PeerResult:
    """HiGHS on the MTZ arc model."""
    from scipy.optimize import Bounds, LinearConstraint, milp

    t0 = time.perf_counter()
    n = inst.n
    a_mat, lo, hi, nvar, c_idx, u0 = _mtz_model(inst)
    cost = np.zeros(nvar)
    cost[c_idx] = 1.0
    integrality = np.ones(nvar)
    integrality[u0:] = 0
    lb = np.zeros(nvar)
    ub = np.ones(nvar)
    lb[u0 : u0 + n], ub[u0 : u0 + n] = 1, n
    ub[c_idx] = np.inf
    res = milp(
        cost,
        constraints=LinearConstraint(a_mat, lo, hi),
        integrality=integrality,
        bounds=Bounds(lb, ub),
        options={"time_limit": max(0.1, time_limit_s - (time.perf_counter() - t0)), "disp": False},
    )
    elapsed = time.perf_counter() - t0
    found = None if res.x is None else round(float(res.x[c_idx]))
    bound = getattr(res, "mip_dual_bound", None)
    bound_ticks = int(np.ceil(bound - 1e-6)) if bound is not None and np.isfinite(bound) else 0
    proven = res.status == 0 and found is not None
    if proven and found is not None:
        bound_ticks = found
    return PeerResult("milp-highs-mtz", proven, found, bound_ticks, elapsed)


def cpsat_relaxation(inst: Instance, time_limit_s: float = 10.0, threads: int = 2) -> PeerResult:
    """CP-SAT: assignment with the rail order, one circuit per arm, minimise the slowest arm."""
    from ortools.sat.python import cp_model

    t0 = time.perf_counter()
    n, m = inst.n, inst.m
    model = cp_model.CpModel()
    assign = [[model.new_bool_var("") for _ in range(m)] for _ in range(n)]
    for f in range(n):
        model.add_exactly_one(assign[f])
    arm_of = [model.new_int_var(0, m - 1, "") for _ in range(n)]
    for f in range(n):
        model.add(arm_of[f] == sum(k * assign[f][k] for k in range(m)))
    order = x_order(inst)
    for a, b in itertools.pairwise(order):
        if inst.points[b, 0] > inst.points[a, 0] + 1e-12:
            model.add(arm_of[a] <= arm_of[b])
    horizon = int(inst.home_ticks.max() + inst.fruit_ticks.max() * max(1, n)) + 1
    makespan = model.new_int_var(0, horizon, "makespan")
    for k in range(m):
        empty = model.new_bool_var("")
        model.add(sum(assign[f][k] for f in range(n)) == 0).only_enforce_if(empty)
        circuit: list[tuple[int, int, Any]] = [(0, 0, empty)]
        terms = []
        for f in range(n):
            circuit.append((f + 1, f + 1, assign[f][k].negated()))
            lit = model.new_bool_var("")
            circuit.append((0, f + 1, lit))
            terms.append(int(inst.home_ticks[k, f]) * lit)
            circuit.append((f + 1, 0, model.new_bool_var("")))
            for g in range(n):
                if g != f:
                    lit = model.new_bool_var("")
                    circuit.append((f + 1, g + 1, lit))
                    terms.append(int(inst.fruit_ticks[f, g]) * lit)
        model.add_circuit(circuit)
        model.add(makespan >= sum(terms))
    model.minimize(makespan)
    solver = cp_model.CpSolver()
    solver.parameters.max_time_in_seconds = max(0.1, time_limit_s - (time.perf_counter() - t0))
    solver.parameters.num_workers = max(1, threads)
    status = solver.solve(model)
    elapsed = time.perf_counter() - t0
    ok = status in (cp_model.OPTIMAL, cp_model.FEASIBLE)
    found = int(solver.objective_value) if ok else None
    return PeerResult(
        "cpsat-direct", status == cp_model.OPTIMAL, found, int(solver.best_objective_bound) if ok else 0, elapsed
    )
