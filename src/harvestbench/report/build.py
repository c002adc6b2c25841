"""Everything `harvestbench report` writes, rebuilt from a run's records alone.

Tables (Markdown, LaTeX booktabs, CSV) per grouping, figures (PNG and PDF) and `report.html`.
Records are sorted by sample key first, so the outputs never depend on the order in which
samples finished.
"""

from __future__ import annotations

import csv
import io
import math
from collections import Counter
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from harvestbench.methods import PLANNERS, planner_label
from harvestbench.metric_table import DELTAS, METRICS, Estimate, MetricSpec, table_aggregate
from harvestbench.records import Record, latest_by_key, read_records


@dataclass(frozen=True)
class RowStats:
    """The metrics of one row over its done samples (every metric of the table, with its CI)."""

    n_scenes: int
    n_fruit: int
    values: dict[str, Estimate]

    def __getitem__(self, name: str) -> Estimate:
        return self.values[name]


def row_stats(records: Sequence[Record]) -> RowStats:
    ms = [r.metrics or {} for r in records]
    return RowStats(len(ms), sum(int(m["n_gt"]) for m in ms), table_aggregate(ms))


def label(rec: Record) -> str:
    return planner_label(rec.method) if rec.sample.kind == "planner" else rec.method


@dataclass(frozen=True)
class Group:
    """One table row: its `done` records (aggregated) and its `error` records (counted only)."""

    keys: tuple[tuple[str, str], ...]  # (field, value)
    records: tuple[Record, ...]
    agg: RowStats | None  # None when no sample of the row produced output: no metric is shown
    errors: tuple[Record, ...] = ()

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
        return [(r.usage or {}).get("total_tokens") for r in self.records if r.sample.kind == "model"]

    @property
    def cost_usd(self) -> float | None:
        """Summed over the done samples; None (unknown) when any of them has an unknown cost."""
        costs = [r.cost_usd for r in self.records]
        return None if any(c is None for c in costs) else float(sum(c or 0.0 for c in costs))

    def error_reasons(self) -> Counter[str]:
        return Counter(r.error_kind or "unknown" for r in self.errors)


def field_value(rec: Record, name: str) -> str:
    if name == "method":
        return label(rec)
    return str(getattr(rec.sample, name, ""))


def group_records(records: Sequence[Record], by: Sequence[str]) -> list[Group]:
    """Rows by the fields `by`; error records are kept apart and take part in no aggregate."""
    buckets: dict[tuple[str, ...], list[Record]] = {}
    for rec in records:
        buckets.setdefault(tuple(field_value(rec, f) for f in by), []).append(rec)
    out = []
    for vals in sorted(buckets, key=_group_order):
        done = [r for r in buckets[vals] if r.ok]
        errors = tuple(r for r in buckets[vals] if not r.ok)
        agg = row_stats(done) if done else None
        out.append(Group(tuple(zip(by, vals, strict=True)), tuple(done), agg, errors))
    return out


def scored_groups(records: Sequence[Record], by: Sequence[str]) -> list[tuple[Group, RowStats]]:
    """The rows that have metrics, each with its aggregate (what figures plot)."""
    return [(g, g.agg) for g in group_records(records, by) if g.agg is not None]


def _group_order(vals: tuple[str, ...]) -> tuple[Any, ...]:
    order = {spec.label: i for i, spec in enumerate(PLANNERS.values())}
    fruit = {"<5": 0, "5-10": 1, ">10": 2}
    return tuple((order.get(v, len(order)), fruit.get(v, 9), int(v) if v.isdigit() else 0, v) for v in vals)


# ---------------------------------------------------------------- tables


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
             "zone": "Zone", "depth": "Depth"}  # fmt: skip
    return [names.get(b, b) for b in by] + ["Scenes", "Errors", *(m.label for m in METRICS), "Avg tokens", "Cost USD"]


NO_VALUE = "–"  # a row whose samples all errored: no metric exists, so none is shown


def metric_cells(g: Group, latex: bool = False, ci: bool = True) -> list[str]:
    """The metric cells of a row (value [CI]), or NO_VALUE for each when the row has no metrics."""
    if g.agg is None:
        return [NO_VALUE] * len(METRICS)
    return [fmt(g.agg[spec.name], spec, latex, ci) for spec in METRICS]


def _tail(g: Group) -> list[str]:
    if not g.is_model:
        tok = "-"
    elif g.avg_tokens is None:
        tok = "unknown" if g.records else NO_VALUE
    else:
        tok = f"{g.avg_tokens:.0f}" + (f" ({g.tokens_unknown} unknown)" if g.tokens_unknown else "")
    cost = "unknown" if g.cost_usd is None else f"{g.cost_usd:.2f}"
    return [tok, cost if g.records or not g.is_model else NO_VALUE]


def _lead(g: Group) -> list[str]:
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


def markdown(groups: list[Group], by: Sequence[str]) -> str:
    best = best_cells(groups)
    cols = header(by)
    lines = ["| " + " | ".join(cols) + " |", "|" + "|".join("---" for _ in cols) + "|"]
    for i, g in enumerate(groups):
        cells = [v for _, v in g.keys] + _lead(g)
        cells += [f"**{c}**" if (i, j) in best else c for j, c in enumerate(metric_cells(g))]
        lines.append("| " + " | ".join(cells + _tail(g)) + " |")
    note = (
        "Value [95 % bootstrap CI over scenes]; ratios pooled over fruit; **bold** = best per dataset "
        "(distance and makespan: best among the rows with the best harvested ratio at δ=0.25). Errors = "
        f"samples that got no usable reply (provider or input faults), excluded from every metric; {NO_VALUE} = "
        "no sample of the row produced output."
    )
    notes = solver_notes(groups) + error_notes(groups)
    return "\n".join(lines) + "\n\n" + note + "\n" + "".join(f"\n- {s}" for s in notes) + ("\n" if notes else "")


def solver_notes(groups: Sequence[Group]) -> list[str]:
    """For rows planned by the optimal planner: on how many scenes optimality was proven."""
    out = []
    for g in groups:
        reports = [r.solver for r in g.records if r.solver]
        reports = [s for s in reports if s.get("planner") == "optimal"]
        if not reports:
            continue
        proven = sum(s.get("status") == "optimal" for s in reports)
        parked = sum(bool(s.get("parking_waypoints")) for s in reports)
        name = ", ".join(v for _, v in g.keys)
        extra = f"; {parked} needed parking waypoints (optimality not proven there)" if parked else ""
        out.append(
            f"{name}: makespan proven optimal (for the positions planned on) on {proven} of {len(reports)} "
            f"scenes within the time limit{extra}"
        )
    return out


def latex(groups: list[Group], by: Sequence[str]) -> str:
    best = best_cells(groups)
    cols = header(by)
    esc = [c.replace("%", r"\%").replace("δ", r"$\delta$") for c in cols]
    spec = "l" * len(by) + "r" * (len(cols) - len(by))
    out = [r"\begin{tabular}{" + spec + "}", r"\toprule", " & ".join(esc) + r" \\", r"\midrule"]
    for i, g in enumerate(groups):
        cells = [v.replace("%", r"\%").replace("_", r"\_").replace("<", r"$<$").replace(">", r"$>$") for _, v in g.keys]
        cells += _lead(g)
        cells += [r"\textbf{" + c + "}" if (i, j) in best else c for j, c in enumerate(metric_cells(g, latex=True))]
        out.append(" & ".join(cells + _tail(g)) + r" \\")
    out += [r"\bottomrule", r"\end{tabular}"]
    return "\n".join(out) + "\n"


def csv_text(groups: list[Group], by: Sequence[str]) -> str:
    buf = io.StringIO()
    w = csv.writer(buf, lineterminator="\n")
    names = [m.label for m in METRICS]
    w.writerow([*by, "n_scenes", "n_fruit", "n_errors", *(f"{n} {s}" for n in names for s in ("value", "lo", "hi")),
                "avg_tokens", "tokens_unknown", "cost_usd"])  # fmt: skip
    for g in groups:
        vals: list[Any] = []
        for spec in METRICS if g.agg is not None else []:
            e = g.agg[spec.name]  # type: ignore[index]
            vals += [f"{e.value:.6g}", f"{e.lo:.6g}", f"{e.hi:.6g}"]
        vals = vals or [""] * (3 * len(METRICS))  # empty = no value (every sample errored), never 0
        tok = "" if g.avg_tokens is None else f"{g.avg_tokens:.6g}"
        cost = "" if g.cost_usd is None else f"{g.cost_usd:.6g}"
        n_scenes, n_fruit = (g.agg.n_scenes, g.agg.n_fruit) if g.agg is not None else (0, 0)
        w.writerow([*(v for _, v in g.keys), n_scenes, n_fruit, len(g.errors), *vals, tok, g.tokens_unknown, cost])
    return buf.getvalue()


def variant_table(records: Sequence[Record]) -> tuple[list[str], list[list[str]]]:
    """Table 3 shape: per variant and dataset, mean and std across models of each model's metric
    (no rows when the run has no model)."""
    cols = ["Variant", "Dataset", "Models", *(m.label for m in METRICS)]
    models = [r for r in records if r.sample.kind == "model" and not r.method.endswith(LIFTED)]
    cells: dict[tuple[str, str], list[list[float]]] = {}
    for g in group_records(models, ["variant", "dataset", "method"]):
        if g.agg is not None:
            cells.setdefault((g.get("variant"), g.get("dataset")), []).append([g.agg[m.name].value for m in METRICS])
    body = []
    for (variant, ds), rows in sorted(cells.items()):
        arr = np.array(rows)
        mean = arr.mean(axis=0)
        std = arr.std(axis=0, ddof=1) if len(rows) > 1 else None
        out = []
        for j, spec in enumerate(METRICS):
            k = 100.0 if spec.unit == "%" else 1.0
            out.append(f"{k * mean[j]:.1f} ± " + ("–" if std is None else f"{k * std[j]:.1f}"))
        body.append([variant, ds, str(len(rows)), *out])
    return cols, body


VARIANT_NOTE = "Mean ± std across models (each model's pooled value); – where one model gives no spread."


def variant_summary(records: Sequence[Record]) -> str:
    cols, body = variant_table(records)
    if not body:
        return ""
    lines = ["| " + " | ".join(cols) + " |", "|" + "|".join("---" for _ in cols) + "|"]
    lines += ["| " + " | ".join(r) + " |" for r in body]
    return "\n".join(lines) + "\n\n" + VARIANT_NOTE + "\n"


# ---------------------------------------------------------------- build


LIFTED = " + depth lifting"


def load_run(run_dir: Path) -> list[Record]:
    """The latest record of every sample, by key; a model record scored with depth-lifted
    waypoints as well adds a derived row "<model> + depth lifting"."""
    recs = latest_by_key(read_records(run_dir))
    out: list[Record] = []
    for k in sorted(recs):
        rec = recs[k]
        out.append(rec)
        lifted = rec.metrics_depth_lifted
        if rec.ok and lifted is not None and "n_harvested" in lifted:
            sample = rec.sample.model_copy(update={"method": rec.method + LIFTED})
            out.append(rec.model_copy(update={"key": k + "-lifted", "sample": sample, "metrics": lifted}))
    return out


def build_report(run_dir: Path, group_by: Sequence[str] | None = None, figures: Sequence[str] | None = None) -> Path:
    """Write tables/, figures/ and report.html from the records; returns report.html."""
    import yaml

    cfg: dict[str, Any] = {}
    if (run_dir / "config.yaml").is_file():
        cfg = yaml.safe_load((run_dir / "config.yaml").read_text(encoding="utf-8")) or {}
    by = list(group_by or cfg.get("group_by") or ["method", "dataset"])
    figs = list(figures if figures is not None else cfg.get("figures") or [])
    records = load_run(run_dir)
    if not records:
        raise ValueError(f"{run_dir}: no records to report")
    tables = run_dir / "tables"
    tables.mkdir(exist_ok=True)
    groups = group_records(records, by)
    md = markdown(groups, by)
    (tables / "main.md").write_text(md, encoding="utf-8")
    (tables / "main.tex").write_text(latex(groups, by), encoding="utf-8")
    (tables / "main.csv").write_text(csv_text(groups, by), encoding="utf-8")
    summary = variant_summary(records)
    if summary:
        (tables / "variants.md").write_text(summary, encoding="utf-8")
    from harvestbench.report.failure_table import failure_figure, failure_markdown, failure_rows
    from harvestbench.report.figures import make_figures
    from harvestbench.report.html import ReportData, write_html
    from harvestbench.report.paired import paired_markdown, paired_rows

    paired = paired_rows([r for r in records if not r.method.endswith(LIFTED)])
    if paired:
        (tables / "paired.md").write_text(paired_markdown(paired), encoding="utf-8")
    failures = failure_rows([r for r in records if not r.method.endswith(LIFTED)], label)
    if failures:
        (tables / "failures.md").write_text(failure_markdown(failures), encoding="utf-8")
    fig_paths = make_figures([r for r in records if r.ok], run_dir / "figures", figs)
    fig_paths += failure_figure(failures, run_dir / "figures")
    _, variant_rows = variant_table(records)
    data = ReportData(run_dir, records, groups, by, fig_paths, cfg, variant_rows, paired, failures)
    return write_html(data)
