"""Property tests of the reply parser and the scorer on generated replies: plans in the paper's
schema with bad numbers, huge integers, 1e308, bad arm keys, nested junk, truncation and
pathological nesting. Parsing and scoring never raise, every metric is finite, every output is
strict JSON, harvested@0.25 <= @0.5 <= @1.0. (Times are in benchmarks/bench_parse.py.)"""

from __future__ import annotations

import json
import math
from pathlib import Path

from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from conftest import make_scene
from harvestbench.metrics import aggregate, score_reply
from harvestbench.plan import MAX_COORD_M, PARSE_STATUSES, parse_reply
from harvestbench.robot import RobotConfig

SCENE = make_scene(
    [[-0.4, 2.8, 0.1], [-0.1, 3.0, -0.2], [0.2, 3.1, 0.3], [0.5, 2.9, 0.0]],
    bboxes=[None, [300, 240, 330, 270], None, [400, 230, 420, 250]],
    detach=[1.0, 1.5, None, 0.5],
)

# Number tokens as raw JSON text, good and bad.
good_numbers = st.floats(-2.0, 4.0, allow_nan=False).map(lambda f: repr(round(f, 3)))
bad_numbers = st.sampled_from(
    [
        "1e308", "-1e308", "1e400", "NaN", "Infinity", "-Infinity", "1000.5", "-4000", '"1.0"', "true", "null",
        "9" * 310, "-" + "9" * 330, "9" * 5000, "[]", "{}", '"x"', "1e-400", "0x10", "1_000", ".5", "01",
    ]
)  # fmt: skip
numbers = st.one_of(good_numbers, good_numbers, bad_numbers)
waypoints = st.one_of(
    st.lists(numbers, min_size=3, max_size=3).map(lambda xs: "[" + ", ".join(xs) + "]"),
    st.lists(numbers, min_size=0, max_size=5).map(lambda xs: "[" + ", ".join(xs) + "]"),
    numbers,
    st.just('{"x": 1, "y": 3, "z": 0}'),
)
arm_keys = st.one_of(
    st.integers(1, 4).map(lambda k: f"Arm_{k}"),
    st.sampled_from(
        ["arm 2", "ARM-3", "arm1", "Arm_-2", "Arm_1.5", "arm 1 2", "Arm_0", "Arm_99", "Arm__1", "Arm_٣", "foo", "",
         "Arm_" + "9" * 5000, "arm_01", " arm_2 "]
    ),
)  # fmt: skip
arm_entries = st.one_of(
    st.lists(waypoints, max_size=6).map(lambda ws: "[" + ", ".join(ws) + "]"),
    st.sampled_from(["null", '"none"', "3", "{}", "[[[[[[[[[[]]]]]]]]]]"]),
)
schedules = st.lists(st.one_of(good_numbers, bad_numbers, st.just("1e300")), max_size=6).map(
    lambda xs: "[" + ", ".join(xs) + "]"
)


@st.composite
def replies(draw: st.DrawFn) -> str:
    arms = draw(st.dictionaries(arm_keys, arm_entries, max_size=5))
    steps = "{" + ", ".join(f"{json.dumps(k)}: {v}" for k, v in arms.items()) + "}"
    parts = [f'"trajectory_steps_meters": {steps}']
    if draw(st.booleans()):
        sched = draw(st.dictionaries(arm_keys, schedules, max_size=4))
        parts.append('"schedule": {' + ", ".join(f"{json.dumps(k)}: {v}" for k, v in sched.items()) + "}")
    if draw(st.booleans()):
        parts.append('"workspace_metadata": {"num_arms": ' + draw(numbers) + ', "w": ' + draw(numbers) + "}")
    if draw(st.booleans()):
        parts.append('"picking_order": {"Arm_1": [' + draw(numbers) + "]}")
    parts.append('"reasoning": ' + json.dumps(draw(st.text(max_size=30))))
    order = draw(st.permutations(parts))
    body = "{" + ", ".join(order) + "}"
    # Breakage the repair step handles, and junk it must survive.
    if draw(st.booleans()):
        body = body.replace("]", "],", draw(st.integers(0, 3)))  # trailing commas
    if draw(st.integers(0, 5)) == 0:
        body = body.replace('"', "'")
    if draw(st.booleans()):
        body = body[: draw(st.integers(0, len(body)))]  # a truncated tail
    prefix = draw(st.sampled_from(["", "Here is the plan:\n```json\n", "{" * 50, "[" * 40, '{"a": ' * 20, "{x} "]))
    suffix = draw(st.sampled_from(["", "\n```", "}" * 30, "{" * 200, " [1, 2, 3"]))
    return prefix + body + suffix


@st.composite
def pathological(draw: st.DrawFn) -> str:
    n = draw(st.integers(1, 300_000))
    kind = draw(st.sampled_from(["{", "[", '{"a":', '[{"a":[', '"', "'", "/*", "{a:", "[1,"]))
    head = draw(st.sampled_from(["", '{"trajectory_steps_meters": {"Arm_1": [[0.1, 2.9, 0.0]], "Arm_2": [']))
    return head + kind * (n // len(kind) + 1)


def _check(reply: str, arms: int) -> None:
    robot = RobotConfig.uniform(arms)
    parsed = parse_reply(reply, arms)
    assert parsed.status in PARSE_STATUSES
    for p in parsed.plan.all_waypoints:
        assert all(math.isfinite(c) and abs(c) <= MAX_COORD_M for c in p)
    score = score_reply(SCENE, reply, robot)
    assert score.parse_status == parsed.status
    assert score.n_pred == parsed.n_valid
    rec = score.to_record()
    json.dumps(rec, allow_nan=False)
    json.dumps(score.to_score_json(), allow_nan=False)
    json.dumps(parsed.plan.to_json(), allow_nan=False)
    for v in (score.trajectory_distance_m, score.makespan_s, score.detection_ratio):
        assert math.isfinite(v) and v >= 0
    h = score.harvested_ratio
    assert 0 <= h[0.25] <= h[0.5] <= h[1.0] <= 1
    assert 0 <= score.detection_ratio <= 1
    json.dumps(aggregate([score, score], n_boot=20).to_json(), allow_nan=False)


@settings(max_examples=150, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(replies(), st.integers(1, 4))
def test_generated_replies_parse_and_score_cleanly(reply: str, arms: int) -> None:
    _check(reply, arms)


@settings(max_examples=25, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(pathological(), st.integers(1, 3))
def test_pathological_nesting_parses_and_scores_cleanly(reply: str, arms: int) -> None:
    _check(reply, arms)


def test_one_bad_waypoint_never_loses_the_others() -> None:
    good = "[0.1, 2.9, 0.0]"
    for bad in (
        "[" + "9" * 310 + ", 2, 3]",
        "[1e308, 2, 3]",
        "[NaN, 2, 3]",
        '["1", 2, 3]',
        "[" + "9" * 5000 + ", 1, 1]",
    ):
        for tail in ("]}}", "],}}", "]"):
            reply = '{"trajectory_steps_meters": {"Arm_1": [' + good + ", " + bad + ", " + good + tail
            parsed = parse_reply(reply, 1)
            assert parsed.n_valid == 2 and parsed.dropped_waypoints == 1, (bad, tail, parsed)


def test_score_command_prints_strict_json_for_pathological_replies(synth_dir: Path, tmp_path: Path) -> None:
    from typer.testing import CliRunner

    from harvestbench.cli import app

    runner = CliRunner()
    reply = tmp_path / "reply.txt"
    for text in (
        '{"trajectory_steps_meters": {"Arm_1": [[1e308, 1e308, 1e308], [0.1, 3, 0]], "Arm_-2": [[0, 3, 0]]}}',
        '{"trajectory_steps_meters": {"Arm_1": [[' + "9" * 400 + ", 3, 0], [0.1, 3, 0]]}}",
        "{" * 2_000_000,
        '{"trajectory_steps_meters": {"Arm_1": [[0.1, 3, 0]]}}' + " " * 2_000_000,
    ):
        reply.write_text(text, encoding="utf-8")
        res = runner.invoke(app, ["score", str(synth_dir / "apple-1"), str(reply), "--arms", "3", "--json"])
        assert res.exit_code == 0, res.output
        out = json.loads(res.stdout, parse_constant=lambda c: (_ for _ in ()).throw(ValueError(c)))
        assert math.isfinite(out["trajectory_distance_m"]) and math.isfinite(out["makespan_s"])
        assert out["parse_status"] in PARSE_STATUSES
    assert out["parse_status"] == "truncated"
