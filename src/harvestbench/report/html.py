"""`report.html`: one self-contained file (no network at view time, enforced by its content
security policy): results, paired comparisons, variants, failure analysis, errors and skipped
models, definitions, dataset notes, provenance, figures (click to enlarge) and a per-scene
browser. Every section is HTML built here; scene data is embedded as JSON and rendered on demand,
one scene at a time, so runs with thousands of samples stay responsive."""

from __future__ import annotations

import base64
import html
import json
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from harvestbench.metric_table import DELTAS, METRICS, MetricSpec
from harvestbench.report.compact import Row
from harvestbench.report.failure_table import FAILURE_NOTE, PARKING_NOTE, REACH_NOTE, FailureRow, failure_table
from harvestbench.report.page_assets import BROWSER_END, BROWSER_START, HEAD, SCRIPT
from harvestbench.report.paired import PairedRow, paired_table
from harvestbench.report.rows import (
    Group,
    best_cells,
    error_notes,
    header,
    lead_cells,
    metric_cells,
    solver_notes,
    tail_cells,
)
from harvestbench.report.scenes import scene_list, scene_payload
from harvestbench.run_folder import Provenance, RunDir

SECTIONS = ("results", "comparisons", "failures", "perception", "errors", "definitions", "datasets", "provenance",
            "figures", "scenes")  # fmt: skip

FIGURE_CAPTIONS = {
    "harvested": "Harvested ratio against the distance threshold δ, per dataset",
    "errors": "Median lateral against median depth error of matched pairs, per dataset",
    "fruit": "Metrics against fruit per scene, per dataset",
    "arm": "Metrics against the number of arms, per dataset",
    "qualitative": "One scene: input, 3D localisation, the optimal plan and each model's plan",
    "failures": "Failure analysis: the categories of every fruit and waypoint, per method and dataset",
}

DATASET_NOTES = {
    "ak-fuji": (
        "ak-fuji-rgbd (real Azure Kinect RGB-D, Fuji apples): only the apples of the centre tree are labelled "
        "(26 over the four scenes); apples of the neighbouring trees are in the image but not in the ground "
        "truth. A perception-based row (the Traditional pipeline) therefore plans more fruit than are labelled, "
        "its distance and makespan are much larger, and any precision against these labels is a lower bound."
    ),
    "synthetic-apple": "Synthetic orchard (apple), rendered with exact ground truth; fruit at 2.5-3.5 m.",
    "synthetic-citrus": "Synthetic orchard (citrus), rendered with exact ground truth; fruit at 2.5-3.5 m.",
    "synthetic-apple-tall": (
        "Synthetic orchard (apple) with a 1.8 m tall canopy in a 640 x 800 image, for arm arrays of 2-3 rows; "
        "6-18 fruit at 2.5-3.5 m, exact ground truth."
    ),
}


@dataclass
class ReportData:
    run_dir: Path
    records: Sequence[Row]  # the report's rows (`report.compact`)
    groups: list[Group]
    by: Sequence[str]
    figures: Sequence[Path]
    cfg: dict[str, Any]
    variants: list[list[str]] = field(default_factory=list)  # rows of the variant summary
    paired: list[PairedRow] = field(default_factory=list)
    failures: list[FailureRow] = field(default_factory=list)


def _e(x: object) -> str:
    return html.escape(str(x))


def _simple_table(head: Sequence[str], rows: Sequence[Sequence[str]], cls: str = "plain") -> str:
    th = "".join(f"<th>{_e(h)}</th>" for h in head)
    body = "".join("<tr>" + "".join(f"<td>{_e(c)}</td>" for c in r) + "</tr>" for r in rows)
    return f'<div class="scroll"><table class="{cls}"><thead><tr>{th}</tr></thead><tbody>{body}</tbody></table></div>'


def _number_table(head: Sequence[str], rows: Sequence[Sequence[str]], text_cols: int) -> str:
    """A table whose first `text_cols` columns are names (left-aligned, kept on one line, the first
    one sticky) and the rest numbers (right-aligned)."""

    def cls(j: int) -> str:
        return "t" if j < text_cols else "n"

    th = "".join(f'<th class="{cls(j)}">{_e(h)}</th>' for j, h in enumerate(head))
    body = "".join("<tr>" + "".join(f'<td class="{cls(j)}">{_e(c)}</td>' for j, c in enumerate(r)) + "</tr>"
                   for r in rows)  # fmt: skip
    return (f'<div class="scroll"><table class="numbers"><thead><tr>{th}</tr></thead><tbody>{body}</tbody>'
            "</table></div>")  # fmt: skip


# ---------------------------------------------------------------- results


def _metric_cell(text: str, bold: bool) -> str:
    value, _, ci = text.partition(" [")
    inner = f'<span class="v">{_e(value)}</span>' + (f'<span class="ci">[{_e(ci)}</span>' if ci else "")
    return f'<td class="n{" best" if bold else ""}">{inner}</td>'


def results_html(groups: list[Group], by: Sequence[str]) -> str:
    """The results table: a sticky method column, metric columns grouped, each interval on a
    smaller second line, best cells marked."""
    lead_cols = header(by)[: len(by) + 2]
    spans: list[tuple[str, int]] = []
    for spec in METRICS:
        grp = spec.group or spec.label
        spans[-1:] = [(grp, spans[-1][1] + 1)] if spans and spans[-1][0] == grp else [*spans[-1:], (grp, 1)]
    top = f'<th colspan="{len(lead_cols)}"></th>'
    top += "".join(f'<th colspan="{n}" class="grp">{_e(t)}</th>' for t, n in spans)
    top += '<th colspan="2" class="grp">Cost</th>'
    subs = [*lead_cols, *(m.sub if m.group else "" for m in METRICS), "tokens", "USD"]
    hl = len(lead_cols) + [m.name for m in METRICS].index(HEADLINE)  # marked: the page script checks it is seen
    names = "".join(f'<th class="{"t" if i < len(by) else "n"}"{" data-headline" * (i == hl)}>{_e(c)}</th>'
                    for i, c in enumerate(subs))  # fmt: skip
    best = best_cells(groups)
    body = []
    for i, g in enumerate(groups):
        lead = "".join(f'<td class="t">{_e(v)}</td>' for _, v in g.keys) + "".join(
            f'<td class="n">{_e(c)}</td>' for c in lead_cells(g)
        )
        cells = "".join(_metric_cell(c, (i, j) in best) for j, c in enumerate(metric_cells(g)))
        tail = "".join(f'<td class="n">{_e(c)}</td>' for c in tail_cells(g))
        body.append(f"<tr>{lead}{cells}{tail}</tr>")
    notes = "".join(f"<li>{_e(n)}</li>" for n in solver_notes(groups) + error_notes(groups))
    table = (
        f'<div class="scroll"><table class="results"><thead><tr>{top}</tr><tr>{names}</tr></thead>'
        f"<tbody>{''.join(body)}</tbody></table></div>"
    )
    legend = (
        "<p class=note>Value, with its 95 % bootstrap interval over scenes below it; ratios pooled over fruit; "
        "<b>bold</b> = best per dataset (distance and makespan: among the rows that harvest the most at "
        "δ=0.25). Errors = samples with no usable reply, in no metric; – = no value (every sample errored).</p>"
    )
    return headline_html(groups, best) + table + legend + (f'<ul class="notes">{notes}</ul>' if notes else "")


HEADLINE = f"harvested@{min(DELTAS)}"  # the headline metric: harvested at the tightest δ


def headline_html(groups: list[Group], best: set[tuple[int, int]]) -> str:
    """On a narrow screen (CSS), the headline metric of every row before the full table, which
    scrolls sideways: the row's name (its other fields below it) and the value with its interval."""
    j = [m.name for m in METRICS].index(HEADLINE)
    spec = list(METRICS)[j]
    rows = []
    for i, g in enumerate(groups):
        name, *rest = [v for _, v in g.keys]
        more = f'<span class="ci">{_e(" · ".join(rest))}</span>' if rest else ""
        rows.append(f'<tr><td class="t"><span class="v">{_e(name)}</span>{more}</td>'
                    f"{_metric_cell(metric_cells(g)[j], (i, j) in best)}</tr>")  # fmt: skip
    return (
        '<div class="headline"><table class="results"><thead><tr><th class="t">Row</th>'
        f'<th class="n" data-headline>{_e(spec.label)}</th></tr></thead><tbody>{"".join(rows)}</tbody></table>'
        "<p class=note>The headline metric first; the full table below scrolls sideways.</p></div>"
    )


# ---------------------------------------------------------------- other sections


def comparisons_html(data: ReportData) -> str:
    parts = []
    if data.paired:
        head, rows = paired_table(data.paired)
        parts.append(
            "<h3>Each condition against the full prompt (paired over scenes)</h3>"
            + _simple_table(head, rows)
            + "<p class=note>Condition minus V1 (no zones, no depth) for the same model on the same scenes; "
            "[95 % paired bootstrap interval]; * = the interval excludes 0.</p>"
        )
    if data.variants:
        head = ["Variant", "Dataset", "Models", *(m.label for m in METRICS)]
        parts.append("<h3>Mean ± std across models</h3>" + _simple_table(head, data.variants))
    return "".join(parts) or "<p>No prompt conditions to compare in this run (one condition per model).</p>"


def failures_html(data: ReportData) -> str:
    from harvestbench.records import unscored

    missing = unscored(list(data.records))
    older = (f"<p class=note>{missing} scored records were written before failure breakdowns were stored "
             f"(record schema 2 or older) and are not in this analysis; run <code>harvestbench rescore "
             f"{_e(data.run_dir)}</code> to add them.</p>") if missing else ""  # fmt: skip
    if not data.failures:
        return older + "<p>No plans to analyse.</p>"
    head, rows = failure_table(data.failures)
    parked = [r.parking_note() for r in data.failures if r.parking_note()]
    parking = (f"<p class=note>{_e(PARKING_NOTE)}</p><ul class=notes>"
               + "".join(f"<li>{_e(n)}</li>" for n in parked) + "</ul>") if parked else ""  # fmt: skip
    reach = [r.reach_note() for r in data.failures if r.reach_note()]
    arrays = (f"<p class=note>{_e(REACH_NOTE.strip())}</p><ul class=notes>"
              + "".join(f"<li>{_e(n)}</li>" for n in reach) + "</ul>") if reach else ""  # fmt: skip
    return older + _number_table(head, rows, 2) + f"<p class=note>{_e(FAILURE_NOTE)}</p>" + parking + arrays


def perception_html(data: ReportData) -> str:
    from harvestbench.report.perception_table import PERCEPTION_NOTE, perception_table

    head, rows = perception_table(data.records)
    if not rows:
        return "<p>No Traditional pipeline in this run.</p>"
    return _number_table(head, rows, 2) + f"<p class=note>{_e(PERCEPTION_NOTE)}</p>"


def errors_html(data: ReportData) -> str:
    from harvestbench.records import error_summary

    lines = error_summary(list(data.records))
    skipped = _skipped(data.run_dir)
    out = "<h3>Errored samples</h3>"
    out += (
        "<ul>" + "".join(f"<li>{_e(x)}</li>" for x in lines) + "</ul>"
        if lines
        else "<p>None: every sample produced output.</p>"
    )
    out += "<h3>Models skipped</h3>"
    out += (
        "<ul>" + "".join(f"<li>{_e(n)}: {_e(w)}</li>" for n, w in skipped) + "</ul>"
        if skipped
        else "<p>None were skipped.</p>"
    )
    return out


def _skipped(run_dir: Path) -> list[tuple[str, str]]:
    """The models the last invocation skipped (model, why)."""
    calls = RunDir(run_dir).invocations()
    return list(calls[-1].skipped) if calls else []


def _defined_together(specs: Sequence[MetricSpec]) -> list[list[MetricSpec]]:
    """The metrics in order, those of one column group that differ only in their column's name
    (the three harvested ratios, by δ) together, to be defined once."""

    def generic(m: MetricSpec) -> tuple[str, ...]:
        return (m.group, m.definition.replace(m.sub, "δ") if m.sub else m.definition, m.unit, m.direction, m.kind)

    out: list[list[MetricSpec]] = []
    for m in specs:
        if out and m.group and generic(out[-1][0]) == generic(m):
            out[-1].append(m)
        else:
            out.append([m])
    return out


def definitions_html() -> str:
    rows = []
    for same in _defined_together(list(METRICS)):
        m = same[0]
        name = m.label if len(same) == 1 else f"{m.group} ({', '.join(x.sub for x in same)})"
        text = m.definition if len(same) == 1 else m.definition.replace(m.sub, "δ")
        rows.append(f"<dt>{_e(name)}</dt><dd>{_e(text)} <span class=meta>Unit: {_e(m.unit or 'count')}; "
                    f"{_e(m.direction)}; {'pooled over fruit' if m.kind == 'pooled' else 'mean over scenes'}."
                    "</span></dd>")  # fmt: skip
    why = (
        "<p class=note>Why detection and harvested differ: detection is judged in the image plane (does the "
        "waypoint project onto the fruit's box?) and ignores depth, so a waypoint at the right pixel but the "
        "wrong depth detects without harvesting; harvested@δ is a 3D distance, so a waypoint within δ of the "
        "fruit but projecting outside its (visible-part) box harvests without detecting. Either can be the "
        "larger.</p>"
    )
    return "<dl>" + "".join(rows) + "</dl>" + why


def datasets_html(data: ReportData) -> str:
    names = sorted({r.sample.dataset for r in data.records})
    items = [f"<li><b>{_e(n)}</b>: {_e(DATASET_NOTES.get(Path(n).name, 'a scene folder of the user'))}</li>"
             for n in names]  # fmt: skip
    return "<ul>" + "".join(items) + "</ul>"


def _revision(prov: Provenance) -> str:
    rev = prov.git_revision
    if not rev:
        return "unknown"
    dirty = prov.git_dirty
    state = "unknown whether clean" if dirty is None else ("with uncommitted changes" if dirty else "clean")
    return f"{rev} ({state})"


def _lock_fact(prov: Provenance) -> str:
    lock = prov.lock
    if lock is None:
        return "unknown (no lock file beside the installation)" if "lock" in prov.model_fields_set else "not recorded"
    diff = lock.get("differences")
    diff = diff if isinstance(diff, list) else []
    state = (
        "the installed set matches it"
        if lock.get("matches")
        else f"{len(diff)} differences: " + "; ".join(map(str, diff))
    )
    return f"{lock.get('file')} (sha256 {lock.get('sha256')}): {state}"


def provenance_html(data: ReportData) -> str:
    prov = RunDir(data.run_dir).provenance() or Provenance()
    facts = [
        ("package version", prov.package_version),
        ("prompt template version", prov.template_version),
        ("seed", prov.seed),
        ("git revision", _revision(prov)),
        ("lock", _lock_fact(prov)),
        ("python", " ".join(x for x in (prov.python, prov.python_build) if x) or None),
        ("platform", " ".join(x for x in (prov.platform, prov.machine) if x) or None),
        ("command", " ".join(prov.command)),
    ]
    deps = sorted(prov.dependencies.items())
    import yaml

    config = yaml.safe_dump(data.cfg, sort_keys=False) if data.cfg else "(no config.yaml)"
    return (
        _simple_table(["", ""], [(k, "unknown" if v is None else str(v)) for k, v in facts], "facts")
        + f"<details><summary>Installed distributions ({len(deps)})</summary>"
        + _simple_table(["package", "version"], [(k, str(v or "not installed")) for k, v in deps], "facts")
        + "</details>"
        + f"<h3>Resolved config</h3><pre class=config>{_e(config)}</pre>"
    )


def figures_html(figures: Sequence[Path]) -> str:
    out = []
    for p in figures:
        if p.suffix != ".png":
            continue
        src = "data:image/png;base64," + base64.b64encode(p.read_bytes()).decode()
        caption = FIGURE_CAPTIONS.get(p.stem.split("_")[0], p.stem)
        out.append(f'<figure><img alt="{_e(p.stem)}" src="{src}" tabindex="0"><figcaption>{_e(caption)} '
                   f"({_e(p.name)}; click to enlarge)</figcaption></figure>")  # fmt: skip
    return "".join(out) or "<p>No figures in this run's config.</p>"


# ---------------------------------------------------------------- page


def layouts_html(data: ReportData) -> str:
    """Makespan and harvested ratio by arm layout (`report.layouts`)."""
    from harvestbench.metric_table import metric
    from harvestbench.report.layouts import SHOWN, layout_table

    return "".join(
        f"<h3>{_e(metric(name).label)} by layout</h3>" + _number_table(*layout_table(data.records, name), 2)
        for name in SHOWN
    )


def html_page(data: ReportData) -> str:
    from harvestbench.report.batches_section import batches_html
    from harvestbench.report.layouts import has_layouts

    title = _e(data.cfg.get("name", data.run_dir.name))
    n_err = sum(not r.ok for r in data.records)
    layouts = {"layouts": ("Arm layouts", layouts_html(data))} if has_layouts(data.records) else {}
    batches = batches_html(data.run_dir)  # only a run with provider batches has the section
    sections = {
        "results": ("Results", results_html(data.groups, data.by)),
        **layouts,
        "comparisons": ("Comparisons", comparisons_html(data)),
        "failures": ("Failure analysis", failures_html(data)),
        "perception": ("Perception (Traditional pipelines)", perception_html(data)),
        "errors": ("Errors and skipped models", errors_html(data)),
        **({"batches": ("Provider batches", batches)} if batches is not None else {}),
        "definitions": ("Definitions", definitions_html()),
        "datasets": ("Dataset notes", datasets_html(data)),
        "provenance": ("Provenance", provenance_html(data)),
        "figures": ("Figures", figures_html(data.figures)),
        "scenes": ("Scenes", BROWSER_START + scene_list(data.records) + BROWSER_END),
    }
    nav = " · ".join(f'<a href="#{k}">{_e(t)}</a>' for k, (t, _) in sections.items())
    body = "".join(f'<section id="{k}"><h2>{_e(t)}</h2>{h}</section>' for k, (t, h) in sections.items())
    data_json = json.dumps(scene_payload(data.records), separators=(",", ":")).replace("</", "<\\/")
    description = str(data.cfg.get("description") or "").strip()
    lede = f"<p class=lede>{_e(description)}</p>" if description else ""
    errored = "none errored" if not n_err else f"{n_err} of them errored"
    intro = f"{lede}<p>{len(data.records)} samples, {errored}.</p><nav>{nav}</nav>"
    page = (
        HEAD.replace("%TITLE%", title)
        + f"<h1>HarvestBench: {title}</h1>{intro}{body}"
        + f'<script id="scene-data" type="application/json">{data_json}</script>'
        + SCRIPT
    )
    return page
