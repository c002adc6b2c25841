"""Synthetic generation speed at 640x480 on one core (target: at least 10 scenes/s).

Run: .venv/bin/python benchmarks/bench_synth.py
"""

from __future__ import annotations

import shutil
import tempfile
import time
from pathlib import Path

from _common import pin_one_core
from harvestbench.data.suites import FRUIT_GROUPS, write_synthetic_scene
from harvestbench.data.synth import SynthConfig, generate_scene

TARGET = 10.0


def main(n: int = 30) -> dict[str, float]:
    where = pin_one_core()
    tmp = Path(tempfile.mkdtemp())
    try:
        # warm-up (imports, cached noise fields)
        generate_scene(SynthConfig(), 0, 0, "warm")
        t = time.perf_counter()
        for i in range(n):
            cfg = SynthConfig(crop="apple" if i % 2 else "citrus", fruits=FRUIT_GROUPS[i % 3])
            generate_scene(cfg, 1, i, "b")
        render = n / (time.perf_counter() - t)
        t = time.perf_counter()
        for i in range(n):
            cfg = SynthConfig(crop="apple" if i % 2 else "citrus", fruits=FRUIT_GROUPS[i % 3])
            write_synthetic_scene(cfg, 1, i, "b", tmp / str(i))
        written = n / (time.perf_counter() - t)
    finally:
        shutil.rmtree(tmp, ignore_errors=True)
    print(f"synthetic generation, 640x480, {where}, {n} scenes across the three fruit-count groups")
    print(f"  rendered in memory : {render:6.1f} scenes/s  ({render / TARGET:.2f}x the 10/s target)")
    print(f"  rendered + written : {written:6.1f} scenes/s  ({written / TARGET:.2f}x the 10/s target)")
    return {"render_per_s": render, "written_per_s": written}


if __name__ == "__main__":
    main()
