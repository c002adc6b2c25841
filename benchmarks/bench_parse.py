"""Parse + score of generated and pathological replies, on one core.

Target: every reply up to the 2,000,000-character cap parses and scores in under 1 s, with no
exception, finite metrics, strict JSON (json.dumps(..., allow_nan=False)) for the record, the
docs/spec.md section 6 object and the parsed plan, and harvested@0.25 <= @0.5 <= @1.0.

Generated replies are plans in the paper's schema with bad numbers (1e308, NaN, strings,
booleans, 310- and 5000-digit integers), bad arm keys, nested junk, schedules, broken syntax
(trailing commas, single quotes, truncated tails), prose and fences around them; one in 500 is
a long plan (up to the cap). The named pathological cases are timed on their own.

Run: .venv/bin/python benchmarks/bench_parse.py [N]     (N generated replies, default 100,000)
"""

from __future__ import annotations

import json
import math
import random
import statistics
import sys
import time
from collections import Counter
from collections.abc import Callable

from _common import pin_one_core
from harvestbench.metrics import SceneScore, score_plan
from harvestbench.plan import MAX_REPLY_CHARS, parse_reply
from harvestbench.robot import RobotConfig
from harvestbench.scene import Scene

LIMIT_S = 1.0

BAD_NUMBERS = [
    "1e308", "-1e308", "1e400", "NaN", "Infinity", "-Infinity", "1000.5", "-4000", '"1.0"', "true", "null",
    "9" * 310, "-" + "9" * 330, "9" * 5000, "[]", "{}", '"x"', "1e-400", "0x10", ".5", "01",
]  # fmt: skip
BAD_KEYS = [
    "arm 2", "ARM-3", "arm1", "Arm_-2", "Arm_1.5", "arm 1 2", "Arm_0", "Arm_99", "Arm__1", "Arm_٣", "foo", "",
    "Arm_" + "9" * 5000, "arm_01", " arm_2 ",
]  # fmt: skip


def make_scene(n_fruit: int, seed: int = 0) -> Scene:
    rng = random.Random(seed)
    fruits = []
    for i in range(n_fruit):
        c = (rng.uniform(-1.0, 1.0), rng.uniform(2.5, 3.5), rng.uniform(-0.7, 0.7))
        u, v = 600 * c[0] / c[1] + 320, -600 * c[2] / c[1] + 240
        fruits.append({"id": f"f{i}", "center": c, "bbox": [u - 8, v - 8, u + 8, v + 8], "detach_time_s": 1.0 + i % 3})
    return Scene.model_validate(
        {
            "schema": "harvestbench.scene/1",
            "id": f"bench-{n_fruit}",
            "crop": "apple",
            "fruits": fruits,
            "camera": {"fx": 600.0, "fy": 600.0, "cx": 320.0, "cy": 240.0, "width": 640, "height": 480},
        }
    )


def _number(rng: random.Random, scene: Scene) -> str:
    r = rng.random()
    if r < 0.15:
        return rng.choice(BAD_NUMBERS)
    c = rng.choice(scene.centers)
    return repr(round(c[rng.randrange(3)] + rng.gauss(0, 0.2), 3))


def _waypoint(rng: random.Random, scene: Scene) -> str:
    r = rng.random()
    if r < 0.8:
        c = rng.choice(scene.centers)
        xs = [repr(round(v + rng.gauss(0, 0.15), 3)) for v in c]
        if rng.random() < 0.2:
            xs[rng.randrange(3)] = rng.choice(BAD_NUMBERS)
        return "[" + ", ".join(xs) + "]"
    if r < 0.9:
        return "[" + ", ".join(_number(rng, scene) for _ in range(rng.randrange(6))) + "]"
    return rng.choice([_number(rng, scene), '{"x": 1, "y": 3, "z": 0}', "[[0, 3, 0]]"])


def generated_reply(rng: random.Random, scene: Scene, arms: int, long: bool = False) -> str:
    keys = [f"Arm_{k}" for k in range(1, arms + 1)]
    if rng.random() < 0.3:
        keys.append(rng.choice(BAD_KEYS))
    if rng.random() < 0.1:
        keys.append(f"Arm_{rng.randrange(1, arms + 1)}")  # a repeated arm
    per_arm = (MAX_REPLY_CHARS // 18 // len(keys)) if long else max(1, len(scene.fruits) // arms + 1)
    steps = {}
    for k in keys:
        if rng.random() < 0.05:
            steps[k] = rng.choice(["null", '"none"', "3", "{}", "[[[[[[[[[[]]]]]]]]]]"])
        else:
            n = rng.randrange(per_arm + 1) if not long else per_arm
            steps[k] = "[" + ", ".join(_waypoint(rng, scene) for _ in range(n)) + "]"
    parts = ['"trajectory_steps_meters": {' + ", ".join(f"{json.dumps(k)}: {v}" for k, v in steps.items()) + "}"]
    if rng.random() < 0.3:
        sched = {
            k: "[" + ", ".join(rng.choice(["0.5", "1e300", "-1", "2.0", "NaN", '"3"']) for _ in range(3)) + "]"
            for k in keys
        }
        parts.append('"schedule": {' + ", ".join(f"{json.dumps(k)}: {v}" for k, v in sched.items()) + "}")
    if rng.random() < 0.5:
        parts.append('"workspace_metadata": {"num_arms": ' + _number(rng, scene) + ', "detected_width_m": 1.2}')
    parts.append('"reasoning": ' + json.dumps("split by x " * rng.randrange(5)))
    rng.shuffle(parts)
    body = "{" + ", ".join(parts) + "}"
    if rng.random() < 0.2:
        body = body.replace("]", "],", rng.randrange(4))
    if rng.random() < 0.1:
        body = body.replace('"', "'")
    if rng.random() < 0.15:
        body = body[: rng.randrange(len(body) + 1)]
    prefix = rng.choice(["", "", "Here is the plan:\n```json\n", "{" * 50, "[" * 40, '{"a": ' * 20, "{x} "])
    suffix = rng.choice(["", "", "\n```", "}" * 30, "{" * 200, " [1, 2, 3"])
    return prefix + body + suffix


def pathological_cases() -> dict[str, str]:
    valid_wp = ", ".join(["[0.1, 2.9, -0.3]"] * 120_000)
    return {
        "'{' x 2,000,000": "{" * 2_000_000,
        "'{' x 100,000": "{" * 100_000,
        "'[' x 2,000,000": "[" * 2_000_000,
        "64 unclosed number arrays (2 M chars)": ('{"a": [' + "1.5," * 7800) * 64,
        "64 unclosed plans of number arrays": "".join(
            '{"trajectory_steps_meters": {"Arm_1": [' + ",".join(["1"] * 15_000) for _ in range(64)
        )[:MAX_REPLY_CHARS],
        "64 unclosed number arrays and a trailing comma": ('{"a": [' + "1.5," * 7800) * 64 + "[1,]",
        "310-digit integer in a waypoint": '{"trajectory_steps_meters": {"Arm_1": [[0.1, 2.9, -0.3], ['
        + "9" * 310
        + ", 2, 3]]}}",
        "5000-digit integer, broken JSON": '{"trajectory_steps_meters": {"Arm_1": [[0.1, 2.9, -0.3], ['
        + "9" * 5000
        + ", 2, 3],]}}",
        "1e308 waypoints": '{"trajectory_steps_meters": {"Arm_1": '
        + json.dumps([[1e308, 1e308, -1e308]] * 1000)
        + "}}",
        "'\"' x 2,000,000": "{" + '"' * 2_000_000,
        "'\"}{\"' x 500,000": '{"a":"' + '"}{"' * 500_000,
        "'{a\"' x 666,666": '{a"' * 666_666,
        "unquoted keys 'a:1,' x 500,000": "{" + "a:1," * 500_000,
        "words 'true false null' x 125,000": "{" + "true false null " * 125_000,
        "valid plan at the cap (120,000 waypoints)": '{"trajectory_steps_meters": {"Arm_1": [' + valid_wp + "]}}",
        "valid plan, 10,000 waypoints, 3 arms": json.dumps(
            {"trajectory_steps_meters": {f"Arm_{k}": [[0.1 * k, 2.9, -0.3]] * 3400 for k in (1, 2, 3)}}
        ),
        "broken plan, 1.9 M chars (trailing commas)": '{"trajectory_steps_meters": {"Arm_1": ['
        + "[0.1, 2.9, -0.3]," * 110_000
        + "],}}",
        "reply over the cap": json.dumps({"trajectory_steps_meters": {"Arm_1": [[0.1, 2.9, -0.3]]}})
        + " " * MAX_REPLY_CHARS,
    }


class Failure(Exception):
    pass


def check(scene: Scene, reply: str, robot: RobotConfig) -> tuple[float, SceneScore]:
    """Time of parse + score; raises Failure when an invariant does not hold."""
    t0 = time.perf_counter()
    parsed = parse_reply(reply, robot.num_arms)
    score = score_plan(scene, parsed, robot)
    dt = time.perf_counter() - t0
    values = [score.trajectory_distance_m, score.makespan_s, score.detection_ratio, *score.harvested_ratio.values()]
    if not all(math.isfinite(v) for v in values):
        raise Failure(f"non-finite metric: {values}")
    h = score.harvested_ratio
    if not h[0.25] <= h[0.5] <= h[1.0]:
        raise Failure(f"harvested not monotone: {h}")
    json.dumps(score.to_record(), allow_nan=False)
    json.dumps(score.to_score_json(), allow_nan=False)
    json.dumps(parsed.plan.to_json(), allow_nan=False)
    return dt, score


def run(n: int, seed: int = 0, log: Callable[[str], None] = print) -> dict[str, object]:
    where = pin_one_core()
    rng = random.Random(seed)
    scenes = [make_scene(k, seed + k) for k in (4, 10, 16)]
    robots = {m: RobotConfig.uniform(m) for m in (1, 2, 3, 4, 6)}
    for warm in ('{"trajectory_steps_meters": {"Arm_1": [[0, 3, 0],]}}', "{" * 60_000):  # imports, first calls
        check(scenes[0], warm, robots[3])
    times: list[float] = []
    exceptions = 0
    statuses: Counter[str] = Counter()
    worst = (0.0, "")
    t_all = time.perf_counter()
    for i in range(n):
        scene = rng.choice(scenes)
        arms = rng.choice(list(robots))
        reply = generated_reply(rng, scene, arms, long=(i % 500 == 499))
        try:
            dt, score = check(scene, reply, robots[arms])
        except Exception as exc:  # counted: the target is zero
            exceptions += 1
            log(f"  exception on reply {i}: {type(exc).__name__}: {exc}"[:300])
            continue
        statuses[score.parse_status] += 1
        times.append(dt)
        if dt > worst[0]:
            worst = (dt, f"reply {i} ({len(reply)} chars, {score.parse_status})")
    wall = time.perf_counter() - t_all
    times.sort()
    log(f"bench_parse, {where}")
    log(f"  {n} generated replies in {wall:.1f} s: {exceptions} exceptions; statuses {dict(sorted(statuses.items()))}")
    log(
        f"  per reply (parse + score): median {statistics.median(times) * 1e3:.2f} ms, "
        f"p99 {times[int(0.99 * (len(times) - 1))] * 1e3:.2f} ms, worst {worst[0] * 1e3:.1f} ms: {worst[1]}"
    )
    patho: dict[str, float] = {}
    patho_exc = 0
    for name, reply in pathological_cases().items():
        best_worst = 0.0
        status = "?"
        for _ in range(3):
            try:
                dt, score = check(scenes[2], reply, robots[3])
            except Exception as exc:
                patho_exc += 1
                log(f"  exception on {name}: {type(exc).__name__}: {exc}"[:300])
                break
            best_worst = max(best_worst, dt)
            status = f"{score.parse_status}, {score.n_pred} waypoints kept"
        patho[name] = best_worst
        log(f"  {name:45s} {len(reply):>9,d} chars  worst of 3 {best_worst * 1e3:7.1f} ms  ({status})")
    worst_all = max([worst[0], *patho.values()])
    ok = exceptions == 0 and patho_exc == 0 and worst_all < LIMIT_S
    log(f"  worst time per reply over everything: {worst_all * 1e3:.0f} ms (limit {LIMIT_S * 1e3:.0f} ms): "
        f"{'PASS' if ok else 'FAIL'}")  # fmt: skip
    return {
        "replies": n,
        "exceptions": exceptions + patho_exc,
        "median_s": statistics.median(times),
        "worst_s": worst_all,
        "pathological_s": patho,
        "pass": ok,
    }


def main(n: int = 100_000) -> dict[str, object]:
    return run(n)


if __name__ == "__main__":
    main(int(sys.argv[1]) if len(sys.argv) > 1 else 100_000)
