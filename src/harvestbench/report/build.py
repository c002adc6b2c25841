"""Everything `harvestbench report` writes, rebuilt from a run's records alone.

Tables (Markdown, LaTeX booktabs, CSV) per grouping, figures (PNG and PDF) and `report.html`.
Records are read in one streaming pass into compact rows (`report.compact`: the parsed records
are never all held) and sorted by sample key, so the outputs never depend on the order in which
samples finished.
"""

from __future__ import annotations

import csv
import io
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from harvestbench.atomic import REPORT_DIRS, Staged, recover, report_lock
from harvestbench.metric_table import METRICS
from harvestbench.records import Record
from harvestbench.report.compact import LIFTED, Row, load_records, load_rows
from harvestbench.report.rows import (
    NO_VALUE,
    Group,
    array_label,
    best_cells,
    error_notes,
    group_records,
    header,
    lead_cells,
    metric_cells,
    rows_shared,
    solver_notes,
    tail_cells,
)
from harvestbench.report.scenes import one_load_each
from harvestbench.report.stamp import STAMP, stamp_inputs, stamp_matches, stamp_text

# ---------------------------------------------------------------- tables


def markdown(groups: list[Group], by: Sequence[str]) -> str:
    best = best_cells(groups)
    cols = header(by)
    lines = ["| " + " | ".join(cols) + " |", "|" + "|".join("---" for _ in cols) + "|"]
    for i, g in enumerate(groups):
        cells = [v for _, v in g.keys] + lead_cells(g)
        cells += [f"**{c}**" if (i, j) in best else c for j, c in enumerate(metric_cells(g))]
        lines.append("| " + " | ".join(cells + tail_cells(g)) + " |")
    note = (
        "Value [95 % bootstrap CI over scenes]; ratios pooled over fruit; **bold** = best per dataset "
        "(distance and makespan: best among the rows with the best harvested ratio at δ=0.25). Errors = "
        f"samples that got no usable reply (provider or input faults), excluded from every metric; {NO_VALUE} = "
        "no sample of the row produced output."
    )
    notes = solver_notes(groups) + error_notes(groups)
    return "\n".join(lines) + "\n\n" + note + "\n" + "".join(f"\n- {s}" for s in notes) + ("\n" if notes else "")


def latex(groups: list[Group], by: Sequence[str]) -> str:
    best = best_cells(groups)
    cols = header(by)
    esc = [c.replace("%", r"\%").replace("δ", r"$\delta$") for c in cols]
    spec = "l" * len(by) + "r" * (len(cols) - len(by))
    out = [r"\begin{tabular}{" + spec + "}", r"\toprule", " & ".join(esc) + r" \\", r"\midrule"]
    for i, g in enumerate(groups):
        cells = [v.replace("%", r"\%").replace("_", r"\_").replace("<", r"$<$").replace(">", r"$>$") for _, v in g.keys]
        cells += lead_cells(g)
        cells += [r"\textbf{" + c + "}" if (i, j) in best else c for j, c in enumerate(metric_cells(g, latex=True))]
        out.append(" & ".join(cells + tail_cells(g)) + r" \\")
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


def variant_table(records: Sequence[Row]) -> tuple[list[str], list[list[str]]]:
    """Table 3 shape: per variant and dataset, mean and std across models of each model's metric
    (no rows when the run has no model)."""
    cols = ["Variant", "Dataset", "Models", *(m.label for m in METRICS)]
    models = [r for r in records if r.sample.kind == "model" and not r.method.endswith(LIFTED)]
    cells: dict[tuple[str, str], list[list[float]]] = {}
    for g in group_records(models, ["variant", "dataset", "method"], ci=False):  # each model's values only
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


def variant_summary(records: Sequence[Row], table: tuple[list[str], list[list[str]]] | None = None) -> str:
    """tables/variants.md (`table`: the `variant_table` of these records, already made)."""
    from harvestbench.report.rows import markdown_table

    cols, body = table or variant_table(records)
    return markdown_table(cols, body, VARIANT_NOTE) if body else ""


# ---------------------------------------------------------------- build


def load_run(run_dir: Path) -> list[Record]:
    """The latest record of every sample, by key, all held; a model record scored with
    depth-lifted waypoints as well adds a derived row "<model> + depth lifting". The report
    itself reads `load_rows` (the same samples, compact)."""
    return load_records(run_dir)


@dataclass(frozen=True)
class Built:
    """A report that was written: report.html, and the rows of its main table (grouped `by`), so
    the console shows them without aggregating again."""

    path: Path
    groups: list[Group]
    by: list[str]

    def console_groups(self, run_dir: Path) -> list[Group]:
        """The rows by method and dataset (the console's table)."""
        return self.groups if self.by == CONSOLE_BY else group_records(load_rows(run_dir), CONSOLE_BY)


CONSOLE_BY = ["method", "dataset"]


def build_report_shown(run_dir: Path) -> Built:
    """`build` with a spinner on stderr (it takes seconds on large runs)."""
    from rich.console import Console

    with Console(stderr=True).status(f"building the report of {run_dir} (tables, figures, report.html)"):
        return build(run_dir)


def build_report(run_dir: Path, group_by: Sequence[str] | None = None, figures: Sequence[str] | None = None) -> Path:
    """Write tables/, figures/ and report.html from the records; returns report.html."""
    return build(run_dir, group_by, figures).path


def _report_inputs(
    run_dir: Path, group_by: Sequence[str] | None, figures: Sequence[str] | None
) -> tuple[dict[str, Any], list[str], list[str]]:
    """The run's config, and the report's grouping and figures (the arguments, else the config's;
    a config whose study varies the response format groups by it as well)."""
    from harvestbench.run_folder import RunDir

    cfg: dict[str, Any] = RunDir(run_dir).config() or {}
    by = list(group_by or cfg.get("group_by") or ["method", "dataset"])
    if group_by is None and len(cfg.get("response_formats") or []) > 1 and "response_format" not in by:
        by.insert(by.index("method") + 1 if "method" in by else 0, "response_format")  # a study that varies it
    figs = list(figures if figures is not None else cfg.get("figures") or [])
    return cfg, by, figs


def report_is_current(
    run_dir: Path, group_by: Sequence[str] | None = None, figures: Sequence[str] | None = None
) -> bool:
    """Whether the report in `run_dir` is up to date (its stamp matches the records, the package
    and template versions and the report's inputs, and every file it wrote is there)."""
    _, by, figs = _report_inputs(run_dir, group_by, figures)
    with report_lock(run_dir):  # a report being built is waited for; a killed commit is finished first
        recover(run_dir, *REPORT_DIRS)
        return stamp_matches(run_dir, by, figs)


def build(run_dir: Path, group_by: Sequence[str] | None = None, figures: Sequence[str] | None = None) -> Built:
    """`build_report`, returning the main table's rows as well."""
    cfg, by, figs = _report_inputs(run_dir, group_by, figures)
    with report_lock(run_dir):  # one report at a time; the records read once, inside it
        inputs = stamp_inputs(run_dir, by, figs)  # before the read: records appended meanwhile make it stale
        records = load_rows(run_dir, errors="errors" in figs)
        if not records:
            raise ValueError(f"{run_dir}: no records to report")
        recover(run_dir, *REPORT_DIRS)
        with Staged(run_dir) as stage, one_load_each(), rows_shared():
            groups = _stage_outputs(stage, run_dir, records, by, figs, cfg)
            stage.write_text(STAMP, stamp_text(inputs, list(stage.files)))
            stage.commit(last=STAMP)  # report.html, written last, is renamed just before it
    return Built(run_dir / "report.html", groups, by)


def _stage_outputs(
    stage: Staged, run_dir: Path, records: list[Row], by: list[str], figs: list[str], cfg: dict[str, Any]
) -> list[Group]:
    """Every output of the report, written into `stage` (renamed into place by its commit)."""
    groups = group_records(records, by)
    stage.write_text("tables/main.md", markdown(groups, by))
    stage.write_text("tables/main.tex", latex(groups, by))
    stage.write_text("tables/main.csv", csv_text(groups, by))
    variants = variant_table(records)  # its rows aggregated once, for tables/variants.md and report.html
    summary = variant_summary(records, variants)
    if summary:
        stage.write_text("tables/variants.md", summary)
    from harvestbench.report.failure_table import failure_figure, failure_markdown, failure_rows
    from harvestbench.report.figures import make_figures
    from harvestbench.report.html import ReportData, html_page
    from harvestbench.report.paired import paired_markdown, paired_rows

    paired = paired_rows([r for r in records if not r.method.endswith(LIFTED)])
    if paired:
        stage.write_text("tables/paired.md", paired_markdown(paired))
    from harvestbench.report.perception_table import perception_markdown

    perception = perception_markdown(records)
    if perception:
        stage.write_text("tables/perception.md", perception)
    failures = failure_rows([r for r in records if not r.method.endswith(LIFTED)], array_label)
    if failures:
        stage.write_text("tables/failures.md", failure_markdown(failures))
    from harvestbench.report.layouts import layout_markdown

    layouts = layout_markdown(records)
    if layouts:
        stage.write_text("tables/layouts.md", layouts)
    from harvestbench.report.batches_section import batches_markdown

    if (batches := batches_markdown(run_dir)) is not None:
        stage.write_text("tables/batches.md", batches)
    fig_dir = stage.folder("figures")
    fig_paths = make_figures([r for r in records if r.ok], fig_dir, figs)
    fig_paths += failure_figure(failures, fig_dir)
    stage.adopt(fig_paths)
    _, variant_rows = variants
    data = ReportData(run_dir, records, groups, by, fig_paths, cfg, variant_rows, paired, failures)
    stage.write_text("report.html", html_page(data))
    return groups
