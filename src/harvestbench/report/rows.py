"""Result rows: the report's rows (`report.compact`, one per sample) grouped by fields, each
aggregated over its done samples with the metric table, and the cells every table (Markdown,
LaTeX, CSV, console, HTML) shows for it."""

from __future__ import annotations

import math
from collections import Counter
from collections.abc import Iterator, Sequence
from contextlib import contextmanager
from dataclasses import dataclass
from typing import Any

import numpy as np

from harvestbench.methods import PLANNERS
from harvestbench.metric_table import DELTAS, METRICS, Estimate, MetricSpec, table_aggregate_parts
from harvestbench.report.compact import Row


@dataclass(frozen=True)
class RowStats:
    """The metrics of one row over its done samples (every metric of the table, with its CI)."""

    n_scenes: int
    n_fruit: int
    values: dict[str, Estimate]

    def __getitem__(self, name: str) -> Estimate:
        return self.values[name]


_SHARED: list[dict[tuple[bool, tuple[int, ...]], RowStats]] = []  # rows of the report being built (innermost last)


@contextmanager
def rows_shared() -> Iterator[None]:
    """While the block runs, a row of the same records is aggregated once (the main table, the
    figures and the variant summary group the same records in several ways). The records must
    stay alive in the block: a row is known by the identities of its records."""
    _SHARED.append({})
    try:
        yield
    finally:
        _SHARED.pop()


def row_stats(records: Sequence[Row], ci: bool = True) -> RowStats:
    """The row's metrics; `ci=False`: the values alone (each interval is the value itself)."""
    key = (ci, tuple(map(id, records)))
    if _SHARED and key in _SHARED[-1]:
        return _SHARED[-1][key]
    scored = [r for r in records if r.parts is not None]
    parts = np.frombuffer(b"".join(r.parts for r in scored if r.parts is not None), float)
    agg = table_aggregate_parts(parts.reshape(len(scored), len(METRICS), 2), n_boot=1000 if ci else 0)
    stats = RowStats(len(scored), sum(r.n_gt for r in scored), agg)
    if _SHARED:
        _SHARED[-1][key] = stats
    return stats


def label(rec: Row) -> str:
    """The row name: a model's name, a planner's label, or a Traditional pipeline's own label."""
    return rec.label


@dataclass(frozen=True)
class Group:
    """One table row: its `done` records (aggregated) and its `error` records (counted only)."""

    keys: tuple[tuple[str, str], ...]  # (field, value)
    records: tuple[Row, ...]
    agg: RowStats | None  # None when no sample of the row produced output: no metric is shown
    errors: tuple[Row, ...] = ()

    def get(self, name: str) -> str:
        return dict(self.keys).get(name, "")

    @property
    def is_model(self) -> bool:
        return any(r.sample.kind == "model" for r in (*self.records, *self.errors))

    @property
    def avg_tokens(self) -> float | None:
        """Mean tokens per scene over the samples whose usage is known (None: none known)."""
        vals = [t for t in self._tokens() if t is not None]
        return float(np.mean(vals)) if vals else None

    @property
    def tokens_unknown(self) -> int:
        return sum(t is None for t in self._tokens())

    def _tokens(self) -> list[int | None]:
        return [r.tokens for r in self.records if r.sample.kind == "model"]

    @property
    def cost_usd(self) -> float | None:
        """Summed over the done samples; None (unknown) when any of them has an unknown cost."""
        costs = [r.cost_usd for r in self.records]
        return None if any(c is None for c in costs) else float(sum(c or 0.0 for c in costs))

    def error_reasons(self) -> Counter[str]:
        return Counter(r.error_kind or "unknown" for r in self.errors)


def layout_name(rec: Row) -> str:
    """The robot's layout, rows x arms per row (`1x3` for one row of 3 arms)."""
    return f"{rec.sample.rows}x{rec.sample.arms // rec.sample.rows}"


def array_label(rec: Row) -> str:
    """The row name with, for an arm array, its layout and partition (`Optimal planner [2x2 equal_load]`)."""
    if rec.sample.rows == 1:
        return label(rec)
    return f"{label(rec)} [{layout_name(rec)} {rec.sample.partition}]"


def field_value(rec: Row, name: str) -> str:
    if name == "method":
        return label(rec)
    if name == "layout":
        return layout_name(rec)
    if name == "partition" and rec.sample.rows == 1:
        return "-"  # one row: no bands to partition
    return str(getattr(rec.sample, name, ""))


def group_records(records: Sequence[Row], by: Sequence[str], ci: bool = True) -> list[Group]:
    """Rows by the fields `by`; error records are kept apart and take part in no aggregate.
    `ci=False`: rows whose values alone are read (no bootstrap)."""
    buckets: dict[tuple[str, ...], list[Row]] = {}
    for rec in records:
        buckets.setdefault(tuple(field_value(rec, f) for f in by), []).append(rec)
    out = []
    for vals in sorted(buckets, key=group_order):
        done = [r for r in buckets[vals] if r.ok]
        errors = tuple(r for r in buckets[vals] if not r.ok)
        agg = row_stats(done, ci) if done else None
        out.append(Group(tuple(zip(by, vals, strict=True)), tuple(done), agg, errors))
    return out


def scored_groups(records: Sequence[Row], by: Sequence[str]) -> list[tuple[Group, RowStats]]:
    """The rows that have metrics, each with its aggregate (what figures plot)."""
    return [(g, g.agg) for g in group_records(records, by) if g.agg is not None]


def group_order(vals: tuple[str, ...]) -> tuple[Any, ...]:
    """The sort key of a row by its field values: planners in the planner table's order (a
    Traditional pipeline's row at its place), then the rest by name; fruit groups small to large,
    numbers as numbers. Results, the failure analysis and the qualitative panels share it."""
    order = {spec.label: i for i, spec in enumerate(PLANNERS.values())}
    order.update({v: order["Traditional pipeline"] for v in vals if v.startswith("Traditional (")})
    fruit = {"<5": 0, "5-10": 1, ">10": 2}
    return tuple((order.get(v, len(order)), fruit.get(v, 9), int(v) if v.isdigit() else 0, v) for v in vals)


def fmt(e: Estimate, spec: MetricSpec, latex: bool = False, ci: bool = True) -> str:
    """A value in its table unit (ratios in percent) with its interval."""
    k, d = (100.0, 1) if spec.unit == "%" else (1.0, 2)
    if not ci:
        return f"{k * e.value:.{d}f}"
    lo, hi = ("{[}", "{]}") if latex else ("[", "]")
    return f"{k * e.value:.{d}f} {lo}{k * e.lo:.{d}f}, {k * e.hi:.{d}f}{hi}"


def best_cells(groups: Sequence[Group]) -> set[tuple[int, int]]:
    """(row, metric) cells that are best within their dataset (crop); rows without metrics
    (every sample errored) take no part. A plan that skips fruit is shorter, not better: effort
    metrics (distance, makespan) compete only among the rows with the dataset's best harvested
    ratio at the tightest delta."""
    marks: set[tuple[int, int]] = set()
    aggs = {i: g.agg for i, g in enumerate(groups) if g.agg is not None}
    tightest = f"harvested@{min(DELTAS)}"
    for ds in sorted({g.get("dataset") for g in groups}):
        rows = [i for i, g in enumerate(groups) if g.get("dataset") == ds and i in aggs]
        if len(rows) < 2:
            continue
        tight = [aggs[i][tightest].value for i in rows]
        complete = [i for i, h in zip(rows, tight, strict=True) if math.isclose(h, max(tight), abs_tol=1e-12)]
        for j, spec in enumerate(METRICS):
            pool = complete if spec.effort else rows
            vals = [aggs[i][spec.name].value for i in pool]
            best = max(vals) if spec.higher_is_better else min(vals)
            marks |= {(i, j) for i, v in zip(pool, vals, strict=True) if math.isclose(v, best, abs_tol=1e-12)}
    return marks


def header(by: Sequence[str]) -> list[str]:
    names = {"method": "Method", "dataset": "Dataset", "variant": "Variant", "arms": "Arms", "fruit_group": "Fruit",
             "zone": "Zone", "depth": "Depth", "layout": "Layout", "rows": "Rows",
             "partition": "Partition", "response_format": "Response format"}  # fmt: skip
    return [names.get(b, b) for b in by] + ["Scenes", "Errors", *(m.label for m in METRICS), "Avg tokens", "Cost USD"]


NO_VALUE = "–"  # a row whose samples all errored: no metric exists, so none is shown


def metric_cells(g: Group, latex: bool = False, ci: bool = True) -> list[str]:
    """The metric cells of a row (value [CI]), or NO_VALUE for each when the row has no metrics."""
    if g.agg is None:
        return [NO_VALUE] * len(METRICS)
    return [fmt(g.agg[spec.name], spec, latex, ci) for spec in METRICS]


def tail_cells(g: Group) -> list[str]:
    if not g.is_model:
        tok = "-"
    elif g.avg_tokens is None:
        tok = "unknown" if g.records else NO_VALUE
    else:
        tok = f"{g.avg_tokens:.0f}" + (f" ({g.tokens_unknown} unknown)" if g.tokens_unknown else "")
    cost = "unknown" if g.cost_usd is None else f"{g.cost_usd:.2f}"
    return [tok, cost if g.records or not g.is_model else NO_VALUE]


def lead_cells(g: Group) -> list[str]:
    return [str(g.agg.n_scenes if g.agg is not None else 0), str(len(g.errors))]


def error_notes(groups: Sequence[Group]) -> list[str]:
    """One line per row with errored samples: how many, by reason."""
    out = []
    for g in groups:
        if g.errors:
            reasons = ", ".join(f"{n} {k}" for k, n in sorted(g.error_reasons().items()))
            name = ", ".join(v for _, v in g.keys)
            out.append(f"{name}: {len(g.errors)} samples errored ({reasons}); not scored, in no metric")
    return out


def solver_notes(groups: Sequence[Group]) -> list[str]:
    """For rows planned by the optimal planner: on how many scenes optimality was proven."""
    out = []
    for g in groups:
        reports = [s for r in g.records if (s := r.solver) is not None and s.planner == "optimal"]
        if not reports:
            continue
        proven = sum(s.status == "optimal" for s in reports)
        parked = sum(bool(s.parking_waypoints) for s in reports)
        name = ", ".join(v for _, v in g.keys)
        extra = f"; {parked} needed parking waypoints (optimality not proven there)" if parked else ""
        out.append(
            f"{name}: makespan proven optimal (for the positions planned on) on {proven} of {len(reports)} "
            f"scenes within the time limit{extra}"
        )
    return out


def markdown_table(head: Sequence[str], body: Sequence[Sequence[str]], note: str = "") -> str:
    """A Markdown table of plain cells, with an optional note under it."""
    lines = ["| " + " | ".join(head) + " |", "|" + "|".join("---" for _ in head) + "|"]
    lines += ["| " + " | ".join(r) + " |" for r in body]
    return "\n".join(lines) + "\n" + (f"\n{note}\n" if note else "")
