"""`harvestbench perceive`'s output: per scene, and pooled over a folder of scenes (text or JSON)."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import typer


def accuracy_line(a: dict[str, Any], region_precision: float) -> str:
    classes = ", ".join(
        f"{c} {v['matched']}/{v['n_gt']}" + ("" if v["recall"] is None else f" ({v['recall']:.3f})")
        for c, v in a["recall_by_visibility"].items()
    )
    return (
        f"precision {a['precision']:.3f}, recall {a['recall']:.3f} at IoU 0.5 "
        f"(precision over the labelled region {region_precision:.3f}); recall by visible fraction: {classes}; "
        f"3D centre error median {a['center_error_m_median']} m, p90 {a['center_error_m_p90']} m"
    )


def perceive_output(
    outs: list[Any], accs: list[Any], regions: list[Any], label: str, detector: str, segmenter: str,
    scene_dir: Path, single: bool, as_json: bool,
) -> None:  # fmt: skip
    """`perceive`'s output: per scene, and pooled over a folder of scenes."""
    from harvestbench.perception.pipeline import Accuracy, RegionPrecision

    per_scene = [
        {
            **result.to_json(),
            "detector": detector,
            "segmenter": segmenter,
            "pipeline": label,
            "accuracy": acc.to_json(),
            "labelled_region": region.to_json(),
        }
        for _, result, acc, region in outs
    ]
    pooled, pooled_region = Accuracy.pooled(accs), RegionPrecision.pooled(regions)
    if as_json:
        if single:
            typer.echo(json.dumps(per_scene[0]))
        else:
            pooled_json = {"accuracy": pooled.to_json(), "labelled_region": pooled_region.to_json()}
            typer.echo(json.dumps({"dataset": str(scene_dir), "pipeline": label, "scenes": per_scene, **pooled_json}))
        return
    for (scene, result, _, region), rec in zip(outs, per_scene, strict=True):
        line = accuracy_line(rec["accuracy"], region.precision)
        typer.echo(f"{scene.id}: {len(result.detections)} detections, {result.stats.lifted} lifted "
                   f"(dropped: {result.stats.dropped}); {line}")  # fmt: skip
    if not single:
        typer.echo(
            f"{scene_dir} ({len(outs)} scenes, pooled): {accuracy_line(pooled.to_json(), pooled_region.precision)}"
        )
