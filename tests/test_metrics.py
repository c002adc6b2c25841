import json
import random

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from conftest import CAMERA, make_scene
from harvestbench.metrics import DEFAULT_DELTAS, aggregate, score_plan, score_reply
from harvestbench.plan import Plan, parse_reply
from harvestbench.robot import RobotConfig
from spec5_reference import reference_score

R3 = RobotConfig.uniform(3)


def _box(c: tuple[float, float, float], half: float = 8.0) -> list[float]:
    u = 600 * c[0] / c[1] + 320
    v = -600 * c[2] / c[1] + 240
    return [u - half, v - half, u + half, v + half]


CENTERS = [(-0.6, 3.0, 0.0), (0.0, 2.8, 0.3), (0.6, 3.2, -0.2)]
SCENE = make_scene(CENTERS, [_box(c) for c in CENTERS])


def plan_of(*arms: list[tuple[float, float, float]]) -> Plan:
    return Plan(len(arms), tuple(tuple(a) for a in arms))


def test_exact_plan_scores_full_marks() -> None:
    s = score_plan(SCENE, plan_of([CENTERS[0]], [CENTERS[1]], [CENTERS[2]]), R3)
    assert s.detection_ratio == 1.0
    assert s.harvested_ratio == {1.0: 1.0, 0.5: 1.0, 0.25: 1.0}
    assert not s.order_violation and not s.kinematic_collision
    assert s.lateral_error_m == 0.0 and s.depth_error_m == 0.0


def test_harvested_ratio_thresholds_hand_computed() -> None:
    # offsets of 0.2, 0.4 and 0.8 m in depth only
    p = plan_of([(-0.6, 3.2, 0.0)], [(0.0, 3.2, 0.3)], [(0.6, 4.0, -0.2)])
    s = score_plan(SCENE, p, R3)
    assert s.n_harvested == {1.0: 3, 0.5: 2, 0.25: 1}
    assert s.harvested_ratio[0.5] == pytest.approx(2 / 3)
    assert s.depth_error_m == pytest.approx((0.2 + 0.4 + 0.8) / 3)
    assert s.lateral_error_m == pytest.approx(0.0, abs=1e-12)
    # a depth error moves the projection towards the principal point: fruit 3 at u = 432.5 px,
    # its waypoint at 600 * 0.6 / 4.0 + 320 = 410 px, 22.5 px off (> the grown half-width 20)
    assert s.detection_ratio == pytest.approx(2 / 3)


def test_duplicate_waypoints_on_one_fruit_count_once() -> None:
    p = plan_of([CENTERS[0], CENTERS[0], CENTERS[0]], [], [])
    s = score_plan(SCENE, p, R3)
    assert s.n_pred == 3
    assert s.n_harvested[0.25] == 1 and s.n_detected == 1


def test_waypoints_behind_the_camera_cannot_detect() -> None:
    # (0, -2.8, -0.3) projects, naively, to the same pixel as fruit 1 when the sign is ignored
    p = plan_of([], [(0.0, -2.8, -0.3), (0.0, 0.03, 0.0)], [])
    s = score_plan(SCENE, p, R3)
    assert s.n_detected == 0


def test_detection_uses_the_grown_box() -> None:
    c = CENTERS[1]
    u = 600 * c[0] / c[1] + 320
    # bbox half-width 8 px: grown to max(12, 8 + 12) = 20 px; 19 px away detects, 21 px does not
    for du, hit in ((19.0, 1), (21.0, 0)):
        x = (u + du - 320) * c[1] / 600
        s = score_plan(SCENE, plan_of([], [(x, c[1], c[2])], []), R3)
        assert s.n_detected == hit


def test_matching_is_one_to_one_and_maximal() -> None:
    # waypoint A is close to both fruit; B only to fruit 0: the maximum matching pairs both
    scene = make_scene([(0.0, 3.0, 0.0), (0.3, 3.0, 0.0)], [_box((0.0, 3.0, 0.0)), _box((0.3, 3.0, 0.0))])
    p = Plan(1, (((0.1, 3.0, 0.0), (-0.2, 3.0, 0.0)),))
    s = score_plan(scene, p, RobotConfig.uniform(1))
    assert s.n_harvested[0.25] == 2


def test_trajectory_distance_hand_computed() -> None:
    # workspace x [-0.7, 0.7], y_r = 2.7, z mid = 0.05; homes x = -0.4667, 0, 0.4667
    p = plan_of([CENTERS[0]], [CENTERS[1]], [CENTERS[2]])
    s = score_plan(SCENE, p, R3)
    w = 1.4 / 3
    expected = (
        abs(-0.6 + 0.7 - w / 2) + 0.05 + 2 * 0.3 + 0.0 + 0.25 + 2 * 0.1 + abs(0.6 - (0.7 - w / 2)) + 0.25 + 2 * 0.5
    )
    assert s.trajectory_distance_m == pytest.approx(expected, abs=1e-12)


def test_swapped_arms_are_order_violation_and_collision() -> None:
    s = score_plan(SCENE, plan_of([CENTERS[2]], [CENTERS[1]], [CENTERS[0]]), R3)
    assert s.order_violation and s.kinematic_collision


def test_failed_parse_scores_as_empty_plan() -> None:
    s = score_reply(SCENE, "no plan today", R3)
    assert s.parse_status == "failed"
    assert (s.n_pred, s.n_detected, s.trajectory_distance_m, s.makespan_s) == (0, 0, 0.0, 0.0)
    assert not s.order_violation and not s.kinematic_collision


def test_detach_time_of_nearest_fruit_is_used() -> None:
    scene = make_scene([(0.0, 3.0, 0.0), (1.0, 3.0, 0.0)], detach=[3.0, None])
    robot = RobotConfig.uniform(1)
    one = score_plan(scene, Plan(1, (((0.01, 3.0, 0.0),),)), robot)
    two = score_plan(scene, Plan(1, (((0.99, 3.0, 0.0),),)), robot)
    # one arm, home at the workspace centre x = 0.5: both moves are 0.49 m; y_retract = 2.9
    lateral = robot.x_axis.move_time(0.49)
    reach = 2 * robot.y_axis.move_time(0.1)
    assert one.makespan_s == pytest.approx(lateral + reach + 3.0)
    assert two.makespan_s == pytest.approx(lateral + reach + 1.0)


def test_spec6_keys_exactly() -> None:
    out = score_reply(SCENE, json.dumps(plan_of([CENTERS[0]], [], []).to_json()), R3).to_score_json()
    assert list(out) == [
        "scene",
        "parse_status",
        "n_gt",
        "n_pred",
        "detection_ratio",
        "harvested_ratio",
        "order_violation",
        "kinematic_collision",
        "trajectory_distance_m",
        "makespan_s",
    ]
    assert list(out["harvested_ratio"]) == ["1.0", "0.5", "0.25"]


points = st.tuples(st.floats(-1.5, 1.5), st.floats(0.5, 5.0), st.floats(-1.0, 1.0))


@settings(max_examples=150, deadline=None)
@given(
    st.lists(points, min_size=1, max_size=6),
    st.lists(st.lists(points, max_size=4), min_size=3, max_size=3),
)
def test_harvested_ratio_never_falls_as_delta_grows(gt: list, arms: list) -> None:
    scene = make_scene(gt)
    s = score_plan(scene, Plan(3, tuple(tuple(a) for a in arms)), R3, deltas=(0.1, 0.25, 0.5, 1.0, 2.0))
    r = [s.harvested_ratio[d] for d in (0.1, 0.25, 0.5, 1.0, 2.0)]
    assert r == sorted(r)
    assert all(0.0 <= x <= 1.0 for x in r)


@settings(max_examples=100, deadline=None)
@given(st.lists(points, min_size=1, max_size=8), st.integers(1, 5), st.randoms(use_true_random=False))
def test_visiting_every_centre_harvests_everything(gt: list, m: int, rnd: random.Random) -> None:
    scene = make_scene(gt)
    arms: list[list] = [[] for _ in range(m)]
    for c in gt:
        arms[rnd.randrange(m)].append(c)
    s = score_plan(scene, Plan(m, tuple(tuple(a) for a in arms)), RobotConfig.uniform(m))
    assert all(v == 1.0 for v in s.harvested_ratio.values())


@settings(max_examples=100, deadline=None)
@given(
    st.lists(st.lists(points, max_size=3), min_size=3, max_size=3),
    st.randoms(use_true_random=False),
)
def test_score_unchanged_by_reordering_arm_keys(arms: list, rnd: random.Random) -> None:
    keys = ["Arm_1", "arm 2", "ARM-3"]
    items = list(zip(keys, [[list(p) for p in a] for a in arms], strict=True))
    base = json.dumps({"trajectory_steps_meters": dict(items)})
    rnd.shuffle(items)
    shuffled = json.dumps({"reasoning": "", "trajectory_steps_meters": dict(items)})
    a = score_reply(SCENE, base, R3).to_score_json()
    b = score_reply(SCENE, shuffled, R3).to_score_json()
    assert a == b


def test_agrees_with_independent_reference_on_random_cases() -> None:
    rng = random.Random(1234)
    checked_collisions = 0
    for case in range(60):
        n = rng.randint(1, 6)
        m = rng.randint(1, 4)
        gt = [(rng.uniform(-1, 1), rng.uniform(2.5, 3.5), rng.uniform(-0.7, 0.7)) for _ in range(n)]
        boxes = [_box(c, rng.uniform(4, 20)) for c in gt]
        detach = [rng.choice([None, rng.uniform(0.2, 2.0)]) for _ in range(n)]
        arms: list[list[tuple[float, float, float]]] = [[] for _ in range(m)]
        for _ in range(rng.randint(0, 7)):
            base = rng.choice(gt)
            jitter = rng.choice([0.0, 0.1, 0.3, 0.7])
            p = tuple(c + rng.gauss(0, jitter) for c in base)
            arms[rng.randrange(m)].append(p)  # type: ignore[arg-type]
        if case % 2:  # sorted arms: fewer order violations, more timing-only conflicts
            flat = sorted((p for a in arms for p in a), key=lambda p: p[0])
            arms = [flat[i * len(flat) // m : (i + 1) * len(flat) // m] for i in range(m)]
        schedule = None
        if case % 3 == 0:
            schedule = [[rng.uniform(0, 3) for _ in a] for a in arms]
        scene = make_scene(gt, boxes, detach, scene_id=f"case{case}")
        obj: dict = {"trajectory_steps_meters": {f"Arm_{k + 1}": [list(p) for p in a] for k, a in enumerate(arms)}}
        if schedule is not None:
            obj["schedule"] = {f"Arm_{k + 1}": s for k, s in enumerate(schedule)}
        ours = score_reply(scene, json.dumps(obj), RobotConfig.uniform(m)).to_score_json()
        ref = reference_score(gt, boxes, CAMERA, arms, detach, schedule)
        for key in ("n_gt", "n_pred", "detection_ratio", "harvested_ratio", "order_violation"):
            assert ours[key] == ref[key], (case, key)
        assert ours["trajectory_distance_m"] == pytest.approx(ref["trajectory_distance_m"], abs=1e-9)
        assert ours["makespan_s"] == pytest.approx(ref["makespan_s"], abs=1e-9)
        # The reference samples time every 0.5 ms: it can only miss conflicts shallower than ~1 mm.
        if ours["kinematic_collision"]:
            checked_collisions += 1
            assert ref["min_gap_m"] < 0.1 + 2e-3, case
        else:
            assert not ref["kinematic_collision"], case
    assert checked_collisions >= 10


def test_aggregate_pools_over_fruit_with_macro_beside() -> None:
    small = make_scene([(0.0, 3.0, 0.0)], scene_id="one")
    big = make_scene([(x, 3.0, 0.0) for x in (-0.5, 0.0, 0.5)], scene_id="three")
    r1 = RobotConfig.uniform(1)
    hit = score_plan(small, Plan(1, (((0.0, 3.0, 0.0),),)), r1)
    miss = score_plan(big, Plan(1, (((-0.5, 3.0, 0.0),),)), r1)
    agg = aggregate([hit, miss], n_boot=500, seed=3)
    assert agg.harvested[0.25].value == pytest.approx(2 / 4)  # pooled: (1 + 1) / (1 + 3)
    assert agg.harvested_macro[0.25] == pytest.approx((1 + 1 / 3) / 2)
    assert agg.n_scenes == 2 and agg.n_fruit == 4
    e = agg.harvested[0.25]
    assert e.lo <= e.value <= e.hi
    assert e.lo >= 0.25 and e.hi <= 1.0  # resamples are {hit,hit}=1, {miss,miss}=1/3, mixed=1/2
    assert aggregate([hit, miss], n_boot=500, seed=3) == agg  # deterministic per seed


def test_bootstrap_interval_covers_and_shrinks() -> None:
    rng = np.random.default_rng(0)
    scenes = [make_scene([(0.0, 3.0, 0.0), (0.4, 3.0, 0.0)], scene_id=str(i)) for i in range(200)]
    r1 = RobotConfig.uniform(1)
    scores = [
        score_plan(
            s,
            Plan(
                1,
                (((0.0, 3.0, 0.0),),) if rng.random() < 0.5 else (((0.0, 3.0, 0.0), (0.4, 3.0, 0.0)),),
            ),
            r1,
        )
        for s in scenes
    ]
    few = aggregate(scores[:20]).harvested[0.25]
    many = aggregate(scores).harvested[0.25]
    assert many.lo <= many.value <= many.hi
    assert many.hi - many.lo < few.hi - few.lo


def test_default_deltas_are_the_papers() -> None:
    assert DEFAULT_DELTAS == (1.0, 0.5, 0.25)
    assert parse_reply("", 1).status == "failed"


@settings(max_examples=60, deadline=None)
@given(st.integers(1, 4), st.integers(0, 2**31 - 1), st.floats(0.05, 1.5))
def test_matching_on_candidate_rows_equals_the_full_assignment(m: int, seed: int, delta: float) -> None:
    from scipy.optimize import linear_sum_assignment

    from harvestbench.metrics import max_matching

    rng = np.random.default_rng(seed)
    n = m * m + int(rng.integers(1, 40))  # more rows than m^2: the reduction applies
    cost = np.round(rng.uniform(0, 1.5, size=(n, m)), 2)  # rounded: ties happen
    allowed = cost <= delta
    rows, cols = max_matching(allowed, cost)
    big = min(n, m) * (cost.max() + 1.0) + 1.0
    fr, fc = linear_sum_assignment(np.where(allowed, cost, big))
    keep = allowed[fr, fc]
    assert len(rows) == int(keep.sum())
    assert cost[rows, cols].sum() == pytest.approx(cost[fr[keep], fc[keep]].sum())
    assert allowed[rows, cols].all() and len(set(rows)) == len(rows) and len(set(cols)) == len(cols)


def test_aggregate_counts_every_parse_status() -> None:
    scene = make_scene([[0.0, 3.0, 0.0]])
    robot = RobotConfig.uniform(1)
    ok = score_reply(scene, '{"trajectory_steps_meters": {"Arm_1": [[0, 3, 0]]}}', robot)
    cut = score_reply(scene, '{"trajectory_steps_meters": {"Arm_1": [[0, 3, 0]]}}' + " " * 2_000_001, robot)
    bad = score_reply(scene, "no plan", robot)
    assert cut.parse_status == "truncated" and cut.n_harvested[1.0] == 1
    agg = aggregate([ok, cut, bad], n_boot=50)
    assert agg.parse_status_counts == {"ok": 1, "repaired": 0, "truncated": 1, "failed": 1}
    assert agg.parse_failure.value == pytest.approx(1 / 3)  # truncated is not a failure
    json.dumps(agg.to_json(), allow_nan=False)
