"""The planner's deterministic budget: the same instance and budget give the same plan and report
(the wall-time fields aside), on a loaded machine too; what stopped a call is said; the worker
count is the budget's and never the Ray request's; a tiny budget still returns a plan."""

from __future__ import annotations

import random
import subprocess
import sys
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import Any

import pytest

from harvestbench.planners import Instance, run_planner
from harvestbench.planners import budget as budget_mod
from harvestbench.planners.budget import Budget
from harvestbench.planners.optimal import plan_optimal
from harvestbench.planners.report import TIME_FIELDS, PlannerResult
from harvestbench.robot import RobotConfig
from harvestbench.verify import execute

WALL = 600.0  # a safety stop far away: the work limit decides, on a loaded machine too


def _dense(n: int, m: int, seed: int) -> Instance:
    """The benchmark's dense family (X spread 0.25 m per arm: neighbours meet on every border)."""
    rng = random.Random(1000 * seed + 10 * n + m)
    half = 0.125 * m
    pts = [(rng.uniform(-half, half), rng.uniform(2.5, 3.5), rng.uniform(-0.7, 0.7)) for _ in range(n)]
    return Instance.build(pts, RobotConfig.uniform(m))


def _standard(n: int, m: int, seed: int) -> Instance:
    rng = random.Random(1000 * seed + 10 * n + m)
    half = 0.3 * m + 0.4
    pts = [(rng.uniform(-half, half), rng.uniform(2.5, 3.5), rng.uniform(-0.7, 0.7)) for _ in range(n)]
    return Instance.build(pts, RobotConfig.uniform(m))


@contextmanager
def _busy() -> Iterator[None]:
    """A CPU-bound process beside the test, killed however the test ends."""
    proc = subprocess.Popen([sys.executable, "-c", "while True: pass"])
    try:
        yield
    finally:
        proc.kill()
        proc.wait()


def _without_time(res: PlannerResult) -> tuple[Any, Any, dict[str, Any]]:
    """The plan (waypoints, schedule) and the report with the wall-time fields (`TIME_FIELDS`) out."""
    rep = {k: v for k, v in res.report.to_json().items() if k not in TIME_FIELDS}
    return res.plan.waypoints, res.plan.schedule, rep


def test_time_fields_are_exactly_the_wall_measurements() -> None:
    assert set(TIME_FIELDS) == {"solve_time_s", "proof_time_s", "time_to_first_plan_s"}
    rep = plan_optimal(_standard(8, 2, 1), time_limit_s=5.0).report.to_json()
    assert set(TIME_FIELDS) <= set(rep)
    assert "time" not in " ".join(k for k in rep if k not in TIME_FIELDS and k != "tick_s")


@pytest.mark.parametrize(("family", "n", "m", "seed", "work"), [("dense", 16, 3, 0, 0.6), ("standard", 20, 4, 2, 3.0)])
def test_same_instance_and_budget_give_the_same_plan_and_report_on_a_loaded_machine(
    family: str, n: int, m: int, seed: int, work: float
) -> None:
    """Dense 16 x 3 seed 0 ends on its work limit (measured: gap 9.7 %), so the whole search runs
    (relaxation, chain, climb, at-bound and interaction searches, local search, Benders); standard
    20 x 4 seed 2 is proven. Once on its own, once beside a busy process: the same."""
    inst = (_dense if family == "dense" else _standard)(n, m, seed)
    first = plan_optimal(inst, time_limit_s=work, wall_limit_s=WALL)
    with _busy():
        second = plan_optimal(inst, time_limit_s=work, wall_limit_s=WALL)
    assert first.report.stopped_by == ("work_limit" if family == "dense" else "proved")
    assert _without_time(first) == _without_time(second)
    assert first.report.work_units == second.report.work_units > 0


def test_the_greedy_baseline_repeats_itself_on_a_loaded_machine() -> None:
    inst = _dense(12, 3, 1)
    first = run_planner("greedy", inst, time_limit_s=1.0, wall_limit_s=WALL)
    with _busy():
        second = run_planner("greedy", inst, time_limit_s=1.0, wall_limit_s=WALL)
    assert _without_time(first) == _without_time(second)


def test_stopped_by_says_proved_work_limit_or_wall_limit() -> None:
    proved = plan_optimal(_standard(8, 2, 1), time_limit_s=5.0, wall_limit_s=WALL).report
    assert proved.stopped_by == "proved" and proved.makespan_status == "optimal"
    inst = _dense(16, 3, 0)  # not proven within 0.6 units (measured: 9.7 % gap)
    work = plan_optimal(inst, time_limit_s=0.6, wall_limit_s=WALL).report
    assert work.stopped_by == "work_limit" and work.makespan_status == "feasible"
    assert work.work_units >= 0.5  # the budget was spent (stages stop with up to 0.1 units left)
    # a large budget and a wall stop of 0.2 s: the wall ends the call, and a plan still comes back
    wall = plan_optimal(inst, time_limit_s=100.0, wall_limit_s=0.2)
    assert wall.report.stopped_by == "wall_limit" and wall.report.n_picked == inst.n
    assert wall.report.work_units < 100.0
    assert not execute(wall.plan, list(inst.homes), inst.robot, inst.workspace.y_retract).collision


def test_a_tiny_budget_returns_the_same_timed_plan_every_time() -> None:
    """The first-plan rule in units: the first plan's timing gets FIRST_PLAN_S units past the
    budget, so a tiny budget still returns a plan, and the same one each time."""
    inst = _standard(12, 3, 7)
    runs = [plan_optimal(inst, time_limit_s=1e-3, wall_limit_s=WALL) for _ in range(2)]
    assert runs[0].report.n_picked == 12 and runs[0].report.status in ("optimal", "feasible")
    assert runs[0].report.stopped_by in ("proved", "work_limit")
    assert runs[0].report.work_units > 1e-3  # past the budget: the first plan's timing
    assert _without_time(runs[0]) == _without_time(runs[1])


def test_budget_windows_count_every_charge() -> None:
    b = Budget(10.0, workers=3, wall_s=WALL)
    assert b.left() == 10.0 and b.workers == 3
    part = b.part(4.0)
    half = part.share(0.5)
    assert half.left() == pytest.approx(2.0)
    b.charge(1.5)  # charged anywhere: every open window sees it
    assert part.left() == pytest.approx(2.5) and half.left() == pytest.approx(0.5) and b.left() == pytest.approx(8.5)
    half.charge(1.0)
    assert half.done() and not part.done() and b.spent == half.spent == pytest.approx(2.5)  # both saw both
    past = half.at_least(1.0)  # the first-plan rule: past its parent's end
    assert past.left() == pytest.approx(1.0) and half.left() == 0.0
    past.charge(1.0)
    assert (
        b.total_spent == pytest.approx(3.5) and b.stopped_by(False) == "work_limit" and b.stopped_by(True) == "proved"
    )
    with pytest.raises(ValueError, match=">= 0"):
        Budget(-1.0)
    assert Budget(2.0).wall_s == pytest.approx(20.0)  # default safety stop: 10 times the budget


def test_cp_sat_gets_the_budget_as_deterministic_time_and_its_worker_setting() -> None:
    from ortools.sat.python import cp_model

    for workers, interleave in ((1, False), (3, True)):
        solver = cp_model.CpSolver()
        Budget(2.5, workers, wall_s=WALL).part(1.5).configure(solver)
        p = solver.parameters
        assert p.max_deterministic_time == pytest.approx(1.5) and p.num_workers == workers
        assert p.interleave_search == interleave and p.max_time_in_seconds > 100


def test_the_planner_uses_the_worker_count_it_is_given(monkeypatch: pytest.MonkeyPatch) -> None:
    seen: set[int] = set()
    plain = budget_mod.Budget.configure

    def spy(self: Budget, solver: Any, floor: float = 0.0) -> None:
        plain(self, solver, floor)
        seen.add(int(solver.parameters.num_workers))

    monkeypatch.setattr(budget_mod.Budget, "configure", spy)
    plan_optimal(_dense(10, 3, 2), time_limit_s=0.5, threads=2, wall_limit_s=WALL)
    assert seen == {2}


def test_executors_take_the_worker_count_from_threads_never_cpus_per_task(
    monkeypatch: pytest.MonkeyPatch, synth_dir: Path
) -> None:
    import harvestbench.planners as planners
    from harvestbench.data.samples import Sample
    from harvestbench.experiments.config import ExecutorConfig, RunConfig
    from harvestbench.experiments.work import Perception, SceneCache, planner_sample
    from harvestbench.methods import Perceived
    from harvestbench.scene import load_scene

    calls: list[tuple[float, int, float | None]] = []
    plain = planners.run_planner

    def spy(name: str, inst: Instance, time_limit_s: float = 10.0, threads: int = 1, **kw: Any) -> PlannerResult:
        calls.append((time_limit_s, threads, kw.get("wall_limit_s")))
        return plain(name, inst, time_limit_s, threads, **kw)

    monkeypatch.setattr(planners, "run_planner", spy)
    cfg = RunConfig(
        name="t", datasets=[str(synth_dir)], planners=["optimal"], arms=[2], time_limit_s=0.5, threads=1,
        wall_limit_s=WALL, executor=ExecutorConfig(kind="ray", cpus_per_task=4),
    )  # fmt: skip
    folder = synth_dir / "apple-0"
    sample = Sample.of("t", str(folder), "apple-0", "<5", "optimal", "planner", "V1", "none", "none", 2, 0)
    planner_sample(sample, cfg)
    scene = load_scene(folder)
    centers = [(float(c[0]), float(c[1]), float(c[2])) for c in scene.centers]
    traditional = sample.model_copy(update={"method": "traditional"})  # its plan stage, perceived elsewhere (Ray)
    planner_sample(traditional, cfg, SceneCache(), Perception(Perceived(centers), 0.0, "now"))
    assert calls == [(0.5, 1, WALL), (0.5, 1, WALL)]


def test_old_run_folders_keep_loading_and_are_not_resumed_under_the_new_budget(tmp_path: Path) -> None:
    import yaml

    from harvestbench.experiments.config import RunConfig, config_diff
    from harvestbench.records import RECORDS

    cfg = RunConfig(name="t", datasets=["d"], planners=["optimal"])
    assert cfg.wall_limit_s is None and cfg.threads == 1
    (tmp_path / RECORDS).write_text("{}\n")
    saved = cfg.model_dump(mode="json")
    (tmp_path / "config.yaml").write_text(yaml.safe_dump(saved))
    assert config_diff(cfg, tmp_path) == []
    assert config_diff(cfg.model_copy(update={"wall_limit_s": 30.0}), tmp_path) == []  # a safety stop: free
    old = {k: v for k, v in saved.items() if k != "wall_limit_s"}  # written before the budget
    (tmp_path / "config.yaml").write_text(yaml.safe_dump(old))
    assert RunConfig.model_validate(old).wall_limit_s is None  # it still loads
    assert [d for d in config_diff(cfg, tmp_path) if d.startswith("time_limit_s")]
