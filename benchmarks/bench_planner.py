"""The optimal planner against its peers, on the same seeded instances in one run.

Part 1 (`--part proofs`): per instance family and size, 10 seeded instances each:
- ours: the optimal planner (1 CP-SAT worker, a deterministic work budget of `limit` units:
  `planners.budget`), wall time of the final makespan proof (`proof_time_s`; an unproven
  instance counts as the limit) and the work units it took, its gap to its own proven bound,
  the wall time of the call over the proof time, and the exact timed check of every plan;
- peers on the interaction-free relaxation (same tick-rounded step times, no inter-arm
  timing, so their optimum is a lower bound on ours): a textbook MILP (arc variables, MTZ,
  HiGHS via scipy.optimize.milp) and a direct CP-SAT circuit model, with their time to proof
  and best makespan;
- the zone and greedy baselines' makespans (zone plans run unscheduled; their collisions
  are counted).
Families: `standard` (X spread 0.6 m per arm + 0.8 m, as before), `dense` (X spread 0.25 m
per arm: neighbours interact on every border) and `orchard` (X spread 6 m).

Part 2 (`--part coordination`): makespan of optimal / zone / greedy on the synthetic suites.

Run: .venv/bin/python benchmarks/bench_planner.py [--quick] [--part proofs|coordination|all]
     [--rows dense-40x4 ...]  (part 1: only these rows, ours only)
"""

from __future__ import annotations

import argparse
import contextlib
import os
import random
import statistics
import time
from dataclasses import dataclass

from harvestbench.planners import Instance, run_planner
from harvestbench.planners.optimal import plan_optimal
from harvestbench.planners.peers import cpsat_relaxation, milp_relaxation
from harvestbench.robot import RobotConfig
from harvestbench.verify import execute

THREADS = 1  # CP-SAT workers of ours (part of the deterministic budget)
PEER_THREADS = 2  # the CP-SAT peer's threads (a wall-clock limit: peers are timed, not budgeted)


def instance(family: str, n: int, m: int, seed: int) -> Instance:
    rng = random.Random(1000 * seed + 10 * n + m)
    half = {"standard": 0.3 * m + 0.4, "dense": 0.125 * m, "orchard": 3.0}[family]
    pts = [(rng.uniform(-half, half), rng.uniform(2.5, 3.5), rng.uniform(-0.7, 0.7)) for _ in range(n)]
    return Instance.build(pts, RobotConfig.uniform(m))


_UNITS: list[tuple[float, str]] = []  # ours per call: (proof work units or the budget, stopped_by)


@dataclass
class Row:
    proof: float  # ours: time of the final makespan proof, or the limit
    proven: bool
    gap: float
    wall: float
    bound: float
    makespan: float
    ok: bool  # collision-free and every fruit picked (exact timed check)
    milp: tuple[bool, float, float | None]  # proven, time, makespan (s)
    cpsat: tuple[bool, float, float | None]
    zone: float
    zone_collision: bool
    greedy: float
    greedy_all: bool


def _check(inst: Instance, plan: object) -> tuple[bool, float]:
    ex = execute(plan, list(inst.homes), inst.robot, inst.workspace.y_retract)  # type: ignore[arg-type]
    return not ex.collision, ex.makespan_s


def run_one(family: str, n: int, m: int, seed: int, limit: float, peer_limit: float, ours_only: bool = False) -> Row:
    inst = instance(family, n, m, seed)
    t = time.perf_counter()
    res = plan_optimal(inst, time_limit_s=limit, threads=THREADS)
    wall = time.perf_counter() - t
    rep = res.report
    free, _ = _check(inst, res.plan)
    proven = rep.makespan_status == "optimal"
    proof = rep.proof_time_s if proven and rep.proof_time_s is not None else limit
    units = rep.extra.get("proof_work_units") if proven else None
    _UNITS.append((units if units is not None else limit, rep.stopped_by))
    tick = inst.tick
    ours = (proof, proven, rep.gap, wall, rep.bound_makespan_s, rep.makespan_s, free and rep.n_picked == n)
    if ours_only:
        none = (False, 0.0, None)
        return Row(*ours, none, none, 0.0, False, 0.0, False)
    mi = milp_relaxation(inst, peer_limit)
    cp = cpsat_relaxation(inst, peer_limit, PEER_THREADS)
    zone = run_planner("zone", inst)
    z_free, z_mk = _check(inst, zone.plan)
    greedy = run_planner("greedy", inst, time_limit_s=limit, threads=THREADS)
    return Row(
        *ours,
        (mi.proven, mi.time_s, None if mi.makespan_ticks is None else mi.makespan_ticks * tick),
        (cp.proven, cp.time_s, None if cp.makespan_ticks is None else cp.makespan_ticks * tick),
        z_mk,
        not z_free,
        greedy.report.makespan_s,
        greedy.report.n_picked == n,
    )


def _peer(rows: list[Row], which: str, limit: float) -> str:
    vals = [getattr(r, which) for r in rows]
    times = [v[1] if v[0] else limit for v in vals]
    mks = [v[2] / r.makespan for v, r in zip(vals, rows, strict=True) if v[2] is not None]
    mk = f"{statistics.median(mks):.3f}" if mks else "none"
    return (
        f"{sum(v[0] for v in vals)}/{len(vals)} | {statistics.median(times):.2f} / {max(times):.2f} | "
        f"{mk} ({len(mks)} found)"
    )


def _all_cores() -> None:
    """The planner's numbers are stated on every core (2 here): undo an earlier one-core pin
    (benchmarks/run_all.py runs the one-core benchmarks first, in the same process)."""
    with contextlib.suppress(AttributeError, OSError):
        os.sched_setaffinity(0, range(os.cpu_count() or 1))


def proof_times(*_ignored: object) -> None:
    """Part 1 as `benchmarks/run_all.py` calls it (its old size arguments are not used)."""
    proofs(quick=False)


def proofs(quick: bool, rows: list[str] | None = None) -> None:
    """Part 1; `rows` (e.g. ["dense-40x4"]) runs only those rows and only ours (no peers or
    baselines: their numbers do not depend on our planner)."""
    _all_cores()
    seeds = 3 if quick else 10
    sizes = [("standard", 20, 4, 10.0), ("standard", 30, 4, 10.0), ("standard", 40, 4, 10.0), ("standard", 60, 4, 10.0)]
    sizes += [("dense", 40, 4, 10.0), ("dense", 60, 4, 10.0), ("orchard", 100, 12, 30.0)]
    if quick:
        sizes = [("standard", 20, 4, 10.0), ("standard", 40, 4, 10.0), ("dense", 40, 4, 10.0)]
    if rows:
        sizes = [sz for sz in sizes if f"{sz[0]}-{sz[1]}x{sz[2]}" in rows]
        _ours_only(sizes, seeds)
        return
    print(f"## Part 1: time to proof, ours and peers ({seeds} seeds per row, {THREADS} threads)\n")
    print("peers get the same time limit as ours; an unproven instance counts as the limit\n")
    head = (
        "| family | fruit x arms | limit s | ours proven | ours proof s median / worst | ours gap median / worst |"
        " wall / proof median / worst | ours ok | MILP proven | MILP proof s median / worst |"
        " MILP makespan / ours | CP-SAT proven | CP-SAT proof s median / worst | CP-SAT makespan / ours |"
        " zone / ours | zone collisions | greedy / ours |"
    )
    print(head)
    print("|" + "---|" * (head.count("|") - 1))
    ratios_all: list[float] = []
    for family, n, m, limit in sizes:
        peer_limit = limit
        rows = [run_one(family, n, m, s, limit, peer_limit) for s in range(seeds)]
        proof = [r.proof for r in rows]
        gaps = [r.gap for r in rows]
        ratios = [r.wall / r.proof for r in rows if r.proven and r.proof > 0]
        ratios_all += ratios
        wr = f"{statistics.median(ratios):.2f} / {max(ratios):.2f}" if ratios else "-"
        zr = statistics.median(r.zone / r.makespan for r in rows)
        gr = [r.greedy / r.makespan for r in rows if r.greedy_all]
        gtxt = f"{statistics.median(gr):.3f}" if gr else "-"
        print(
            f"| {family} | {n} x {m} | {limit:.0f} | {sum(r.proven for r in rows)}/{seeds} | "
            f"{statistics.median(proof):.2f} / {max(proof):.2f} | "
            f"{statistics.median(gaps):.2%} / {max(gaps):.2%} | {wr} | {sum(r.ok for r in rows)}/{seeds} | "
            f"{_peer(rows, 'milp', peer_limit)} | {_peer(rows, 'cpsat', peer_limit)} | "
            f"{zr:.3f} | {sum(r.zone_collision for r in rows)}/{seeds} | {gtxt} ({len(gr)} all picked) |",
            flush=True,
        )
        for s, r in enumerate(rows):
            print(
                f"<!-- {family} {n}x{m} seed {s}: proven {r.proven} proof {r.proof:.2f} wall {r.wall:.2f} "
                f"makespan {r.makespan:.2f} bound {r.bound:.2f} gap {r.gap:.3%} "
                f"milp {r.milp} cpsat {r.cpsat} -->",
                flush=True,
            )
    if ratios_all:
        print(f"\nwall / proof over all proven instances: worst {max(ratios_all):.3f}")


def _ours_only(sizes: list[tuple[str, int, int, float]], seeds: int) -> None:
    print(f"## Part 1, ours only ({seeds} seeds per row, {THREADS} CP-SAT worker)\n")
    print(
        "| family | fruit x arms | budget units | proven | proof units, median / worst | proof s, median / worst "
        "| gap, median / worst | ok | wall stops |"
    )
    print("|---|---|---|---|---|---|---|---|---|")
    for family, n, m, limit in sizes:
        _UNITS.clear()
        rows = [run_one(family, n, m, s, limit, limit, ours_only=True) for s in range(seeds)]
        proof = [r.proof for r in rows]
        units = [u for u, _ in _UNITS]
        gaps = [r.gap for r in rows]
        print(
            f"| {family} | {n} x {m} | {limit:.0f} | {sum(r.proven for r in rows)}/{seeds} | "
            f"{statistics.median(units):.2f} / {max(units):.2f} | "
            f"{statistics.median(proof):.2f} / {max(proof):.2f} | {statistics.median(gaps):.2%} / {max(gaps):.2%} | "
            f"{sum(r.ok for r in rows)}/{seeds} | {sum(b == 'wall_limit' for _, b in _UNITS)} |",
            flush=True,
        )
        for s, r in enumerate(rows):
            print(
                f"<!-- {family} {n}x{m} seed {s}: proven {r.proven} proof {r.proof:.2f} wall {r.wall:.2f} "
                f"makespan {r.makespan:.2f} bound {r.bound:.2f} gap {r.gap:.3%} -->",
                flush=True,
            )


def coordination(n_scenes: int, arms: list[int]) -> None:
    from harvestbench.data.suites import fruit_group, load_suite
    from harvestbench.metrics import score_plan

    _all_cores()
    print(f"\n## Part 2: makespan by planner on the synthetic suites ({n_scenes} scenes each), ratio to optimal\n")
    print("| arms | group | scenes | optimal s | zone / optimal | greedy / optimal | zone collisions |")
    print("|---|---|---|---|---|---|---|")
    for m in arms:
        robot = RobotConfig.uniform(m)
        rows: dict[str, list[tuple[float, float, float, bool]]] = {}
        for suite in ("synthetic-apple", "synthetic-citrus"):
            for scene in load_suite(suite, n_scenes):
                inst = Instance.from_scene(scene, robot)
                scores = {}
                for name in ("optimal", "zone", "greedy"):
                    res = run_planner(name, inst, time_limit_s=3.0)
                    scores[name] = (score_plan(scene, res.plan, robot), res.report.n_picked)
                if any(p < inst.n for _, p in scores.values()):
                    continue
                z = scores["zone"][0]
                rows.setdefault(fruit_group(inst.n), []).append(
                    (
                        scores["optimal"][0].makespan_s,
                        z.makespan_s,
                        scores["greedy"][0].makespan_s,
                        z.kinematic_collision,
                    )
                )
        for group in ("<5", "5-10", ">10"):
            r = rows.get(group, [])
            if not r:
                continue
            opt = statistics.mean(a for a, _, _, _ in r)
            zr = statistics.mean(b / a for a, b, _, _ in r)
            gr = statistics.mean(c / a for a, _, c, _ in r)
            coll = sum(d for *_, d in r)
            print(f"| {m} | {group} | {len(r)} | {opt:.2f} | {zr:.3f} | {gr:.3f} | {coll}/{len(r)} |", flush=True)


if __name__ == "__main__":
    ap = argparse.ArgumentParser()
    ap.add_argument("--quick", action="store_true")
    ap.add_argument("--part", choices=("proofs", "coordination", "all"), default="all")
    ap.add_argument("--rows", nargs="+", help="part 1 rows to run, ours only, e.g. dense-40x4 orchard-100x12")
    args = ap.parse_args()
    if args.part in ("proofs", "all"):
        proofs(args.quick, args.rows)
    if args.part in ("coordination", "all"):
        coordination(6 if args.quick else 30, [2, 3] if args.quick else [2, 3, 4])
