"""A picture of one plan: the fruit and each arm's path (X-Z), and the carriages over time."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from harvestbench.plan import Plan
from harvestbench.robot import Point, RobotConfig
from harvestbench.verify import execute


def plot_plan(
    plan: Plan,
    fruit: list[Point],
    homes: list[Point],
    robot: RobotConfig,
    y_retract: float,
    out: Path,
    title: str = "",
    detach_times: list[list[float]] | None = None,
) -> Path:
    """Write a two-panel PNG (or PDF, by suffix): paths in the X-Z plane, and time against X."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    ex = execute(plan, homes, robot, y_retract, detach_times)
    colors = plt.get_cmap("tab10")
    fig, (ax1, ax2) = plt.subplots(1, 2, figsize=(12, 5))
    fx = np.array([p[0] for p in fruit]) if fruit else np.zeros(0)
    fz = np.array([p[2] for p in fruit]) if fruit else np.zeros(0)
    ax1.scatter(fx, fz, s=80, c="#c0392b", edgecolors="k", zorder=3, label="fruit")
    for k, arm in enumerate(plan.waypoints):
        c = colors(k % 10)
        xs = [homes[k][0]] + [p[0] for p in arm]
        zs = [homes[k][2]] + [p[2] for p in arm]
        ax1.plot(xs, zs, "-o", color=c, lw=1.8, ms=4, label=robot.arm_name(k))
        ax1.plot(homes[k][0], homes[k][2], "s", color=c, ms=9)
        for j, p in enumerate(arm, start=1):
            ax1.annotate(str(j), (p[0], p[2]), textcoords="offset points", xytext=(4, 4), fontsize=8, color=c)
    ax1.set_xlabel("X (m)")
    ax1.set_ylabel("Z (m)")
    ax1.set_title("paths from the homes (squares)")
    ax1.legend(fontsize=8)
    ax1.set_aspect("equal", adjustable="datalim")
    t_end = max(ex.makespan_s, 1e-3)
    ts = np.linspace(0.0, t_end, 600)
    for k in range(plan.num_arms):
        c = colors(k % 10)
        ax2.plot([ex.carriage_x(k + 1, t) for t in ts], ts, color=c, lw=1.8, label=robot.arm_name(k))
        for pk in ex.picks:
            if pk.arm == k + 1:
                ax2.plot([pk.waypoint[0]] * 2, [pk.arrive, pk.done], color=c, lw=6, alpha=0.35)
    if ex.conflict is not None:
        ax2.axhline(ex.conflict.time_s, color="r", ls="--", lw=1)
        ax2.text(ex.conflict.left_x, ex.conflict.time_s, "  first conflict", color="r", va="bottom")
    ax2.set_xlabel("carriage X (m)")
    ax2.set_ylabel("time (s)")
    ax2.set_title(f"carriages over time (makespan {ex.makespan_s:.2f} s)")
    ax2.invert_yaxis()
    fig.suptitle(title)
    fig.tight_layout()
    out.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(out, dpi=110)
    plt.close(fig)
    return out
