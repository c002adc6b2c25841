import itertools
import random
from pathlib import Path

import pytest

from harvestbench.plan import Plan
from harvestbench.planners.baselines import plan_greedy, plan_zone
from harvestbench.planners.budget import Budget
from harvestbench.planners.instance import Instance
from harvestbench.planners.optimal import plan_optimal
from harvestbench.robot import RobotConfig
from harvestbench.verify import execute, order_violation


def _points(rng: random.Random, n: int, width: float = 1.0) -> list[tuple[float, float, float]]:
    return [(rng.uniform(-width, width), rng.uniform(2.5, 3.5), rng.uniform(-0.7, 0.7)) for _ in range(n)]


def _run(inst: Instance, plan: Plan, detach: list[float] | None = None) -> float:
    """Execute with the scene's detach times; assert collision-free; return the real makespan."""
    times = None
    if detach is not None:
        lookup = {tuple(map(float, inst.points[f])): detach[f] for f in range(inst.n)}
        times = [[lookup[p] for p in arm] for arm in plan.waypoints]
    ex = execute(plan, list(inst.homes), inst.robot, inst.workspace.y_retract, times)
    assert not ex.collision, ex.conflict
    assert order_violation(plan) is None
    return ex.makespan_s


def _no_wait_best(inst: Instance) -> tuple[float, float]:
    """(best collision-free no-wait makespan, best interaction-free makespan) by enumeration."""
    n, m = inst.n, inst.m
    homes = list(inst.homes)
    best_free = float("inf")
    best_ok = float("inf")
    for labels in itertools.product(range(m), repeat=n):
        groups = [[f for f in range(n) if labels[f] == k] for k in range(m)]
        for perms in itertools.product(*(itertools.permutations(g) for g in groups)):
            plan = Plan(m, tuple(tuple(tuple(map(float, inst.points[f])) for f in p) for p in perms))
            ex = execute(plan, homes, inst.robot, inst.workspace.y_retract)
            best_free = min(best_free, ex.makespan_s)
            if ex.makespan_s < best_ok and not ex.collision:
                best_ok = ex.makespan_s
    return best_ok, best_free


@pytest.mark.parametrize("seed", range(8))
def test_optimal_within_enumeration_bounds(seed: int) -> None:
    rng = random.Random(seed)
    n = rng.randint(1, 5)
    m = rng.randint(1, 3)
    width = rng.choice([0.15, 0.4, 1.0])
    inst = Instance.build(_points(rng, n, width), RobotConfig.uniform(m))
    res = plan_optimal(inst, time_limit_s=20)
    real = _run(inst, res.plan)
    best_ok, best_free = _no_wait_best(inst)
    if "parking_waypoints" in res.report.extra:
        # used only when no plan of fruit waypoints alone, with or without waits, picks every
        # fruit: in particular no no-wait plan does
        assert best_ok == float("inf")
        assert res.report.n_picked == n and res.report.status == "feasible"
        return
    assert res.report.status == "optimal"
    assert res.report.n_picked == n
    slack = n * inst.tick  # each step is rounded up to a 10 ms tick inside the solver
    assert real <= best_ok + slack + 1e-9, (real, best_ok)
    assert real >= best_free - 1e-9, (real, best_free)
    assert res.report.bound_makespan_s <= res.report.makespan_s + 1e-9


CASES = [
    ("random", 1, 1),
    ("random", 7, 2),
    ("random", 12, 3),
    ("random", 20, 4),
    ("random", 30, 5),
    ("random", 40, 6),
    ("column", 6, 3),
    ("close", 8, 4),
    ("more-arms", 3, 6),
    ("one", 1, 4),
]


def _case(kind: str, n: int, seed: int) -> list[tuple[float, float, float]]:
    rng = random.Random(seed)
    if kind == "column":
        return [(0.3, rng.uniform(2.5, 3.5), rng.uniform(-0.7, 0.7)) for _ in range(n)]
    if kind == "close":
        return [(0.02 * i + rng.uniform(0, 0.01), rng.uniform(2.5, 3.5), rng.uniform(-0.7, 0.7)) for i in range(n)]
    return _points(rng, n)


@pytest.mark.parametrize(("kind", "n", "m"), CASES)
def test_optimal_and_greedy_plans_pass_the_timed_check(kind: str, n: int, m: int) -> None:
    inst = Instance.build(_case(kind, n, n * 31 + m), RobotConfig.uniform(m))
    opt = plan_optimal(inst, time_limit_s=4.0)
    assert opt.plan.schedule is not None
    _run(inst, opt.plan)
    if opt.report.n_picked < n:
        assert "no collision-free plan picks every fruit" in opt.report.note
    greedy = plan_greedy(inst)
    assert greedy.plan.schedule is not None
    _run(inst, greedy.plan)
    assert greedy.report.n_picked <= n
    # the optimal planner is never slower than the greedy baseline when both pick everything
    if opt.report.n_picked == n and greedy.report.n_picked == n:
        assert opt.report.makespan_s <= greedy.report.makespan_s + 1e-9


def test_degenerate_close_fruit_with_many_idle_arms_uses_parking() -> None:
    # Six arms at Delta spacing around two fruit 2 cm apart: whoever picks one cannot rest next
    # to an idle neighbour at home, so no plan of fruit waypoints alone is collision-free. The
    # planner says so and parks the other arms out of the way first.
    pts = [(0.50, 3.0, 0.0), (0.52, 3.0, 0.1)]
    inst = Instance.build(pts, RobotConfig.uniform(6))
    res = plan_optimal(inst, time_limit_s=5.0)
    _run(inst, res.plan)
    assert res.report.n_picked == 2
    assert res.report.extra["parking_waypoints"] == 5
    assert "parking waypoints" in res.report.note
    fruit = [p for arm in res.plan.waypoints for p in arm if p in [tuple(map(float, q)) for q in inst.points]]
    assert len(fruit) == 2


def test_detach_times_are_honoured() -> None:
    rng = random.Random(5)
    pts = _points(rng, 6)
    detach = [0.5, 4.0, 0.5, 0.5, 3.0, 0.5]
    inst = Instance.build(pts, RobotConfig.uniform(2), detach=detach)
    res = plan_optimal(inst, time_limit_s=10)
    real = _run(inst, res.plan, detach)
    assert real <= res.report.makespan_s + 1e-9  # the schedule accounts for every detach time
    # the same fruit with the default detach time give a different optimum
    default = plan_optimal(Instance.build(pts, RobotConfig.uniform(2)), time_limit_s=10)
    assert default.report.makespan_s != pytest.approx(res.report.makespan_s)


def test_zone_baseline_uses_equal_segments_and_no_schedule() -> None:
    rng = random.Random(9)
    inst = Instance.build(_points(rng, 12), RobotConfig.uniform(3))
    res = plan_zone(inst)
    assert res.plan.schedule is None
    ws = inst.workspace
    w = ws.width / 3
    for k, arm in enumerate(res.plan.waypoints):
        for p in arm:
            assert ws.x_min + k * w - 1e-9 <= p[0] <= ws.x_min + (k + 1) * w + 1e-9
    assert sum(len(a) for a in res.plan.waypoints) == 12


def test_reports_carry_status_bound_gap_and_time() -> None:
    inst = Instance.build(_points(random.Random(2), 8), RobotConfig.uniform(3))
    rep = plan_optimal(inst, time_limit_s=10).report.to_json()
    for key in ("status", "makespan_s", "objective_bound_makespan_s", "gap", "solve_time_s", "n_picked"):
        assert key in rep
    assert rep["status"] == "optimal" and rep["gap"] == 0.0


def test_a_limit_too_short_for_any_search_still_returns_a_timed_plan() -> None:
    # A loaded machine or a tiny limit: the first plan is timed past the limit, never "no plan".
    inst = Instance.build(_points(random.Random(7), 12), RobotConfig.uniform(3))
    res = plan_optimal(inst, time_limit_s=1e-4)
    assert res.report.status in ("optimal", "feasible") and res.report.n_picked == 12
    assert _run(inst, res.plan) == pytest.approx(res.report.makespan_s, abs=0.02)
    assert res.report.solve_time_s > 1e-4  # the report says how long it really took


def test_no_plan_in_the_time_is_unknown_and_an_error_record_never_a_zero(
    monkeypatch: pytest.MonkeyPatch, synth_dir: Path
) -> None:
    from harvestbench.data.samples import Sample
    from harvestbench.experiments.config import RunConfig
    from harvestbench.experiments.work import planner_sample
    from harvestbench.planners import parking, search
    from harvestbench.planners.timing import TimingResult

    def never(*args: object, **kwargs: object) -> TimingResult:  # the lower level finds nothing in time
        return TimingResult("unknown", [], 0, 0)

    monkeypatch.setattr(search, "solve_timing", never)
    monkeypatch.setattr(search, "schedule_timing", lambda *a: None)  # nor a chained schedule to keep
    monkeypatch.setattr(parking, "solve_timing", never)
    inst = Instance.build(_points(random.Random(3), 6), RobotConfig.uniform(2))
    res = plan_optimal(inst, time_limit_s=0.5)
    assert res.report.status == res.report.makespan_status == "unknown" and res.report.n_picked == 0
    assert "no collision-free plan found" in res.report.note
    folder = synth_dir / "apple-0"
    cfg = RunConfig(name="t", datasets=[str(synth_dir)], planners=["optimal"], arms=[2], time_limit_s=0.5)
    sample = Sample.of("t", str(folder), "apple-0", "<5", "optimal", "planner", "V1", "none", "none", 2, 0)
    rec = planner_sample(sample, cfg)
    assert rec.status == "error" and rec.error_kind == "timeout" and rec.metrics is None
    assert "no collision-free plan found" in (rec.error or "")


def test_greedy_never_drops_fruit_because_the_timing_ran_out_of_time(monkeypatch: pytest.MonkeyPatch) -> None:
    from harvestbench.planners import baselines
    from harvestbench.planners.timing import TimingResult, solve_timing

    def slow_machine(inst: Instance, seqs: object, budget: Budget, **kw: object) -> TimingResult:
        if budget.left() < 0.5:  # a hard timing: nothing found in a short budget
            return TimingResult("unknown", [], 0, 0)
        return solve_timing(inst, seqs, budget, **kw)  # type: ignore[arg-type]

    monkeypatch.setattr(baselines, "solve_timing", slow_machine)
    inst = Instance.build(_points(random.Random(4), 8), RobotConfig.uniform(2))  # greedy picks all 8 here
    res = plan_greedy(inst, time_limit_s=0.2)
    assert res.report.n_picked == 8 and res.report.status == "feasible"  # timed past the limit, nothing dropped
    _run(inst, res.plan)
    monkeypatch.setattr(baselines, "solve_timing", lambda *a, **k: TimingResult("unknown", [], 0, 0))
    res = plan_greedy(inst, time_limit_s=0.2)
    assert res.report.status == "unknown" and res.report.n_picked == 0  # no plan: said so, not "0 picked"
