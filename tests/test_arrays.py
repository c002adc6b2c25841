"""Arm arrays (docs/spec.md section 3.1): bands, homes, numbering, and the verifier, scores and
failure analysis of hand-written plans and replies for a 2 x 2 array that break each rule."""

import json
from pathlib import Path

import pytest
from typer.testing import CliRunner

from conftest import make_scene
from harvestbench.cli import app
from harvestbench.failures import breakdown
from harvestbench.metric_table import metric
from harvestbench.metrics import aggregate, score_plan, score_reply
from harvestbench.plan import Plan
from harvestbench.robot import RobotConfig, band_bounds, band_of, home_positions, workspace_from_points
from harvestbench.scene import load_scene

runner = CliRunner()

# Four fruit: two low, one at -0.15 m (row 1 by equal height, row 2 by equal load), one high.
FRUIT = [(-0.4, 3.0, -0.5), (0.4, 3.0, -0.4), (-0.4, 3.0, -0.15), (0.4, 3.0, 0.3)]


def _robot(partition: str = "equal_load", rows: int = 2, arms: int = 4) -> RobotConfig:
    return RobotConfig.uniform(arms, rows=rows, partition=partition)  # type: ignore[arg-type]


def _flat(pairs: object) -> list[float]:
    return [float(v) for pair in pairs for v in pair]  # type: ignore[attr-defined]


def _plan(*arms: list[tuple[float, float, float]]) -> Plan:
    return Plan(len(arms), tuple(tuple(a) for a in arms))


def test_bands_by_equal_height_and_equal_load() -> None:
    ws = workspace_from_points(FRUIT)  # Z from -0.6 to 0.4
    assert _flat(band_bounds(ws, _robot("equal_height"), [p[2] for p in FRUIT])) == pytest.approx(
        [-0.6, -0.1, -0.1, 0.4]
    )
    # k = floor(1 * 4 / 2) = 2: the midpoint of the 2nd and 3rd heights, -0.4 and -0.15
    assert _flat(band_bounds(ws, _robot("equal_load"), [p[2] for p in FRUIT])) == pytest.approx(
        [-0.6, -0.275, -0.275, 0.4]
    )
    three = RobotConfig.uniform(3, rows=3)
    zs = [-0.5, -0.4, -0.15, 0.3, 0.35]  # k = 1, 3: midpoints (-0.5, -0.4) and (-0.15, 0.3)
    ws5 = workspace_from_points([(0.0, 3.0, z) for z in zs])
    assert [b[1] for b in band_bounds(ws5, three, zs)[:2]] == pytest.approx([-0.45, 0.075])
    # fewer fruit than rows: equal heights
    assert band_bounds(ws, RobotConfig.uniform(8, rows=8), [0.0, 0.1]) == band_bounds(
        ws, RobotConfig.uniform(8, rows=8, partition="equal_height"), [0.0, 0.1]
    )
    bands = ((-0.6, -0.275), (-0.275, 0.4))
    assert band_of(-0.275, bands) == 0 and band_of(-0.2749, bands) == 1  # band 1 closed above, band 2 open below
    assert band_of(-5.0, bands) == 0 and band_of(5.0, bands) == 1  # outside the workspace: the outer rows


def test_homes_arm_numbering_and_one_row_unchanged() -> None:
    ws = workspace_from_points(FRUIT)  # X from -0.5 to 0.5
    homes = home_positions(ws, _robot(), [p[2] for p in FRUIT])
    # C = 2: x_i = x_c + (i - 1.5) * 0.5; Z the middle of each band; rows bottom first
    assert _flat(homes) == pytest.approx(
        _flat([(-0.25, 2.9, -0.4375), (0.25, 2.9, -0.4375), (-0.25, 2.9, 0.0625), (0.25, 2.9, 0.0625)])
    )
    r = _robot()
    assert [r.row_of(k) for k in range(4)] == [0, 0, 1, 1]
    assert r.arm_name(2) == "Arm_3 (row 2, col 1)" and RobotConfig.uniform(3).arm_name(2) == "Arm_3"
    # one row: section 3's homes, x_i = x_min + (i - 0.5) w / M at mid-height
    one = home_positions(ws, RobotConfig.uniform(4))
    assert _flat(one) == pytest.approx(
        _flat([(ws.x_min + (i - 0.5) * ws.width / 4, 2.9, ws.center[2]) for i in range(1, 5)])
    )
    with pytest.raises(ValueError, match="do not make 3 equal rows"):
        RobotConfig.uniform(4, rows=3)


def test_a_valid_array_plan_breaks_no_rule() -> None:
    scene = make_scene(FRUIT)
    plan = _plan([FRUIT[0]], [FRUIT[1]], [FRUIT[2]], [FRUIT[3]])
    s = score_plan(scene, plan, _robot())
    assert not s.order_violation and not s.reach_violation and not s.kinematic_collision
    assert s.to_score_json()["reach_violation"] is False
    assert s.n_harvested[0.25] == 4


def test_order_holds_within_a_row_only() -> None:
    scene = make_scene(FRUIT)
    robot = _robot()
    # Arm_2 (row 1, right) reaches left of Arm_3 (row 2, left): different rails, no violation
    cross = _plan([], [FRUIT[0], FRUIT[1]], [FRUIT[2], FRUIT[3]], [])
    s = score_plan(scene, cross, robot)
    assert not s.order_violation and not s.reach_violation
    # the same waypoints on one rail of four arms are an order violation
    assert score_plan(scene, cross, RobotConfig.uniform(4)).order_violation
    # within row 1: Arm_1 right of Arm_2
    swapped = _plan([FRUIT[1]], [FRUIT[0]], [FRUIT[2]], [FRUIT[3]])
    s = score_plan(scene, swapped, robot)
    assert s.order_violation and not s.reach_violation
    assert (s.violation.left, s.violation.right) == (1, 2)  # type: ignore[union-attr]
    swapped_top = _plan([FRUIT[0]], [FRUIT[1]], [FRUIT[3]], [FRUIT[2]])
    s = score_plan(scene, swapped_top, robot)
    assert s.order_violation and (s.violation.left, s.violation.right) == (3, 4)  # type: ignore[union-attr]


def test_reach_violation_is_a_collision_and_named_in_the_failure_analysis() -> None:
    scene = make_scene(FRUIT)
    # the fruit at -0.15 m is in row 2's band by equal load: Arm_1 (row 1) cannot reach it
    plan = _plan([FRUIT[0], FRUIT[2]], [FRUIT[1]], [], [FRUIT[3]])
    s = score_plan(scene, plan, _robot("equal_load"))
    assert s.reach_violation and not s.order_violation
    assert [(r.arm, r.row, r.index) for r in s.reach] == [(1, 1, 1)]
    assert list(s.reach[0].band) == pytest.approx([-0.6, -0.275])
    # ... but in row 1's band by equal height
    assert not score_plan(scene, plan, _robot("equal_height")).reach_violation
    # the collision ratio counts it; harvested still counts the waypoint's fruit
    rec = s.to_record()
    assert rec["reach_violation"] is True and rec["order_violation"] is False
    assert metric("order_violation").parts(rec) == (1.0, 1.0)
    assert aggregate([s], n_boot=0).order_violation.value == 1.0
    b = breakdown(scene, plan, _robot("equal_load"))
    assert b.waypoints[1] == (0, "out of reach")
    assert b.fruit_counts()["harvested"] == 4
    assert "out of reach" not in dict(breakdown(scene, plan, _robot("equal_height")).waypoints).values()


def test_no_reach_rule_and_no_new_key_with_one_row() -> None:
    scene = make_scene(FRUIT)
    plan = _plan([FRUIT[0], FRUIT[2]], [FRUIT[1], FRUIT[3]])
    s = score_plan(scene, plan, RobotConfig.uniform(2))
    assert not s.reach and "reach_violation" not in s.to_score_json() and "reach_violation" not in s.to_record()


def test_rows_do_not_collide_and_makespan_is_the_largest_row() -> None:
    scene = make_scene(FRUIT)
    robot = _robot()
    same_x_low, same_x_high = (0.0, 3.0, -0.5), (0.0, 3.0, 0.3)
    # two arms of different rows at the same X at the same time: no collision
    wide = make_scene([same_x_low, same_x_high, (-1.0, 3.0, -0.5), (1.0, 3.0, 0.3)])  # homes 0.6 m apart
    s = score_plan(wide, _plan([same_x_low], [], [same_x_high], []), robot)
    assert not s.kinematic_collision and not s.order_violation and not s.reach_violation
    # two arms of one row at the same X: a kinematic collision
    s = score_plan(make_scene([same_x_low, (0.0, 3.0, -0.45)]), _plan([same_x_low], [(0.0, 3.0, -0.45)], [], []), robot)
    assert (
        s.kinematic_collision
        and s.first_conflict is not None
        and (s.first_conflict.left, s.first_conflict.right) == (1, 2)
    )
    # only row 2 works: the makespan is its one pick, from its own home
    s = score_plan(scene, _plan([], [], [], [FRUIT[3]]), robot)
    home = home_positions(scene.workspace(0.1), robot, [p[2] for p in FRUIT])[3]
    one_pick = robot.lateral_time(FRUIT[3][0] - home[0], FRUIT[3][2] - home[2]) + 2 * robot.reach_time(0.1) + 1.0
    assert s.makespan_s == pytest.approx(one_pick)
    both = score_plan(scene, _plan([FRUIT[0]], [], [], [FRUIT[3]]), robot)
    low = score_plan(scene, _plan([FRUIT[0]], [], [], []), robot)
    assert both.makespan_s == pytest.approx(max(low.makespan_s, s.makespan_s))


def _gt_reply(scene_dir: Path, mutate: str) -> str:
    """A reply for a 2 x 2 array from the scene's ground truth: each fruit on its band's row (equal
    load, computed here), split at the row's median X; then broken as `mutate` says."""
    scene = load_scene(scene_dir)
    zs = sorted(c[2] for c in scene.centers)
    k = len(zs) // 2
    cut = (zs[k - 1] + zs[k]) / 2
    rows = [sorted((c for c in scene.centers if (c[2] > cut) == bool(r)), key=lambda c: c[0]) for r in (0, 1)]
    arms = []
    for row in rows:
        h = len(row) // 2
        arms += [row[:h], row[h:]]
    if mutate == "order":
        arms[0], arms[1] = arms[1], arms[0]
    elif mutate == "reach":  # a top-row fruit left of Arm_2's waypoints given to Arm_1 (row 1): no order violation
        lim = min(p[0] for p in arms[1])
        pick = next(p for p in arms[2] + arms[3] if p[0] < lim)
        arms[2] = [p for p in arms[2] if p != pick]
        arms[3] = [p for p in arms[3] if p != pick]
        arms[0] = arms[0] + [pick]
    return json.dumps({"trajectory_steps_meters": {f"Arm_{i + 1}": [list(p) for p in a] for i, a in enumerate(arms)}})


@pytest.mark.parametrize(
    ("mutate", "order", "reach"), [("none", False, False), ("order", True, False), ("reach", False, True)]
)
def test_score_command_on_a_2x2_array(synth_dir: Path, tmp_path: Path, mutate: str, order: bool, reach: bool) -> None:
    scene_dir = synth_dir / "apple-2"
    reply = tmp_path / "reply.txt"
    reply.write_text(_gt_reply(scene_dir, mutate))
    res = runner.invoke(app, ["score", str(scene_dir), str(reply), "--arms", "4", "--rows", "2", "--json"])
    assert res.exit_code == 0, res.output
    out = json.loads(res.stdout)
    assert out["order_violation"] is order and out["reach_violation"] is reach
    assert out["harvested_ratio"]["0.25"] == 1.0
    one_row = runner.invoke(app, ["score", str(scene_dir), str(reply), "--arms", "4", "--json"])
    assert "reach_violation" not in json.loads(one_row.stdout)
    text = runner.invoke(app, ["score", str(scene_dir), str(reply), "--arms", "4", "--rows", "2"])
    assert ("out of reach" in text.stdout) is reach and ("order violation" in text.stdout) is order
    assert ("Arm_1 (row 1, col 1)" in text.stdout) is (reach or order)
    bad = runner.invoke(app, ["score", str(scene_dir), str(reply), "--arms", "4", "--rows", "3", "--json"])
    assert bad.exit_code == 2 and "do not make 3 equal rows" in bad.output


def test_score_reply_parses_all_arms_of_the_array() -> None:
    scene = make_scene(FRUIT)
    reply = json.dumps({"trajectory_steps_meters": {"arm 1": [FRUIT[0]], "Arm_4": [FRUIT[3]], "Arm_5": [FRUIT[1]]}})
    s = score_reply(scene, reply, _robot())
    assert s.n_pred == 2 and s.dropped_arms == 1  # Arm_5 is outside 1..4


def test_paired_comparisons_pair_samples_of_one_layout() -> None:
    from harvestbench.data.samples import Sample
    from harvestbench.records import Record
    from harvestbench.report.compact import rows_of
    from harvestbench.report.paired import paired_rows

    scene = make_scene(FRUIT)
    good = score_plan(scene, _plan([FRUIT[0]], [FRUIT[1]], [FRUIT[2]], [FRUIT[3]]), _robot()).to_record()
    empty = score_plan(scene, _plan([], [], [], []), _robot()).to_record()
    recs = []
    for variant, rows, metrics in (("V1", 1, empty), ("V1", 2, good), ("V2", 1, empty), ("V2", 2, good)):
        s = Sample.of("d", "", "hand", "<5", "m", "model", variant, "none", "none", 4, 0, rows)
        recs.append(Record.model_validate({"key": s.key, "sample": s.to_json(), "status": "done", "metrics": metrics}))
    (row,) = paired_rows(rows_of(recs))
    # each V2 sample against the V1 sample of its own layout: no difference (mixing layouts would give one)
    assert row.n_pairs == 2 and row.diffs["harvested@0.25"].value == 0.0
