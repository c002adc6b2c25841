"""Result tables: pooled metrics with 95 % bootstrap intervals, as rich tables and Markdown."""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

from rich.table import Table

from harvestbench.metrics import Aggregate, Estimate


@dataclass(frozen=True)
class Row:
    """One table row: a planner or model on one dataset."""

    method: str
    dataset: str
    agg: Aggregate | None  # None: every sample of the row errored (no metric is shown)
    errors: int = 0


def _pct(e: Estimate, sep: str = " ") -> str:
    return f"{100 * e.value:.1f}{sep}[{100 * e.lo:.1f}, {100 * e.hi:.1f}]"


def _num(e: Estimate, digits: int = 2, sep: str = " ") -> str:
    return f"{e.value:.{digits}f}{sep}[{e.lo:.{digits}f}, {e.hi:.{digits}f}]"


COLUMNS = (
    "Method",
    "Dataset",
    "Scenes",
    "Fruit",
    "Detection %",
    "Harvested % d=1.0",
    "Harvested % d=0.5",
    "Harvested % d=0.25",
    "Order-violation %",
    "Kinematic-collision %",
    "Distance m",
    "Makespan s",
    "Parse-fail %",
)


SHORT_COLUMNS = (
    "Method",
    "Dataset",
    "n",
    "Det %",
    "H@1.0 %",
    "H@0.5 %",
    "H@0.25 %",
    "OrdViol %",
    "KinColl %",
    "Dist m",
    "Makespan s",
    "ParseFail %",
    "Err",
)


def row_cells(row: Row, sep: str = " ") -> list[str]:
    a = row.agg
    if a is None:
        return [row.method, row.dataset, "0", "0", *(["–"] * (len(COLUMNS) - 4))]
    harvested = [a.harvested[d] for d in sorted(a.harvested, reverse=True)]
    return [
        row.method,
        row.dataset,
        str(a.n_scenes),
        str(a.n_fruit),
        _pct(a.detection, sep),
        *(_pct(h, sep) for h in harvested),
        _pct(a.order_violation, sep),
        _pct(a.kinematic_collision, sep),
        _num(a.trajectory_distance_m, sep=sep),
        _num(a.makespan_s, sep=sep),
        _pct(a.parse_failure, sep),
    ]


def rich_table(rows: Sequence[Row], title: str = "HarvestBench") -> Table:
    """A terminal table: each cell shows the value over its 95 % interval."""
    table = Table(
        title=title,
        caption="value over [95 % bootstrap CI over scenes]; n = scenes/fruit; ratios pooled over fruit; "
        "Err = samples with no usable reply (in no metric); – = no value",
    )
    for c in SHORT_COLUMNS:
        left = c in ("Method", "Dataset")
        table.add_column(c, justify="left" if left else "right", no_wrap=left)
    for r in rows:
        cells = row_cells(r, sep="\n")
        cells = [c.replace(".0, ", ", ").replace(".0]", "]").replace(", ", "–") for c in cells]
        table.add_row(cells[0], cells[1], f"{cells[2]}/{cells[3]}", *cells[4:], str(r.errors))
    return table


def markdown_table(rows: Sequence[Row]) -> str:
    lines = ["| " + " | ".join(COLUMNS) + " |", "|" + "|".join("---" for _ in COLUMNS) + "|"]
    lines += ["| " + " | ".join(row_cells(r)) + " |" for r in rows]
    return "\n".join(lines) + "\n"
