"""Depth lifting (beyond the paper): keep a model's plan, take each waypoint's depth from the
depth image.

Each waypoint is projected into the image; the depth under it is the median of the valid
readings in a small window (grown once if the window has none), pushed back by a fruit radius
(the camera sees the fruit's surface, the plan wants its centre); the waypoint is then
back-projected at that depth. Assignment and order are untouched, so the difference to the
raw plan isolates the models' error in metric depth.
"""

from __future__ import annotations

import numpy as np

from harvestbench.plan import Plan
from harvestbench.robot import Point
from harvestbench.scene import Camera


def lift_point(p: Point, depth: np.ndarray, cam: Camera, radius_m: float, half: int = 3) -> Point:
    uv = cam.project(p)
    if uv is None:
        return p
    u, v = round(uv[0]), round(uv[1])
    h, w = depth.shape
    for k in (half, 3 * half):
        if not (-k <= u < w + k and -k <= v < h + k):
            return p
        win = depth[max(0, v - k) : min(h, v + k + 1), max(0, u - k) : min(w, u + k + 1)]
        vals = win[np.isfinite(win) & (win > 0)]
        if vals.size:
            d = float(np.median(vals)) + radius_m
            return cam.back_project(uv[0], uv[1], d)
    return p


def lift_plan(plan: Plan, depth: np.ndarray, cam: Camera, radius_m: float = 0.04) -> Plan:
    """The same plan with every waypoint moved onto the depth image's reading."""
    waypoints = tuple(tuple(lift_point(p, depth, cam, radius_m) for p in arm) for arm in plan.waypoints)
    return Plan(
        plan.num_arms,
        waypoints,
        plan.schedule,
        plan.picking_order,
        plan.workspace_metadata,
        plan.reasoning,
        {**plan.extra, "depth_lifted": True},
    )
