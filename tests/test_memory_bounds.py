"""Issue 23: the planners hold nothing much larger than their n x n step tables, and the faster
2-opt keeps the plans of the full evaluation."""

from __future__ import annotations

import json
import random
import subprocess
import sys

from harvestbench.planners.instance import Instance
from harvestbench.planners.partition import _cost, _two_opt
from harvestbench.robot import RobotConfig

TABLES = """
import json, random, resource
from harvestbench.planners.instance import Instance
from harvestbench.robot import RobotConfig
rng = random.Random(0)
pts = [[rng.uniform(-4.0, 4.0), rng.uniform(1.0, 1.5), rng.uniform(0.3, 2.0)] for _ in range(2000)]
inst = Instance.build(pts, RobotConfig.uniform(12, 1.0, 2.0, 1.0, 0.1, 0.1))
before = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
tables = [inst.fruit_ticks, inst.home_ticks, inst.fruit_dist, inst.home_dist]
after = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
print(json.dumps([(after - before) / 1024, sum(t.nbytes for t in tables) / 2**20]))
"""


def test_step_tables_need_little_beyond_themselves() -> None:
    """At the fruit budget (2,000) the four step tables are 61 MB; building them all at once
    took about 250 MB more in temporaries before they were built in row chunks."""
    out = subprocess.run([sys.executable, "-c", TABLES], capture_output=True, text=True, check=True, timeout=60)
    grown_mb, tables_mb = json.loads(out.stdout)
    assert tables_mb < 62
    assert grown_mb < tables_mb + 40, (grown_mb, tables_mb)


def _two_opt_full(inst: Instance, arm: int, seq: list[int], max_rounds: int = 20) -> list[int]:
    """The reference: every reversal evaluated in full."""
    best, best_cost = seq, _cost(inst, arm, seq)
    for _ in range(max_rounds):
        improved = False
        for i in range(len(best) - 1):
            for j in range(i + 1, len(best)):
                cand = best[:i] + best[i : j + 1][::-1] + best[j + 1 :]
                c = _cost(inst, arm, cand)
                if c < best_cost:
                    best, best_cost, improved = cand, c, True
        if not improved:
            break
    return best


def test_two_opt_matches_full_evaluation() -> None:
    """Same result as evaluating every candidate in full, also where ticks tie often (points on a
    coarse grid, so the distance decides)."""
    for seed in range(40):
        rng = random.Random(seed)
        n = rng.choice([2, 3, 8, 15, 30])
        digits = 1 if seed % 2 else 6
        pts = [
            [
                round(rng.uniform(-1, 1), digits),
                1.0 + (0.0 if digits == 1 else rng.random() / 2),
                round(rng.uniform(0.3, 2), digits),
            ]
            for _ in range(n)
        ]
        inst = Instance.build(pts, RobotConfig.uniform(2, 1.0, 2.0, 1.0, 0.1, 0.1))
        seq = list(range(n))
        rng.shuffle(seq)
        arm = seed % 2
        assert _two_opt(inst, arm, seq) == _two_opt_full(inst, arm, seq), seed
