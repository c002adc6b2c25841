"""An independent, deliberately naive implementation of docs/spec.md section 5, used only to cross-check the scorer.

It shares no code with `harvestbench.metrics` or `harvestbench.verify`: matchings by exhaustive
search, the order check over all pairs, and the timed check by evaluating closed-form carriage
positions on a dense time grid.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from functools import cache

import numpy as np

V, A, DETACH, GAP, PAD = 1.0, 2.0, 1.0, 0.10, 0.10


def move_time(d: float) -> float:
    d = abs(d)
    return 2 * math.sqrt(d / A) if d <= V * V / A else d / V + V / A


def travelled(d: float, t: float) -> float:
    """Distance covered after time t on a trapezoidal move of length d."""
    if t <= 0:
        return 0.0
    total = move_time(d)
    if t >= total:
        return d
    if d <= V * V / A:
        half = total / 2
        return A * t * t / 2 if t <= half else d - A * (total - t) ** 2 / 2
    ta = V / A
    if t <= ta:
        return A * t * t / 2
    if t <= total - ta:
        return V * ta / 2 + V * (t - ta)
    return d - A * (total - t) ** 2 / 2


def travelled_array(d: float, t: np.ndarray) -> np.ndarray:
    """`travelled` on an array of times."""
    total = move_time(d)
    t = np.clip(t, 0.0, total)
    if d <= V * V / A:
        return np.where(t <= total / 2, A * t * t / 2, d - A * (total - t) ** 2 / 2)
    ta = V / A
    return np.where(
        t <= ta,
        A * t * t / 2,
        np.where(t <= total - ta, V * ta / 2 + V * (t - ta), d - A * (total - t) ** 2 / 2),
    )


def max_matching(ok: list[list[bool]]) -> int:
    n = len(ok)
    m = len(ok[0]) if ok else 0

    @cache
    def best(i: int, used: int) -> int:
        if i == n:
            return 0
        res = best(i + 1, used)
        for j in range(m):
            if ok[i][j] and not used >> j & 1:
                res = max(res, 1 + best(i + 1, used | 1 << j))
        return res

    return best(0, 0)


def reference_score(
    centers: Sequence[Sequence[float]],
    bboxes: Sequence[Sequence[float]],
    cam: dict[str, float],
    arms: Sequence[Sequence[Sequence[float]]],
    detach: Sequence[float] | None = None,
    schedule: Sequence[Sequence[float]] | None = None,
    dt: float = 5e-4,
) -> dict[str, object]:
    m = len(arms)
    xs = [c[0] for c in centers]
    ys = [c[1] for c in centers]
    zs = [c[2] for c in centers]
    x_min, x_max = min(xs) - PAD, max(xs) + PAD
    y_r = min(ys) - PAD
    z_mid = (min(zs) + max(zs)) / 2
    spacing = max((x_max - x_min) / m, GAP)
    homes = [((x_min + x_max) / 2 + (i + 1 - (m + 1) / 2) * spacing, z_mid) for i in range(m)]
    pts = [p for a in arms for p in a]
    n = len(centers)

    def dist(p: Sequence[float], q: Sequence[float]) -> float:
        return math.sqrt(sum((a - b) ** 2 for a, b in zip(p, q, strict=True)))

    harvested = {}
    for delta in (1.0, 0.5, 0.25):
        harvested[repr(delta)] = max_matching([[dist(p, c) <= delta for c in centers] for p in pts]) / n

    def inside(p: Sequence[float], box: Sequence[float]) -> bool:
        if p[1] <= 0.05:
            return False
        u = cam["fx"] * p[0] / p[1] + cam["cx"]
        v = -cam["fy"] * p[2] / p[1] + cam["cy"]
        bu, bv = (box[0] + box[2]) / 2, (box[1] + box[3]) / 2
        hw, hh = (box[2] - box[0]) / 2, (box[3] - box[1]) / 2
        return abs(u - bu) <= max(1.5 * hw, hw + 12) and abs(v - bv) <= max(1.5 * hh, hh + 12)

    detection = max_matching([[inside(p, b) for b in bboxes] for p in pts]) / n

    order = any(p[0] > q[0] for i in range(m) for j in range(i + 1, m) for p in arms[i] for q in arms[j])

    distance = 0.0
    moves: list[list[tuple[float, float, float]]] = []  # per arm: (start, x0, x1) of X moves
    finish = []
    for k, arm in enumerate(arms):
        x, z = homes[k]
        t = 0.0
        mv = []
        for j, p in enumerate(arm):
            distance += abs(p[0] - x) + abs(p[2] - z) + 2 * abs(p[1] - y_r)
            start = t if schedule is None else max(t, schedule[k][j])
            nearest = min(range(n), key=lambda i: dist(p, centers[i]))
            det = DETACH if detach is None or detach[nearest] is None else detach[nearest]
            mv.append((start, x, p[0]))
            t = start + max(move_time(p[0] - x), move_time(p[2] - z)) + 2 * move_time(p[1] - y_r) + det
            x, z = p[0], p[2]
        moves.append(mv)
        finish.append(t)
    makespan = max(finish)

    grid = np.arange(0.0, makespan + 2 * dt, dt)

    def xpos(k: int) -> np.ndarray:
        x = np.full(grid.shape, homes[k][0])
        for start, x0, x1 in moves[k]:
            d = abs(x1 - x0)
            covered = travelled_array(d, grid - start)
            x = np.where(grid >= start, x0 + math.copysign(1.0, x1 - x0) * covered, x)
        return x

    pos = [xpos(k) for k in range(m)]
    min_gap = min((float(np.min(pos[k + 1] - pos[k])) for k in range(m - 1)), default=math.inf)
    collision = min_gap < GAP - 1e-9
    return {
        "n_gt": n,
        "n_pred": len(pts),
        "detection_ratio": detection,
        "harvested_ratio": harvested,
        "order_violation": order,
        "kinematic_collision": collision,
        "trajectory_distance_m": distance,
        "makespan_s": makespan,
        "min_gap_m": min_gap,
    }
