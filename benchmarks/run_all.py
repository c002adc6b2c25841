"""Run every benchmark; the numbers go into docs/performance.md.

Run: make bench   (or .venv/bin/python benchmarks/run_all.py)
"""

from __future__ import annotations

import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).parent))

import bench_parse
import bench_perception
import bench_planner
import bench_query
import bench_ray
import bench_report
import bench_rerun
import bench_scoring
import bench_synth

if __name__ == "__main__":
    bench_synth.main()
    print()
    bench_scoring.main()
    print()
    bench_parse.main()
    print()
    bench_planner.proof_times([5, 10, 20, 30, 40], [2, 3, 4, 6], 5)
    bench_planner.coordination(30, [2, 3, 4])
    print()
    bench_query.main(small_images=False)
    bench_query.main(small_images=True)
    print()
    bench_perception.main()
    print()
    bench_report.main()
    print()
    bench_rerun.main(8000, 3)
    print()
    bench_ray.main()
