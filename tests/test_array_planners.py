"""The planners on arm arrays (docs/spec.md section 3.1) against brute force on 2 x 2 arrays with up
to 8 fruit: the optimal planner's plan executes collision-free within its rows, never out of reach,
and its makespan lies between the best interaction-free and the best collision-free no-wait plan
found by enumerating every plan of every arm (checked by the array's own verifier)."""

import itertools
import random

import pytest

from harvestbench.plan import Plan
from harvestbench.planners import Instance, run_planner
from harvestbench.planners.arrays import row_instances
from harvestbench.robot import RobotConfig, band_of
from harvestbench.verify import execute, order_violation, reach_violations

Point = tuple[float, float, float]


def _points(seed: int, n: int) -> list[Point]:
    rng = random.Random(seed)
    return [(rng.uniform(-0.6, 0.6), rng.uniform(2.6, 3.2), rng.uniform(-0.8, 0.8)) for _ in range(n)]


def _check(inst: Instance, plan: Plan) -> float:
    """The plan on the array: no reach or order violation, no kinematic collision; its makespan."""
    assert plan.num_arms == inst.m
    assert not reach_violations(plan, inst.robot, inst.bands)
    assert order_violation(plan, inst.robot.cols) is None
    ex = execute(plan, list(inst.homes), inst.robot, inst.workspace.y_retract)
    assert not ex.collision, ex.conflict
    return ex.makespan_s


def _plans(points: list[Point], arms: list[int], m: int) -> list[Plan]:
    """Every plan that puts each point on one of `arms` (of m), in every order."""
    out = []
    for labels in itertools.product(arms, repeat=len(points)):
        groups = [[p for p, a in zip(points, labels, strict=True) if a == k] for k in range(m)]
        for perms in itertools.product(*(itertools.permutations(g) for g in groups)):
            out.append(Plan(m, tuple(tuple(p) for p in perms)))
    return out


def _brute(inst: Instance) -> tuple[float, float]:
    """(best collision-free, best interaction-free) no-wait makespan of the array by enumeration.
    A plan with a waypoint out of its arm's reach is no plan, so each fruit goes to the arms of its
    band's row; the rows' executions are independent in the verifier, so the array's best is the
    largest of the rows' best, each row enumerated on the whole array (the other rows idle)."""
    c, m = inst.robot.cols, inst.m
    pts = [tuple(map(float, p)) for p in inst.points]
    best_ok, best_free = 0.0, 0.0
    for r in range(inst.robot.rows):
        row_pts = [p for p in pts if band_of(p[2], inst.bands) == r]
        ok = free = float("inf") if row_pts else 0.0
        for plan in _plans(row_pts, list(range(r * c, (r + 1) * c)), m):  # type: ignore[arg-type]
            ex = execute(plan, list(inst.homes), inst.robot, inst.workspace.y_retract)
            free = min(free, ex.makespan_s)
            if not ex.collision and order_violation(plan, c) is None:
                ok = min(ok, ex.makespan_s)
        best_ok, best_free = max(best_ok, ok), max(best_free, free)
    return best_ok, best_free


@pytest.mark.parametrize(("seed", "n", "partition"), [(0, 3, "equal_load"), (1, 5, "equal_height"),
                                                      (2, 6, "equal_load"), (3, 8, "equal_load"),
                                                      (4, 8, "equal_height"), (5, 7, "equal_load")])  # fmt: skip
def test_optimal_on_a_2x2_array_matches_brute_force(seed: int, n: int, partition: str) -> None:
    robot = RobotConfig.uniform(4, rows=2, partition=partition)  # type: ignore[arg-type]
    inst = Instance.build(_points(seed, n), robot)
    res = run_planner("optimal", inst, time_limit_s=10)
    real = _check(inst, res.plan)
    best_ok, best_free = _brute(inst)
    r = res.report
    assert r.status == "optimal" and r.n_picked == n and r.bound_valid
    slack = n * inst.tick  # each step rounded up to a tick inside the solver
    assert best_free - 1e-9 <= real <= best_ok + slack + 1e-9, (real, best_ok, best_free)
    assert r.makespan_s == pytest.approx(max(row["makespan_s"] for row in r.extra["rows"]))
    assert r.bound_makespan_s <= r.makespan_s + 1e-9 and r.gap == pytest.approx(0.0, abs=1e-9)
    assert [row["n_fruit"] for row in r.extra["rows"]] == [len(rw.fruit) for rw in row_instances(inst)]
    assert r.extra["layout"] == [2, 2] and r.extra["partition"] == partition
    # every fruit once, under its array name
    names = sorted(f for arm in res.plan.picking_order.values() for f in arm)
    assert names == sorted(f"fruit_{k + 1}" for k in range(n))


def test_full_enumeration_across_rows_agrees_on_a_small_array() -> None:
    """Letting any fruit go to any of the four arms (reach violations filtered by the verifier)
    gives the same best no-wait makespan as the per-row brute force."""
    robot = RobotConfig.uniform(4, rows=2)
    inst = Instance.build(_points(7, 4), robot)
    pts = [tuple(map(float, p)) for p in inst.points]
    best = float("inf")
    for plan in _plans(pts, [0, 1, 2, 3], 4):  # type: ignore[arg-type]
        if reach_violations(plan, robot, inst.bands) or order_violation(plan, 2) is not None:
            continue
        ex = execute(plan, list(inst.homes), robot, inst.workspace.y_retract)
        if not ex.collision:
            best = min(best, ex.makespan_s)
    assert best == pytest.approx(_brute(inst)[0])


@pytest.mark.parametrize("planner", ["zone", "greedy"])
def test_baselines_plan_each_row_of_the_array(planner: str) -> None:
    robot = RobotConfig.uniform(6, rows=2)  # 2 x 3
    inst = Instance.build(_points(11, 8), robot)
    res = run_planner(planner, inst, time_limit_s=2)
    assert not reach_violations(res.plan, robot, inst.bands)
    assert order_violation(res.plan, 3) is None
    assert res.report.n_picked == 8 and len(res.report.extra["rows"]) == 2
    if planner == "zone":  # equal X zones of each row, no schedule
        assert res.plan.schedule is None
        ws = inst.workspace
        for k, arm in enumerate(res.plan.waypoints):
            col = k % 3
            assert all(
                ws.x_min + col * ws.width / 3 - 1e-9 <= p[0] <= ws.x_min + (col + 1) * ws.width / 3 + 1e-9 for p in arm
            )
    else:
        _check(inst, res.plan)
    ex = execute(res.plan, list(inst.homes), robot, inst.workspace.y_retract)
    assert res.report.makespan_s == pytest.approx(ex.makespan_s, abs=8 * inst.tick)


def test_one_row_is_planned_as_before() -> None:
    inst = Instance.build(_points(3, 6), RobotConfig.uniform(2))
    assert inst.bands == ((inst.workspace.z_min, inst.workspace.z_max),)
    res = run_planner("optimal", inst, time_limit_s=5)
    assert "rows" not in res.report.extra and "layout" not in res.report.extra


def test_a_users_instance_planner_plans_each_row_of_an_array() -> None:
    """`methods.on_instance`: a user's planner sees one one-row instance per row of an array."""
    from conftest import make_scene
    from harvestbench.methods import PlanOptions, on_instance
    from harvestbench.planners import PlannerReport, PlannerResult

    seen: list[tuple[int, int, float]] = []

    def first_arm_takes_all(inst: Instance, opts: PlanOptions) -> PlannerResult:
        seen.append((inst.m, inst.n, opts.time_limit_s))
        seqs = [sorted(range(inst.n), key=lambda f: float(inst.points[f, 0]))] + [[] for _ in range(inst.m - 1)]
        report = PlannerReport("mine", "feasible", 0.0, 0.0, inst.n, inst.n, 0.0, 0.0, 0.0)
        return PlannerResult(inst.to_plan(seqs, None, {}), report)

    pts = _points(5, 6)
    robot = RobotConfig.uniform(4, rows=2)
    planned = on_instance(first_arm_takes_all)(make_scene(pts), robot, PlanOptions(time_limit_s=4.0))
    plan = planned.result.plan
    assert sorted(seen) == [(2, 3, 2.0), (2, 3, 2.0)]  # equal load: 3 fruit a row, half the budget each
    assert [len(a) for a in plan.waypoints] == [3, 0, 3, 0]  # Arm_1 and Arm_3: the first arm of each row
    assert not reach_violations(plan, robot, Instance.build(pts, robot).bands)
