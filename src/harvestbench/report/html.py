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

from harvestbench.metric_table import METRICS
from harvestbench.records import Record
from harvestbench.report.failure_table import FAILURE_NOTE, FailureRow, failure_table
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
from harvestbench.report.scenes import scene_payload
from harvestbench.run_folder import Provenance, RunDir

SECTIONS = ("results", "comparisons", "failures", "errors", "definitions", "datasets", "provenance", "figures",
            "scenes")  # fmt: skip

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
}


@dataclass
class ReportData:
    run_dir: Path
    records: Sequence[Record]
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
    names = "".join(f'<th class="{"t" if i < len(by) else "n"}">{_e(c)}</th>' for i, c in enumerate(subs))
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
    return table + legend + (f'<ul class="notes">{notes}</ul>' if notes else "")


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
    return older + _simple_table(head, rows) + f"<p class=note>{_e(FAILURE_NOTE)}</p>"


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


def definitions_html() -> str:
    rows = [
        f"<dt>{_e(m.label)}</dt><dd>{_e(m.definition)} <span class=meta>Unit: {_e(m.unit or 'count')}; "
        f"{_e(m.direction)}; {'pooled over fruit' if m.kind == 'pooled' else 'mean over scenes'}.</span></dd>"
        for m in METRICS
    ]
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


def html_page(data: ReportData) -> str:
    title = _e(data.cfg.get("name", data.run_dir.name))
    n_err = sum(not r.ok for r in data.records)
    sections = {
        "results": ("Results", results_html(data.groups, data.by)),
        "comparisons": ("Comparisons", comparisons_html(data)),
        "failures": ("Failure analysis", failures_html(data)),
        "errors": ("Errors and skipped models", errors_html(data)),
        "definitions": ("Definitions", definitions_html()),
        "datasets": ("Dataset notes", datasets_html(data)),
        "provenance": ("Provenance", provenance_html(data)),
        "figures": ("Figures", figures_html(data.figures)),
        "scenes": ("Scenes", _BROWSER),
    }
    nav = " · ".join(f'<a href="#{k}">{_e(t)}</a>' for k, (t, _) in sections.items())
    body = "".join(f'<section id="{k}"><h2>{_e(t)}</h2>{h}</section>' for k, (t, h) in sections.items())
    data_json = json.dumps(scene_payload(data.records), separators=(",", ":")).replace("</", "<\\/")
    intro = (
        f"<p>{len(data.records)} samples ({n_err} errored). {_e(data.cfg.get('description', ''))}</p><nav>{nav}</nav>"
    )
    page = (
        _HEAD.replace("%TITLE%", title)
        + f"<h1>HarvestBench: {title}</h1>{intro}{body}"
        + f'<script id="scene-data" type="application/json">{data_json}</script>'
        + _SCRIPT
    )
    return page


_HEAD = """<!doctype html>
<html lang="en"><head><meta charset="utf-8">
<meta http-equiv="Content-Security-Policy" content="%CSP%">
<meta name="viewport" content="width=device-width, initial-scale=1">
<title>HarvestBench: %TITLE%</title>
<style>
body{font:14px system-ui,sans-serif;margin:1.2em;color:#222;max-width:1400px}
nav{margin:.5em 0 1em}nav a{color:#2060a0}
h2{border-bottom:1px solid #ccc;padding-bottom:2px;margin-top:1.4em}
.scroll{overflow-x:auto;max-width:100%}
table{border-collapse:collapse;font-size:12px}
th,td{border-bottom:1px solid #e3e3e3;padding:3px 5px;vertical-align:top}
table.results th,table.results td{text-align:right;white-space:nowrap}
table.results td.t,table.results th.t{text-align:left}
table.results tr>:first-child{position:sticky;left:0;background:#fff;z-index:1;text-align:left}
table.results th.grp{text-align:center;border-bottom:2px solid #999;font-weight:600}
table.results .v{display:block}
table.results .ci{display:block;font-size:10px;color:#777}
td.best .v{font-weight:700}
table.plain td,table.facts td{text-align:left}
.note{font-size:12px;color:#555;max-width:1000px}
dl dt{font-weight:600;margin-top:.4em}dl dd{margin:0 0 0 1.2em;max-width:1000px}.meta{color:#666}
pre.config{background:#f6f6f6;padding:6px;max-height:320px;overflow:auto;font-size:11px}
figure{display:block;margin:0 0 1.2em 0;max-width:100%}
figure img{max-width:100%;width:1100px;cursor:zoom-in;border:1px solid #eee}
figcaption{font-size:12px;color:#555}
figure img.big{position:fixed;inset:2%;width:96%;height:96%;object-fit:contain;background:#fff;z-index:10;
  cursor:zoom-out;box-shadow:0 0 0 100vmax rgba(0,0,0,.6)}
#browser{display:flex;gap:1em;align-items:flex-start;flex-wrap:wrap}
#scenes{flex:0 0 260px;height:560px;max-width:100%}
#view{flex:1 1 300px;min-width:0}
pre.metrics{white-space:pre-wrap;font-size:11px}
svg{max-width:100%;height:auto}
svg.top text{font-size:10px;fill:#666}
pre.reply{max-height:260px;overflow:auto;background:#f6f6f6;padding:6px;white-space:pre-wrap;font-size:11px}
.sample{border:1px solid #ddd;border-radius:6px;padding:6px;margin:6px 0}
.cats{font-size:11px;color:#444}
</style></head><body>
"""

# No network at view time: nothing but inline styles, inline scripts and data: images may load.
CSP = "default-src 'none'; img-src data:; style-src 'unsafe-inline'; script-src 'unsafe-inline'"
_HEAD = _HEAD.replace("%CSP%", CSP)

_BROWSER = """<div id="browser"><select id="scenes" size="20" aria-label="scenes"></select>
<div id="view"><div id="pictures"></div><div id="samples"></div></div></div>"""

_SCRIPT = """<script>
"use strict";
const SCENES = JSON.parse(document.getElementById("scene-data").textContent);
const COLORS = ["#1f77b4","#ff7f0e","#2ca02c","#d62728","#9467bd","#8c564b","#e377c2","#7f7f7f"];
const NS = "http://www.w3.org/2000/svg";
function el(tag, attrs, parent, ns) {
  const e = ns ? document.createElementNS(NS, tag) : document.createElement(tag);
  for (const [k, v] of Object.entries(attrs || {})) e.setAttribute(k, v);
  if (parent) parent.appendChild(e);
  return e;
}
function imageView(s, sample) {
  const svg = el("svg", {width: s.w, height: s.h, viewBox: `0 0 ${s.w} ${s.h}`, class: "overlay"}, null, true);
  el("image", {href: s.image, width: s.w, height: s.h}, svg, true);
  (s.fruit || []).forEach((f, i) => {
    if (f.u === null) return;
    const cat = sample.fruit_cat ? sample.fruit_cat[i] : "";
    const color = cat === "harvested" ? "lime" : cat === "missed" ? "red" : "cyan";
    el("circle", {cx: f.u, cy: f.v, r: 6, fill: "none", stroke: color, "stroke-width": 2}, svg, true);
  });
  sample.paths.forEach((arm, a) => {
    const seen = arm.filter(p => p.u !== null && p.u !== undefined);
    const pts = seen.map(p => `${p.u},${p.v}`).join(" ");
    if (pts) el("polyline", {points: pts, fill: "none", stroke: COLORS[a % 8], "stroke-width": 2}, svg, true);
    for (const p of seen) el("circle", {cx: p.u, cy: p.v, r: 3, fill: COLORS[a % 8]}, svg, true);
  });
  return svg;
}
function topView(s, sample) {
  const W = 320, H = 240, all = (s.fruit || []).concat(...sample.paths);
  const xs = all.map(p => p.x), ys = all.map(p => p.y);
  const x0 = Math.min(...xs, -1) - 0.1, x1 = Math.max(...xs, 1) + 0.1;
  const y0 = Math.min(...ys, 2) - 0.2, y1 = Math.max(...ys, 4) + 0.2;
  const X = x => (x - x0) / (x1 - x0) * W, Y = y => H - (y - y0) / (y1 - y0) * H;
  const svg = el("svg", {width: W, height: H, class: "top", viewBox: `0 0 ${W} ${H}`}, null, true);
  el("rect", {width: W, height: H, fill: "#fafafa", stroke: "#ccc"}, svg, true);
  for (const f of s.fruit || []) el("circle", {cx: X(f.x), cy: Y(f.y), r: 4, fill: "#c0392b"}, svg, true);
  sample.paths.forEach((arm, a) => {
    const pts = arm.map(p => `${X(p.x)},${Y(p.y)}`).join(" ");
    if (pts) el("polyline", {points: pts, fill: "none", stroke: COLORS[a % 8], "stroke-width": 1.5}, svg, true);
    for (const p of arm) el("circle", {cx: X(p.x), cy: Y(p.y), r: 2.5, fill: COLORS[a % 8]}, svg, true);
  });
  el("text", {x: 6, y: 14}, svg, true).textContent = "top view: X right, depth Y up; fruit red, arms coloured";
  return svg;
}
function counts(list) {
  const c = {};
  for (const x of list || []) c[x] = (c[x] || 0) + 1;
  return Object.entries(c).map(([k, v]) => `${k} ${v}`).join(", ");
}
function show(i) {
  const s = SCENES[i], pics = document.getElementById("pictures"), list = document.getElementById("samples");
  pics.textContent = ""; list.textContent = "";
  el("h3", {}, pics).textContent = `${s.dataset} / ${s.scene}`;
  s.samples.forEach((sample) => {
    const box = el("div", {class: "sample"}, list);
    const variant = sample.variant !== "-" ? ` ${sample.variant} zone ${sample.zone} depth ${sample.depth}` : "";
    el("b", {}, box).textContent = `${sample.method}${variant} (${sample.arms} arms)`;
    el("span", {}, box).textContent = ` status ${sample.status}, parse ${sample.parse_status}`;
    if (sample.fruit_cat) {
      el("div", {class: "cats"}, box).textContent =
        `fruit: ${counts(sample.fruit_cat)}; waypoints: ${counts(sample.wp_cat) || "none"}`;
    }
    const row = el("div", {}, box);
    if (s.image) row.appendChild(imageView(s, sample));
    row.appendChild(topView(s, sample));
    el("pre", {class: "metrics"}, box).textContent = JSON.stringify(sample.metrics).replaceAll(',"', ', "');
    if (sample.reply) el("pre", {class: "reply"}, box).textContent = sample.reply;
    if (sample.error) el("pre", {class: "reply"}, box).textContent = "error: " + sample.error;
  });
}
const sel = document.getElementById("scenes");
SCENES.forEach((s, i) => {
  el("option", {value: i}, sel).textContent = `${s.dataset} / ${s.scene} (${s.samples.length})`;
});
sel.addEventListener("change", () => show(Number(sel.value)));
if (SCENES.length) { sel.value = "0"; show(0); }
for (const img of document.querySelectorAll("figure img")) {
  img.addEventListener("click", () => img.classList.toggle("big"));
  img.addEventListener("keydown", (e) => { if (e.key === "Enter" || e.key === "Escape") img.classList.toggle("big"); });
}
const root = document.documentElement;
document.body.setAttribute("data-scroll-width", String(root.scrollWidth));
document.body.setAttribute("data-client-width", String(root.clientWidth));
document.body.setAttribute("data-rendered", "yes");
</script></body></html>
"""
