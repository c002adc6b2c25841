"""The simplest baseline: equal X zones, one per arm, each arm visiting its zone bottom to top."""

from __future__ import annotations

from collections.abc import Sequence

from harvestbench.plan import Plan
from harvestbench.robot import Point, RobotConfig, Workspace


def xzone_bottom_up(centers: Sequence[Point], workspace: Workspace, robot: RobotConfig) -> Plan:
    """Split the workspace into M equal X segments; arm k picks segment k's fruit by rising Z."""
    m = robot.num_arms
    width = workspace.width / m
    arms: list[list[Point]] = [[] for _ in range(m)]
    for p in centers:
        k = int((p[0] - workspace.x_min) / width) if width > 0 else 0
        arms[min(max(k, 0), m - 1)].append(tuple(p))  # type: ignore[arg-type]
    waypoints = tuple(tuple(sorted(a, key=lambda q: (q[2], q[0]))) for a in arms)
    return Plan(
        m,
        waypoints,
        picking_order={f"Arm_{k + 1}": [f"fruit_{j + 1}" for j in range(len(a))] for k, a in enumerate(waypoints)},
        workspace_metadata={"detected_width_m": workspace.width, "num_arms": m},
        reasoning="equal X zones, bottom to top",
    )
