"""Arm layouts side by side (docs/spec.md section 3.1): for runs over several layouts or with arm
arrays, the makespan and the harvested ratio of each method by layout, as a table
(`tables/layouts.md`, and in report.html); the `layouts` figure (`report.figures`) plots them."""

from __future__ import annotations

from collections.abc import Sequence

from harvestbench.metric_table import metric
from harvestbench.report.compact import Row
from harvestbench.report.rows import fmt, group_order, label, markdown_table, row_stats

SHOWN = ("makespan_s", "harvested@0.25")


def layout_label(rec: Row) -> str:
    """`1x4`, or for an arm array its rows x arms per row and partition (`2x2 equal_load`)."""
    s = rec.sample
    name = f"{s.rows}x{s.arms // s.rows}"
    return name if s.rows == 1 else f"{name} {s.partition}"


def _layout_order(rec: Row) -> tuple[int, int, str]:
    return rec.sample.arms, rec.sample.rows, rec.sample.partition


def has_layouts(records: Sequence[Row]) -> bool:
    """Whether the run compares layouts: several of them, or any arm array."""
    return len({layout_label(r) for r in records}) > 1 or any(r.sample.rows > 1 for r in records)


def layout_columns(records: Sequence[Row]) -> list[str]:
    """The layouts of the run in order: total arms, then rows, then partition."""
    firsts: dict[str, Row] = {}
    for r in records:
        firsts.setdefault(layout_label(r), r)
    return sorted(firsts, key=lambda k: _layout_order(firsts[k]))


def layout_table(records: Sequence[Row], name: str) -> tuple[list[str], list[list[str]]]:
    """One row per (method, dataset), one column per layout: metric `name` with its 95 % CI
    (– where the layout has no scored sample of the row)."""
    spec = metric(name)
    cols = layout_columns(records)
    cells: dict[tuple[str, str], dict[str, list[Row]]] = {}
    for r in records:
        if r.ok:
            cells.setdefault((label(r), r.sample.dataset), {}).setdefault(layout_label(r), []).append(r)
    body = []
    for key in sorted(cells, key=group_order):
        by_layout = cells[key]
        body.append([*key, *(fmt(row_stats(by_layout[c])[name], spec) if c in by_layout else "–" for c in cols)])
    return ["Method", "Dataset", *cols], body


def layout_markdown(records: Sequence[Row]) -> str:
    """Makespan and harvested ratio by layout, one table each ("" where the run has one layout of one row)."""
    if not has_layouts(records):
        return ""
    parts = []
    for name in SHOWN:
        spec = metric(name)
        note = f"{spec.label} by layout (rows x arms per row, and the partition of the rows' bands); value [95 % "
        note += "bootstrap CI over scenes]" + (
            "; an array's makespan is its slowest row's." if name == "makespan_s" else "."
        )
        parts.append(f"### {spec.label} by layout\n\n" + markdown_table(*layout_table(records, name), note))
    return "\n".join(parts)
