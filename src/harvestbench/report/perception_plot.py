"""The picture of one perception result: ground-truth boxes, detections, lifted or dropped."""

from __future__ import annotations

from pathlib import Path

from harvestbench.perception.pipeline import PerceptionResult
from harvestbench.scene import Scene


def plot_perception(scene: Scene, result: PerceptionResult, out: Path) -> Path:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.patches import Rectangle

    fig, ax = plt.subplots(figsize=(10, 10 * scene.camera.height / scene.camera.width))
    ax.imshow(scene.rgb())
    for f in scene.fruits:
        if f.bbox is not None:
            x0, y0, x1, y1 = f.bbox
            ax.add_patch(Rectangle((x0, y0), x1 - x0, y1 - y0, fill=False, ec="cyan", lw=1.2))
    for d in result.detections:
        x0, y0, x1, y1 = d.bbox
        colour = "magenta" if d.center is not None else "orange"
        ax.add_patch(Rectangle((x0, y0), x1 - x0, y1 - y0, fill=False, ec=colour, lw=1.0, ls="--"))
    ax.set_title(f"{scene.id}: ground truth (cyan), lifted (magenta), no depth (orange)")
    ax.axis("off")
    fig.tight_layout()
    out.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(out, dpi=100)
    plt.close(fig)
    return out
