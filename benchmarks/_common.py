"""Helpers shared by the benchmarks: one-core pinning and best-of timing."""

from __future__ import annotations

import os
import time
from collections.abc import Callable


def pin_one_core() -> str:
    """Run on one core (and one thread in OpenCV), as the speed targets are stated."""
    try:
        os.sched_setaffinity(0, {min(os.sched_getaffinity(0))})
    except (AttributeError, OSError):
        return "not pinned"
    import cv2

    cv2.setNumThreads(1)
    return f"pinned to core {min(os.sched_getaffinity(0))}"


def best_rate(fn: Callable[[], object], n: int, repeats: int = 5) -> float:
    """Calls per second of `fn`, best over `repeats` batches of `n` calls, in CPU seconds of this
    process (`time.process_time`): on an idle core the same as wall seconds, and on a shared
    machine not inflated by the time other processes hold the core."""
    best = 0.0
    for _ in range(repeats):
        t = time.process_time()
        for _ in range(n):
            fn()
        best = max(best, n / (time.process_time() - t))
    return best
