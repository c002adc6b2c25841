"""Scoring speed (parse + verify + metrics, timed check included) on one core.

Target: at least 5,000 scene-scores/s for 10-fruit, 3-arm plans (issue 25; was 2,000). Also
the rate of a score plus its failure breakdown (`failures.breakdown`), which a run pays for
every record (`experiments.work.scored_fields`). Also reports how the rate
scales with fruit count and arm count, as a ratio to the 10-fruit, 3-arm rate measured in
the same run.

Run: .venv/bin/python benchmarks/bench_scoring.py
"""

from __future__ import annotations

import itertools
import json
import random

from _common import best_rate, pin_one_core
from harvestbench.failures import breakdown
from harvestbench.metrics import score_plan, score_reply
from harvestbench.plan import parse_reply
from harvestbench.robot import RobotConfig
from harvestbench.scene import Scene
from harvestbench.scene_geometry import CACHED_SCENES

TARGET = 5000.0


def _case(n_fruit: int, arms: int, seed: int = 0) -> tuple[Scene, str, RobotConfig]:
    rng = random.Random(seed)
    fruits = []
    for i in range(n_fruit):
        c = (rng.uniform(-1.0, 1.0), rng.uniform(2.5, 3.5), rng.uniform(-0.7, 0.7))
        u, v = 600 * c[0] / c[1] + 320, -600 * c[2] / c[1] + 240
        fruits.append({"id": f"f{i}", "center": c, "bbox": [u - 8, v - 8, u + 8, v + 8]})
    scene = Scene.model_validate(
        {
            "schema": "harvestbench.scene/1",
            "id": "bench",
            "crop": "apple",
            "fruits": fruits,
            "camera": {"fx": 600, "fy": 600, "cx": 320, "cy": 240, "width": 640, "height": 480},
        }
    )
    # A model-like plan: noisy waypoints, X-sorted into contiguous blocks per arm.
    pts = sorted(
        ([c[0] + rng.gauss(0, 0.05), c[1] + rng.gauss(0, 0.3), c[2] + rng.gauss(0, 0.05)] for c in scene.centers),
        key=lambda p: p[0],
    )
    steps = {f"Arm_{k + 1}": pts[k * len(pts) // arms : (k + 1) * len(pts) // arms] for k in range(arms)}
    reply = "```json\n" + json.dumps({"trajectory_steps_meters": steps, "reasoning": "x split"}) + "\n```"
    return scene, reply, RobotConfig.uniform(arms)


def main() -> dict[str, float]:
    where = pin_one_core()
    scene, reply, robot = _case(10, 3)
    base = best_rate(lambda: score_reply(scene, reply, robot), 400)
    parse_only = best_rate(lambda: parse_reply(reply, 3), 2000)

    def with_breakdown() -> None:
        parsed = parse_reply(reply, 3)
        score_plan(scene, parsed, robot)
        breakdown(scene, parsed.plan, robot)

    both = best_rate(with_breakdown, 300)
    # A run scores each scene once per model, variant and repeat; the first score of a scene also
    # computes its plan-independent geometry (`scene_geometry`). Distinct scene objects, more than
    # the geometry cache holds, give that cold rate.
    cold_scenes = [scene.model_copy() for _ in range(4 * CACHED_SCENES)]
    cold_iter = itertools.cycle(cold_scenes)
    cold = best_rate(lambda: score_reply(next(cold_iter), reply, robot), len(cold_scenes))
    print(f"scoring, {where}")
    print(
        f"  10 fruit x 3 arms : {base:7.0f} scene-scores/s ({base / TARGET:.2f}x the 5,000/s target);"
        f" with the failure breakdown {both:7.0f}/s; parse alone {parse_only:7.0f}/s;"
        f" first score of a scene {cold:7.0f}/s"
    )
    out = {"base_per_s": base, "breakdown_per_s": both, "parse_per_s": parse_only, "cold_per_s": cold}
    print("  rate relative to 10 x 3 (higher is faster):")
    print("    fruit \\ arms " + "".join(f"{m:>8d}" for m in (1, 2, 3, 4, 6)))
    for n in (5, 10, 20, 40):
        cells = []
        for m in (1, 2, 3, 4, 6):
            s, r, rb = _case(n, m, seed=n * 10 + m)
            rate = best_rate(lambda s=s, r=r, rb=rb: score_reply(s, r, rb), 150, repeats=3)
            out[f"{n}x{m}"] = rate
            cells.append(f"{rate / base:8.2f}")
        print(f"    {n:>13d} " + "".join(cells))
    return out


if __name__ == "__main__":
    main()
