import json

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from harvestbench.plan import (
    MAX_PLAN_WAYPOINTS,
    MAX_REPLY_CHARS,
    PARSE_STATUSES,
    Plan,
    arm_index,
    parse_reply,
    repair_window,
)

GOOD = {
    "workspace_metadata": {"detected_width_m": 1.2, "num_arms": 3},
    "picking_order": {"Arm_1": ["apple_1"], "Arm_2": [], "Arm_3": []},
    "trajectory_steps_meters": {
        "Arm_1": [[0.1, 2.9, -0.3]],
        "Arm_2": [[0.4, 3.0, 0.1], [0.5, 3.1, 0.2]],
        "Arm_3": [],
    },
    "reasoning": "x split",
}


def test_plain_json_is_ok() -> None:
    r = parse_reply(json.dumps(GOOD), 3)
    assert r.status == "ok"
    assert r.plan.waypoints == (((0.1, 2.9, -0.3),), ((0.4, 3.0, 0.1), (0.5, 3.1, 0.2)), ())
    assert r.plan.reasoning == "x split"
    assert (r.dropped_waypoints, r.dropped_arms) == (0, 0)


def test_fenced_with_prose_is_ok() -> None:
    text = "Sure! Here is the plan:\n```json\n" + json.dumps(GOOD, indent=2) + "\n```\nHope it helps {x}."
    r = parse_reply(text, 3)
    assert r.status == "ok" and r.n_valid == 3


def test_first_object_without_plan_is_skipped_for_the_plan() -> None:
    text = 'Scale: {"fruit_m": 0.08}. Plan: ' + json.dumps(GOOD)
    r = parse_reply(text, 3)
    assert r.status == "ok" and r.n_valid == 3


@pytest.mark.parametrize(
    "text",
    [
        '{"trajectory_steps_meters": {"Arm_1": [[0.1, 2.9, -0.3],], "Arm_2": [],},}',
        "{'trajectory_steps_meters': {'Arm_1': [[0.1, 2.9, -0.3]]}}",
        '{"trajectory_steps_meters": {// left arm\n"Arm_1": [[0.1, 2.9, -0.3]]}}',
        '```json\n{"trajectory_steps_meters": {"Arm_1": [[0.1, 2.9, -0.3]], "Arm_2": [[0.5, 3.0',
    ],
)
def test_common_breakage_is_repaired(text: str) -> None:
    r = parse_reply(text, 2)
    assert r.status == "repaired"
    assert r.plan.waypoints[0] == ((0.1, 2.9, -0.3),)


def test_truncated_tail_drops_partial_waypoint() -> None:
    text = '{"trajectory_steps_meters": {"Arm_1": [[0.1, 2.9, -0.3], [0.2, 3.0'
    r = parse_reply(text, 1)
    assert r.status == "repaired"
    assert r.plan.waypoints[0] == ((0.1, 2.9, -0.3),)
    assert r.dropped_waypoints == 1


@pytest.mark.parametrize("key", ["Arm_2", "arm 2", "ARM-2", "arm2", "Arm_02", " arm_2 "])
def test_arm_keys_match_insensitively(key: str) -> None:
    assert arm_index(key) == 2
    r = parse_reply(json.dumps({"trajectory_steps_meters": {key: [[1, 3, 0]]}}), 2)
    assert r.plan.waypoints == ((), ((1.0, 3.0, 0.0),))


def test_invalid_items_are_dropped_and_counted() -> None:
    steps = {
        "Arm_1": [
            [0.1, 2.9, -0.3],
            [True, 2.0, 0.0],
            ["0.1", 2, 3],
            [1, 2],
            [1, 2, 3, 4],
            [1, 2, float("inf")],
            {"x": 1},
            [0, 3, 0],
        ],
        "Arm_4": [[0, 3, 0]],
        "Arm_0": [],
        "Arm_2": "not a list",
        "gripper": [[0, 3, 0]],
    }
    text = json.dumps({"trajectory_steps_meters": steps}).replace("Infinity", "1e999")
    r = parse_reply(text, 3)
    assert r.status == "ok"
    assert r.plan.waypoints == (((0.1, 2.9, -0.3), (0.0, 3.0, 0.0)), (), ())
    assert r.dropped_waypoints == 6 + 1 + 1  # bad items of Arm_1, Arm_4's and gripper's waypoint
    assert r.dropped_arms == 4  # Arm_4, Arm_0, Arm_2 (not a list), gripper


@pytest.mark.parametrize(
    "text",
    [
        "",
        "I cannot help with that.",
        "[1, 2, 3]",
        '{"plan": []}',
        '{"trajectory_steps_meters": [[0,3,0]]}',
        "{{{{",
        '"trajectory_steps_meters"',
    ],
)
def test_failed_parses(text: str) -> None:
    r = parse_reply(text, 3)
    assert r.status == "failed"
    assert r.plan == Plan.empty(3)
    assert r.error


def test_all_empty_arms_is_ok() -> None:
    r = parse_reply('{"trajectory_steps_meters": {"Arm_1": [], "Arm_2": []}}', 2)
    assert r.status == "ok" and r.n_valid == 0


def test_schedule_is_aligned_with_kept_waypoints() -> None:
    obj = {
        "trajectory_steps_meters": {"Arm_1": [[0, 3, 0], "bad", [1, 3, 0]], "Arm_2": [[2, 3, 0]]},
        "schedule": {"Arm_1": [0.0, 1.0, 2.5], "Arm_2": [0.5, 9.0]},
    }
    r = parse_reply(json.dumps(obj), 2)
    assert r.plan.schedule == ((0.0, 2.5), (0.0,))  # Arm_2's mismatched schedule falls back
    assert r.dropped_schedule == 1


def test_plan_json_round_trip() -> None:
    r = parse_reply(json.dumps({**GOOD, "schedule": {"Arm_1": [0.0], "Arm_2": [0.1, 2.0], "Arm_3": []}}), 3)
    again = parse_reply(json.dumps(r.plan.to_json()), 3)
    assert again.plan.waypoints == r.plan.waypoints
    assert again.plan.schedule == r.plan.schedule


@settings(max_examples=300, deadline=None)
@given(st.text(max_size=400))
def test_parsing_never_raises_on_text(text: str) -> None:
    r = parse_reply(text, 3)
    assert r.status in PARSE_STATUSES
    assert len(r.plan.waypoints) == 3


json_values = st.recursive(
    st.none() | st.booleans() | st.floats() | st.integers() | st.text(max_size=8),
    lambda kids: st.lists(kids, max_size=5) | st.dictionaries(st.text(max_size=8), kids, max_size=5),
    max_leaves=30,
)


@settings(max_examples=300, deadline=None)
@given(json_values, st.integers(1, 6))
def test_parsing_never_raises_on_json(value: object, arms: int) -> None:
    for obj in (
        value,
        {"trajectory_steps_meters": value},
        {"trajectory_steps_meters": {"Arm_1": value}},
    ):
        r = parse_reply(json.dumps(obj), arms)
        assert r.status in PARSE_STATUSES


@settings(max_examples=200, deadline=None)
@given(st.integers(0, 400))
def test_parsing_never_raises_on_truncated_replies(cut: int) -> None:
    text = "```json\n" + json.dumps(GOOD, indent=1)
    r = parse_reply(text[:cut], 3)
    assert r.status in PARSE_STATUSES
    assert r.n_valid <= 3


@pytest.mark.parametrize("key", ["Arm_-2", "Arm_1.5", "arm 1 2", "Arm__2", "arm", "Arm_x", "Arm_٢", "arm2b", "Arm_+2"])
def test_keys_that_are_not_a_plain_positive_integer_are_not_arms(key: str) -> None:
    assert arm_index(key) is None
    r = parse_reply(json.dumps({"trajectory_steps_meters": {key: [[1, 3, 0]], "Arm_1": [[0, 3, 0]]}}), 20)
    assert r.status == "ok"
    assert r.plan.waypoints[0] == ((0.0, 3.0, 0.0),)
    assert r.n_valid == 1 and r.dropped_arms == 1 and r.dropped_waypoints == 1


def test_a_huge_integer_drops_only_its_waypoint() -> None:
    for digits in (310, 5000):
        big = "9" * digits
        for tail in ("]}}", "],}}"):  # strict and repaired
            text = '{"trajectory_steps_meters": {"Arm_1": [[0.1, 2.9, -0.3], [' + big + ", 2, 3], [0.2, 3, 0]" + tail
            r = parse_reply(text, 1)
            assert r.status in ("ok", "repaired")
            assert r.plan.waypoints[0] == ((0.1, 2.9, -0.3), (0.2, 3.0, 0.0))
            assert r.dropped_waypoints == 1


@pytest.mark.parametrize("bad", ["1e308", "-1e308", "1000.001", "-2000", "NaN", "Infinity", "1e400", '"1"', "true"])
def test_coordinates_beyond_1000_m_or_not_finite_are_dropped(bad: str) -> None:
    text = '{"trajectory_steps_meters": {"Arm_1": [[0, 3, 0], [' + bad + ", 3, 0], [1000, -1000, 0]]}}"
    r = parse_reply(text, 1)
    assert r.plan.waypoints[0] == ((0.0, 3.0, 0.0), (1000.0, -1000.0, 0.0))
    assert r.dropped_waypoints == 1


def test_reply_over_the_cap_is_truncated_not_repaired() -> None:
    plan = json.dumps({"trajectory_steps_meters": {"Arm_1": [[0, 3, 0]]}})
    r = parse_reply(plan + " " * MAX_REPLY_CHARS, 1)
    assert r.status == "truncated" and r.n_valid == 1
    cut = '{"trajectory_steps_meters": {"Arm_1": [[0, 3, 0], [1, 3, 0]' + ", [1, 3, 0]" * (MAX_REPLY_CHARS // 11)
    r = parse_reply(cut, 1)
    assert r.status == "truncated" and r.n_valid >= 2
    assert parse_reply("no json" * MAX_REPLY_CHARS, 1).status == "failed"


def test_plan_entries_are_read_up_to_the_per_arm_share() -> None:
    n = MAX_PLAN_WAYPOINTS  # two arms: each gets half
    r = parse_reply(json.dumps({"trajectory_steps_meters": {"Arm_1": [[0, 3, 0]] * n, "Arm_2": [[1, 3, 0]]}}), 2)
    assert len(r.plan.waypoints[0]) == n // 2 and len(r.plan.waypoints[1]) == 1
    assert r.dropped_waypoints == n - n // 2


def test_repair_window_is_bounded_in_length_and_depth() -> None:
    assert repair_window("x" * 10) == ""
    assert len(repair_window("{" * 2_000_000)) == 32
    deep = '{"trajectory_steps_meters": {"Arm_1": [[0, 3, 0]' + "[" * 100_000
    w = repair_window(deep)
    assert w.startswith('{"trajectory_steps_meters"') and w.count("[") <= 32
    assert parse_reply(deep, 1).plan.waypoints[0][0] == (0.0, 3.0, 0.0)


@pytest.mark.parametrize(
    "text",
    ["{" * 2_000_000, "{" * 100_000, "[" * 2_000_000, ('{"a": [' + "1.5," * 7800) * 64, '{"a":' + '[{"a":' * 300_000],
)
def test_pathological_nesting_fails_cleanly(text: str) -> None:
    r = parse_reply(text, 3)
    assert r.status in ("failed", "repaired") and r.n_valid == 0


def test_metadata_is_strict_json() -> None:
    text = '{"workspace_metadata": {"w": NaN, "n": ' + "9" * 400 + '}, "picking_order": {"Arm_1": [Infinity]},'
    text += '"trajectory_steps_meters": {"Arm_1": [[0, 3, 0]]}}'
    r = parse_reply(text, 1)
    assert r.status == "ok"
    json.dumps(r.plan.to_json(), allow_nan=False)
    assert r.plan.workspace_metadata == {"w": None, "n": None}


def test_schedule_starts_beyond_the_bound_are_unusable() -> None:
    obj = {"trajectory_steps_meters": {"Arm_1": [[0, 3, 0]]}, "schedule": {"Arm_1": [1e300]}}
    r = parse_reply(json.dumps(obj), 1)
    assert r.plan.schedule == ((0.0,),) and r.dropped_schedule == 1


def test_long_truncated_or_trailing_comma_plans_keep_their_waypoints() -> None:
    wps = [[round(0.001 * i, 3), 3.0, 0.0] for i in range(4000)]  # about 70k characters
    text = json.dumps({"trajectory_steps_meters": {"Arm_1": wps, "Arm_2": wps}, "reasoning": "long"})
    assert len(text) > 100_000
    cut = parse_reply(text[: len(text) - 30_000], 2)
    assert cut.status == "repaired"
    assert cut.plan.waypoints[0] == tuple(tuple(p) for p in wps)
    assert 0 < len(cut.plan.waypoints[1]) < 4000
    commas = parse_reply("```json\n" + text.replace("]]", "],]") + "\n```", 2)
    assert commas.status == "repaired" and commas.n_valid == 8000
    huge = text.replace("[0.0, 3.0, 0.0]", "[" + "9" * 5000 + ", 3.0, 0.0]", 1)
    r = parse_reply(huge[:-20], 2)  # one 5000-digit integer and a cut tail
    assert r.status == "repaired" and r.dropped_waypoints == 1
    assert r.plan.waypoints[0] == tuple(tuple(p) for p in wps[1:]) and len(r.plan.waypoints[1]) >= 3990
