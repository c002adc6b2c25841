"""The scorer's fast paths give the results of the plain ones, and perception's one-off warm-up is not timed."""

from __future__ import annotations

import gc
import json
import subprocess
import sys
import weakref
from pathlib import Path

import numpy as np
import pytest

from harvestbench.metrics import matching_size, max_matching, score_plan
from harvestbench.plan import Plan
from harvestbench.robot import AxisLimits, RobotConfig
from harvestbench.scene import Scene
from harvestbench.scene_geometry import CACHED_SCENES
from harvestbench.verify import check_timing, execute


@pytest.mark.parametrize("seed", range(4))
def test_matching_size_equals_the_assignment_with_and_without_a_seed(seed: int) -> None:
    rng = np.random.default_rng(seed)
    for _ in range(300):
        n, m = int(rng.integers(0, 14)), int(rng.integers(1, 9))
        cost = rng.random((n, m)) * 2.0
        loose = cost <= rng.uniform(0.2, 2.0)
        tight = loose & (cost <= rng.uniform(0.0, 1.0))
        want = len(max_matching(tight, cost)[0])
        assert matching_size(tight) == want
        assert matching_size(tight, max_matching(loose, cost)) == want


@pytest.mark.parametrize("seed", range(3))
def test_check_timing_is_executes_makespan_and_conflict(seed: int) -> None:
    rng = np.random.default_rng(seed)
    for _ in range(200):
        arms = int(rng.integers(1, 5))
        robot = RobotConfig.uniform(arms, min_gap_m=float(rng.choice([0.05, 0.1, 0.3])))
        wps = tuple(
            tuple(
                (float(rng.uniform(-1, 1)), float(rng.uniform(2.5, 3.5)), float(rng.uniform(-0.5, 0.5)))
                for _ in range(int(rng.integers(0, 6)))
            )
            for _ in range(arms)
        )
        sched = None if rng.random() < 0.5 else tuple(tuple(float(rng.uniform(0, 5)) for _ in w) for w in wps)
        plan = Plan(arms, wps, sched)
        homes = [(-1.0 + 2.0 * (k + 0.5) / arms, 2.4, 0.0) for k in range(arms)]
        ex = execute(plan, homes, robot, 2.4)
        assert check_timing(plan, homes, robot, 2.4) == (ex.makespan_s, ex.conflict)


@pytest.mark.parametrize("seed", range(3))
def test_check_timing_is_execute_with_own_axis_limits_and_arms_exactly_delta_apart(seed: int) -> None:
    """The scorer traces only neighbours whose X extents come closer than Delta, and inlines the
    move times: on axes of their own speeds, on extents exactly Delta apart (the skip's edge) and
    on two-row arrays it still gives `execute`'s floats."""
    rng = np.random.default_rng(100 + seed)
    for _ in range(200):
        arms = int(rng.integers(2, 5))
        axes = [AxisLimits(float(rng.uniform(0.2, 2.0)), float(rng.uniform(0.5, 4.0))) for _ in range(3)]
        gap = float(rng.choice([0.0, 0.1, 0.25]))
        rows = 2 if arms % 2 == 0 and rng.random() < 0.5 else 1  # an array's rows never interact
        robot = RobotConfig(arms, axes[0], axes[1], axes[2], float(rng.uniform(0, 2)), gap, rows=rows)
        edges = np.cumsum(rng.choice([gap, gap, 0.5 * gap, 0.3], size=arms))
        homes = [(float(edges[k]), 2.4, 0.0) for k in range(arms)]
        wps = tuple(
            tuple(
                (
                    float(edges[k] - gap * rng.random() * 0.5),
                    float(rng.uniform(2.5, 3.5)),
                    float(rng.uniform(-0.5, 0.5)),
                )
                for _ in range(int(rng.integers(0, 4)))
            )
            for k in range(arms)
        )
        plan = Plan(arms, wps)
        ex = execute(plan, homes, robot, 2.4)
        assert check_timing(plan, homes, robot, 2.4) == (ex.makespan_s, ex.conflict)


def test_scene_geometry_is_kept_for_recent_scenes_only_and_never_stale() -> None:
    """Scoring keeps each scene's plan-independent arrays for the last `CACHED_SCENES` scenes:
    older scenes are freed, and a changed copy of a scene is scored from its own fruit."""
    robot = RobotConfig.uniform(2)
    plan = Plan(2, (((-0.5, 3.0, 0.0),), ((0.5, 3.0, 0.0),)))
    refs = []
    for i in range(3 * CACHED_SCENES):
        scene = _scene([(-0.5 + 0.001 * i, 3.0, 0.0), (0.5, 3.0, 0.0)])
        score_plan(scene, plan, robot)
        refs.append(weakref.ref(scene))
    del scene
    gc.collect()
    alive = sum(r() is not None for r in refs)
    assert alive <= CACHED_SCENES
    assert all(r() is not None for r in refs[-CACHED_SCENES:])  # the recent ones are kept (cache hits)
    near = _scene([(-0.5, 3.0, 0.0), (0.5, 3.0, 0.0)])
    assert score_plan(near, plan, robot).n_harvested[0.25] == 2
    far = near.model_copy(
        update={"fruits": tuple(f.model_copy(update={"center": (f.center[0], 3.0, 2.0)}) for f in near.fruits)}
    )
    fresh = _scene([(-0.5, 3.0, 2.0), (0.5, 3.0, 2.0)])
    assert score_plan(far, plan, robot) == score_plan(fresh, plan, robot)
    assert score_plan(far, plan, robot).n_harvested[0.25] == 0


def _scene(centers: list[tuple[float, float, float]]) -> Scene:
    return Scene.model_validate(
        {
            "id": "geo",
            "crop": "apple",
            "fruits": [{"id": f"f{i}", "center": c} for i, c in enumerate(centers)],
            "camera": {"fx": 600, "fy": 600, "cx": 320, "cy": 240, "width": 640, "height": 480},
        }
    )


_FIRST_SCENES = """
import json, sys
from pathlib import Path
from harvestbench.perception.pipeline import make_detector, make_segmenter, perceive
from harvestbench.scene import load_scene
out = []
for folder in sorted(Path(sys.argv[1]).glob("*/scene.json"))[:3]:
    scene = load_scene(folder.parent)
    out.append(perceive(scene, make_detector("color", scene), make_segmenter("box")).seconds["lift"])
print(json.dumps(out))
"""


def test_first_scene_lift_in_a_fresh_process_costs_about_what_the_next_do(synth_dir: Path) -> None:
    """The clustering library's import and first call (1-3 s) used to be counted as the first
    scene's lifting; `perceive` now pays it (`lift.warm_up`) before its clock starts. Compared
    against the next scenes of the same process, not in absolute time (the machine may be loaded)."""
    res = subprocess.run(
        [sys.executable, "-c", _FIRST_SCENES, str(synth_dir)], capture_output=True, text=True, check=True
    )
    first, *rest = json.loads(res.stdout.strip().splitlines()[-1])
    assert len(rest) == 2
    assert first <= 5.0 * max(rest), (first, rest)
