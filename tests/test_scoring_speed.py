"""The scorer's fast paths give the results of the plain ones, and perception's one-off warm-up is not timed."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from harvestbench.metrics import matching_size, max_matching
from harvestbench.plan import Plan
from harvestbench.robot import RobotConfig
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
