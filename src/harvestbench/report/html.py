"""`report.html`: one self-contained file (tables, figures, a per-scene browser); no network at
view time. Scene data is embedded as JSON and rendered on demand, one scene at a time, so runs
with thousands of samples stay responsive."""

from __future__ import annotations

import base64
import html
import json
from collections.abc import Sequence
from pathlib import Path
from typing import Any

from harvestbench.records import Record
from harvestbench.report.build import Group, _lead, _tail, error_notes, header, label, metric_cells, solver_notes
from harvestbench.report.figures import plan_points

THUMB_W = 480
REPLY_CHARS = 20000


def _table_html(groups: list[Group], by: Sequence[str]) -> str:
    n_text = len(by)
    head = "".join(f'<th class="{"t" if i < n_text else "n"}">{html.escape(c)}</th>' for i, c in enumerate(header(by)))
    rows = []
    for g in groups:
        cells = [html.escape(c) for c in [*(v for _, v in g.keys), *_lead(g), *metric_cells(g), *_tail(g)]]
        tds = "".join(f'<td class="{"t" if i < n_text else "n"}">{c}</td>' for i, c in enumerate(cells))
        rows.append(f"<tr>{tds}</tr>")
    notes = "".join(f"<li>{html.escape(n)}</li>" for n in solver_notes(groups) + error_notes(groups))
    table = f'<table class="results"><thead><tr>{head}</tr></thead><tbody>{"".join(rows)}</tbody></table>'
    return table + (f'<ul class="notes">{notes}</ul>' if notes else "")


def _thumb(scene: Any) -> tuple[str, float]:
    import cv2

    rgb = scene.rgb()
    scale = min(1.0, THUMB_W / rgb.shape[1])
    small = cv2.resize(rgb, (round(rgb.shape[1] * scale), round(rgb.shape[0] * scale)), interpolation=cv2.INTER_AREA)
    _, buf = cv2.imencode(".jpg", small[:, :, ::-1], [cv2.IMWRITE_JPEG_QUALITY, 80])
    return "data:image/jpeg;base64," + base64.b64encode(buf.tobytes()).decode(), scale


def _scene_payload(records: Sequence[Record]) -> list[dict[str, Any]]:
    from harvestbench.scene import SceneError, load_scene

    by_scene: dict[tuple[str, str], list[Record]] = {}
    for r in records:
        by_scene.setdefault((r.sample.dataset, r.sample.scene), []).append(r)
    out = []
    for (ds, sid), recs in sorted(by_scene.items()):
        folder = recs[0].scene_dir
        try:
            scene = load_scene(folder) if folder else None
        except SceneError:
            scene = None
        item: dict[str, Any] = {"dataset": ds, "scene": sid, "samples": []}
        try:
            thumb = _thumb(scene) if scene is not None else None
        except SceneError:
            thumb = None  # an unreadable image: the browser shows the top view only
        if scene is not None and thumb is not None:
            img, scale = thumb
            cam: Any = scene.camera
            item.update(
                image=img,
                w=round(cam.width * scale),
                h=round(cam.height * scale),
                fruit=[_proj(cam, f.center, scale) for f in scene.fruits],
            )
        else:
            scale, cam = 1.0, None
            if scene is not None:
                item["fruit"] = [{"x": f.center[0], "y": f.center[1], "z": f.center[2]} for f in scene.fruits]
        for r in recs:
            arms = plan_points(r)
            m = r.metrics or {}
            item["samples"].append(
                {
                    "method": label(r),
                    "variant": r.sample.variant,
                    "zone": r.sample.zone,
                    "depth": r.sample.depth,
                    "arms": r.sample.arms,
                    "status": r.status,
                    "parse_status": r.parse_status,
                    "reply": (r.reply or "")[:REPLY_CHARS],
                    "error": r.error,
                    "metrics": {k: m.get(k) for k in ("detection_ratio", "harvested_ratio", "order_violation",
                                                       "kinematic_collision", "trajectory_distance_m", "makespan_s")},
                    "paths": [[_proj(cam, p, scale) if cam else {"x": p[0], "y": p[1], "z": p[2]} for p in arm
                               if len(p) == 3] for arm in arms],
                }
            )  # fmt: skip
        out.append(item)
    return out


def _proj(cam: Any, p: Sequence[float], scale: float) -> dict[str, Any]:
    uv = cam.project(tuple(p))
    return {
        "x": round(float(p[0]), 4),
        "y": round(float(p[1]), 4),
        "z": round(float(p[2]), 4),
        "u": None if uv is None else round(uv[0] * scale, 1),
        "v": None if uv is None else round(uv[1] * scale, 1),
    }


def write_html(
    run_dir: Path,
    records: Sequence[Record],
    groups: list[Group],
    by: Sequence[str],
    summary: str,
    figures: Sequence[Path],
    cfg: dict[str, Any],
) -> Path:
    figs = []
    for p in figures:
        if p.suffix == ".png":
            b64 = base64.b64encode(p.read_bytes()).decode()
            figs.append(f'<figure><img alt="{html.escape(p.stem)}" src="data:image/png;base64,{b64}"><figcaption>'
                        f"{html.escape(p.stem)}</figcaption></figure>")  # fmt: skip
    data = json.dumps(_scene_payload(records), separators=(",", ":")).replace("</", "<\\/")
    title = html.escape(str(cfg.get("name", run_dir.name)))
    page = (
        _TEMPLATE.replace("%TITLE%", title)
        .replace("%NREC%", str(len(records)))
        .replace("%TABLE%", _table_html(groups, by))
        .replace("%VARIANTS%", "" if not summary else f"<h2>Variants</h2><pre>{html.escape(summary)}</pre>")
        .replace("%FIGURES%", "".join(figs))
        .replace("%DATA%", data)
    )
    out = run_dir / "report.html"
    out.write_text(page, encoding="utf-8")
    return out


_TEMPLATE = """<!doctype html>
<html lang="en"><head><meta charset="utf-8"><title>HarvestBench: %TITLE%</title>
<style>
body{font:14px system-ui,sans-serif;margin:1.5em;color:#222}
table.results{border-collapse:collapse;font-size:12px}
.results th,.results td{border-bottom:1px solid #ddd;padding:3px 6px;text-align:right;white-space:nowrap}
.results td.t,.results th.t{text-align:left}
figure{display:inline-block;margin:0 1em 1em 0}figure img{max-width:720px}
#browser{display:flex;gap:1em;align-items:flex-start}
#scenes{flex:0 0 280px;height:560px}
#view{flex:1 1 auto;min-width:0}
pre.metrics{white-space:pre-wrap;font-size:11px}
svg.top text{font-size:10px;fill:#666}
pre.reply{max-height:260px;overflow:auto;background:#f6f6f6;padding:6px;white-space:pre-wrap;font-size:11px}
.sample{border:1px solid #ddd;border-radius:6px;padding:6px;margin:6px 0}
</style></head><body>
<h1>HarvestBench: %TITLE%</h1>
<p>%NREC% samples. Values are pooled over fruit with [95 % bootstrap intervals over scenes].</p>
<h2>Results</h2>
%TABLE%
%VARIANTS%
<h2>Figures</h2>
%FIGURES%
<h2>Scenes</h2>
<div id="browser"><select id="scenes" size="20" aria-label="scenes"></select>
<div id="view"><div id="pictures"></div><div id="samples"></div></div></div>
<script id="scene-data" type="application/json">%DATA%</script>
<script>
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
  for (const f of s.fruit) {
    if (f.u === null) continue;
    el("circle", {cx: f.u, cy: f.v, r: 6, fill: "none", stroke: "cyan", "stroke-width": 2}, svg, true);
  }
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
  const svg = el("svg", {width: W, height: H, class: "top"}, null, true);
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
function show(i) {
  const s = SCENES[i], pics = document.getElementById("pictures"), list = document.getElementById("samples");
  pics.textContent = ""; list.textContent = "";
  el("h3", {}, pics).textContent = `${s.dataset} / ${s.scene}`;
  s.samples.forEach((sample, k) => {
    const box = el("div", {class: "sample"}, list);
    const variant = sample.variant !== "-" ? ` ${sample.variant} zone ${sample.zone} depth ${sample.depth}` : "";
    el("b", {}, box).textContent = `${sample.method}${variant} (${sample.arms} arms)`;
    el("span", {}, box).textContent = ` status ${sample.status}, parse ${sample.parse_status}`;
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
document.body.setAttribute("data-rendered", "yes");
</script></body></html>
"""
