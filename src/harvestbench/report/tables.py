"""The console results table: the metric table's columns, fitted to the terminal.

Each cell shows the value and, when there is room, its 95 % interval on a second line. When the
terminal is too narrow the intervals go first, then the least central columns (named in the
caption), so no value is ever cut or wrapped.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import TYPE_CHECKING

from rich.table import Table

from harvestbench.metric_table import METRICS

if TYPE_CHECKING:
    from rich.console import Console

    from harvestbench.report.rows import Group

# Dropped in this order when the terminal is too narrow (the tightest harvest ratio stays).
DROP_ORDER = ("harvested@1.0", "kinematic_collision", "harvested@0.5", "makespan_s", "cost", "tokens", "parse_failure")
PAD = 3  # a rich column's padding and border


def _interval(cell: str) -> tuple[str, str]:
    value, _, ci = cell.partition(" [")
    return value, ("[" + ci.replace(", ", "–")) if ci else ""


def _cells(g: Group, ci: bool) -> dict[str, str]:
    from harvestbench.report.rows import metric_cells, tail_cells

    out = {"method": g.get("method"), "dataset": g.get("dataset")}
    out["n"] = f"{g.agg.n_scenes}/{g.agg.n_fruit}" if g.agg is not None else "0"
    for spec, cell in zip(METRICS, metric_cells(g), strict=True):
        value, interval = _interval(cell)
        out[spec.name] = f"{value}\n{interval}" if ci and interval else value
    out["errors"] = str(len(g.errors))
    out["tokens"], out["cost"] = (t.replace(" unknown)", "?)") for t in tail_cells(g))
    return out


def _headers() -> dict[str, str]:
    """Column headers, split onto two lines at their last space (so they are narrow)."""
    heads = {"method": "Method", "dataset": "Dataset", "n": "n", **{m.name: m.short for m in METRICS},
             "errors": "Err", "tokens": "Tok", "cost": "USD"}  # fmt: skip
    return {k: "\n".join(v.rsplit(" ", 1)) for k, v in heads.items()}


def _width(cols: Sequence[str], rows: list[dict[str, str]], heads: dict[str, str]) -> int:
    total = 1
    for c in cols:
        lines = [*heads[c].split("\n"), *(line for r in rows for line in r[c].split("\n"))]
        total += max(len(x) for x in lines) + PAD
    return total


def show_table(console: Console, groups: Sequence[Group], title: str) -> None:
    """The main table on `console`: fitted to a terminal's width; elsewhere (a log file, CI) at its
    full width, every column and interval, with its note as one line after it (a caption would
    wrap at the table's width)."""
    if console.is_terminal:
        console.print(rich_table(groups, title=title, width=console.width))
        return
    table = rich_table(groups, title=title)
    note, table.caption = table.caption, None
    console.print(table, soft_wrap=True)
    console.print(str(note), highlight=False, soft_wrap=True)


def rich_table(groups: Sequence[Group], title: str = "HarvestBench", width: int | None = None) -> Table:
    """A terminal table no wider than `width` (the terminal's): the intervals go first, then the
    dataset moves from a column to a heading row before its rows, then the columns of DROP_ORDER
    are left out (named in the caption) until it fits."""
    heads = _headers()
    cols = list(heads)
    ci, sections = True, False
    rows = [_cells(g, ci) for g in groups]
    dropped: list[str] = []
    room = None if width is None else width - 2
    if room is not None and _width(cols, rows, heads) > room:
        ci = False
        rows = [_cells(g, ci) for g in groups]
    if room is not None and _width(cols, rows, heads) > room:
        sections = True
        cols.remove("dataset")
        rows.sort(key=lambda r: r["dataset"])  # stable: the methods keep their order within a dataset
    for name in DROP_ORDER:
        if room is None or _width(cols, rows, heads) <= room:
            break
        cols.remove(name)
        dropped.append(heads[name].replace("\n", " "))
    caption = "n = scenes/fruit; ratios pooled over fruit; Err = samples with no usable reply (in no metric)"
    caption += "; value over its [95 % bootstrap CI]" if ci else "; 95 % intervals: tables/main.md"
    if dropped:
        caption += f"; not shown here: {', '.join(dropped)}"
    table = Table(title=title, caption=caption)
    for c in cols:
        table.add_column(heads[c], justify="left" if c in ("method", "dataset") else "right", no_wrap=True)
    last = None
    for r in rows:
        if sections and r["dataset"] != last:
            table.add_row(f"[bold]{r['dataset']}[/bold]", *([""] * (len(cols) - 1)))
            last = r["dataset"]
        table.add_row(*(r[c] for c in cols))
    return table
