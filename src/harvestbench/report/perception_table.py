"""The report's perception section: per Traditional pipeline and dataset, detection precision and
recall at IoU 0.5, recall per visible-fraction class of the ground truth (KITTI-style), precision
over the labelled region and the 3D error of matched fruit, pooled over the scenes from each
record's `perception` (one record per pipeline, dataset and scene: arm counts and repeats perceive
the same image); what it reads of each record is kept as a `compact.PerceptionBrief`."""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import numpy as np

from harvestbench.report.compact import Row
from harvestbench.report.rows import markdown_table

# the classes `perception.pipeline.VISIBILITY_CLASSES` writes into each record, in their order
CLASSES = (">=80%", "50-80%", "30-50%", "<30%")
UNKNOWN = "unknown"

PERCEPTION_NOTE = (
    "Detections matched one-to-one to the ground-truth boxes at IoU >= 0.5, pooled over the scenes. Recall by "
    "visible fraction: matched / ground-truth fruit whose visible share (the synthetic ground truth's visible "
    "mask over its full disc) falls in the class; - where a class has no fruit, and real data without "
    "visibility labels counts as unknown. Region precision counts only detections in the labelled region "
    "(ak-fuji labels the centre tree only; elsewhere it equals precision when every detection is lifted)."
)


def _pool(records: Sequence[Row]) -> dict[tuple[str, str], dict[str, Any]]:
    pools: dict[tuple[str, str], dict[str, Any]] = {}
    seen: set[tuple[str, str, str]] = set()
    for rec in records:
        per = rec.perception
        if per is None:
            continue
        ident = (per.label, rec.sample.dataset, rec.sample.scene)
        if ident in seen:
            continue
        seen.add(ident)
        p = pools.setdefault(
            (per.label, rec.sample.dataset),
            {"scenes": 0, "n_gt": 0, "n_det": 0, "matched": 0, "region": [0, 0], "errors": [], "classes": {}},
        )
        p["scenes"] += 1
        p["n_gt"] += per.n_gt
        p["n_det"] += per.n_det
        p["matched"] += per.matched
        p["region"][0] += per.region_matched
        p["region"][1] += per.region_in
        p["errors"] += list(per.center_errors_m)
        for c, n_gt, matched in per.classes:
            tally = p["classes"].setdefault(c, [0, 0])
            tally[0] += n_gt
            tally[1] += matched
    return pools


def _ratio(num: int, den: int) -> str:
    return f"{num / den:.3f}" if den else "-"


def perception_table(records: Sequence[Row]) -> tuple[list[str], list[list[str]]]:
    """(header, rows): one row per Traditional pipeline and dataset (no rows without perception)."""
    head = ["Pipeline", "Dataset", "Scenes", "GT fruit", "Detections", "Precision", "Recall"]
    head += [f"Recall {c} visible" for c in CLASSES] + ["Unknown visibility", "Region precision", "3D error median"]
    rows = []
    for (label, dataset), p in sorted(_pool(records).items()):
        cells = [label, dataset, str(p["scenes"]), str(p["n_gt"]), str(p["n_det"])]
        cells += [_ratio(p["matched"], p["n_det"]), _ratio(p["matched"], p["n_gt"])]
        for c in CLASSES:
            n, m = p["classes"].get(c, (0, 0))
            cells.append(f"{_ratio(m, n)} ({m}/{n})" if n else "-")
        n_unknown = p["classes"].get(UNKNOWN, (0, 0))[0]
        cells.append(str(n_unknown))
        cells.append(_ratio(*p["region"]))
        cells.append(f"{1000 * float(np.median(p['errors'])):.1f} mm" if p["errors"] else "-")
        rows.append(cells)
    return head, rows


def perception_markdown(records: Sequence[Row]) -> str:
    """tables/perception.md ("" when the run has no Traditional pipeline)."""
    head, rows = perception_table(records)
    return markdown_table(head, rows, PERCEPTION_NOTE) if rows else ""
