"""The optimal planner's bound, peers and reports: valid at every size, honest about proofs."""

import random

import pytest

from harvestbench.planners import relaxation as rx
from harvestbench.planners.instance import Instance
from harvestbench.planners.optimal import plan_optimal
from harvestbench.planners.partition import equal_count_plan
from harvestbench.planners.peers import cpsat_relaxation, milp_relaxation
from harvestbench.robot import RobotConfig
from harvestbench.verify import execute, order_violation


def _inst(n: int, m: int, seed: int, half: float) -> Instance:
    rng = random.Random(seed)
    pts = [(rng.uniform(-half, half), rng.uniform(2.5, 3.5), rng.uniform(-0.7, 0.7)) for _ in range(n)]
    return Instance.build(pts, RobotConfig.uniform(m))


def _relax(inst: Instance) -> rx.Relaxation:
    quick = equal_count_plan(inst)
    limit = max(inst.arm_ticks(k, s) for k, s in enumerate(quick))
    return rx.relaxation(inst, rx.BlockOracle(inst, limit))


@pytest.mark.parametrize("seed", range(4))
def test_bounded_blocks_give_a_valid_nonzero_bound_and_refinement_makes_it_exact(
    seed: int, monkeypatch: pytest.MonkeyPatch
) -> None:
    inst = _inst(14, 2, seed, 0.8)
    exact = _relax(inst)
    assert exact.exact
    # Held-Karp limited to 3 fruit and no refinement: every longer block is known by its bound only
    monkeypatch.setattr(rx, "HK_MAX", 3)
    monkeypatch.setattr(rx, "HK_LAZY_MAX", 3)
    bounded = _relax(inst)
    assert not bounded.exact
    assert 0 < bounded.bound_ticks <= exact.bound_ticks
    # with refinement on demand the same bound is exact again
    monkeypatch.setattr(rx, "HK_LAZY_MAX", 17)
    refined = _relax(inst)
    assert refined.exact and refined.refinements > 0
    assert refined.bound_ticks == exact.bound_ticks


def test_staged_sequence_visits_stages_in_order_and_is_exact_for_one_stage() -> None:
    inst = _inst(9, 1, 3, 0.5)
    fruit = list(range(9))
    one = rx.staged_sequence(inst, 0, [fruit])
    table = rx.held_karp(inst, 0, fruit)[-1]
    assert inst.arm_ticks(0, one) == min(v[0] for v in table.values())
    staged = rx.staged_sequence(inst, 0, [[4, 7], [0, 1, 2, 3], [5, 6, 8]])
    assert set(staged[:2]) == {4, 7} and set(staged[2:6]) == {0, 1, 2, 3} and set(staged[6:]) == {5, 6, 8}
    assert inst.arm_ticks(0, staged) >= inst.arm_ticks(0, one)


def test_peers_solve_the_relaxation_and_bound_ours_from_below() -> None:
    inst = _inst(9, 3, 11, 1.0)
    res = plan_optimal(inst, time_limit_s=10)
    milp = milp_relaxation(inst, 20)
    cp = cpsat_relaxation(inst, 20)
    assert milp.proven and cp.proven
    assert milp.makespan_ticks == cp.makespan_ticks
    tick = inst.tick
    assert cp.makespan_ticks is not None
    # ours keeps the resting conditions besides: its bound is at least the peers' optimum
    assert cp.makespan_ticks * tick <= res.report.bound_makespan_s + 1e-9
    assert res.report.bound_makespan_s <= res.report.makespan_s + 1e-9


def test_proven_report_says_when_and_skips_the_tie_break_unless_asked() -> None:
    inst = _inst(12, 3, 5, 1.3)
    rep = plan_optimal(inst, time_limit_s=10).report
    js = rep.to_json()
    assert js["status"] == js["makespan_status"] == "optimal"
    assert js["distance_status"] == "not_requested" and js["distance_proven"] is False
    assert js["gap"] == 0.0 and js["bound_valid"] is True
    assert 0 <= js["proof_time_s"] <= js["solve_time_s"]
    tied = plan_optimal(inst, time_limit_s=10, tie_break=True, distance_time_s=5).report
    assert tied.makespan_status == "optimal" and tied.makespan_s == pytest.approx(rep.makespan_s)
    assert tied.distance_status in ("optimal", "feasible")
    assert tied.distance_m <= rep.distance_m + 1e-9


def test_large_instances_report_a_valid_bound_and_a_collision_free_plan() -> None:
    # 60 fruit x 4 arms (15 per arm, beyond the up-front Held-Karp length): never a zero bound
    inst = _inst(60, 4, 2, 1.6)
    res = plan_optimal(inst, time_limit_s=3)
    rep = res.report
    assert rep.bound_valid and rep.bound_makespan_s > 0 and rep.gap < 0.2
    assert rep.n_picked == 60
    assert rep.makespan_status in ("optimal", "feasible")
    assert (rep.proof_time_s is not None) == (rep.makespan_status == "optimal")
    ex = execute(res.plan, list(inst.homes), inst.robot, inst.workspace.y_retract)
    assert not ex.collision and order_violation(res.plan) is None
    assert ex.makespan_s <= rep.makespan_s + 1e-9
