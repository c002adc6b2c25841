"""The fixed parts of `report.html`: the head (its style sheet and content security policy), the
scene browser's frame and the page script that draws one scene at a time from the embedded JSON
(`report.html` builds the sections around them)."""

from __future__ import annotations

HEAD = """<!doctype html>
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
table.numbers th{vertical-align:bottom}
table.numbers td.n,table.numbers th.n{text-align:right;font-variant-numeric:tabular-nums}
table.numbers td.t,table.numbers th.t{text-align:left;white-space:nowrap}
table.numbers tr>:first-child{position:sticky;left:0;background:#fff;z-index:1}
table.results td.n{font-variant-numeric:tabular-nums}
.headline{display:none}
@media (max-width:640px){.headline{display:block}}
p.lede{font-size:15px;margin:.3em 0}
.note{font-size:12px;color:#555;max-width:1000px}
dl dt{font-weight:600;margin-top:.4em}dl dd{margin:0 0 0 1.2em;max-width:1000px}.meta{color:#666}
pre.config{background:#f6f6f6;padding:6px;max-height:320px;overflow:auto;font-size:11px}
figure{display:block;margin:0 0 1.2em 0;max-width:100%}
figure img{max-width:100%;width:1100px;cursor:zoom-in;border:1px solid #eee}
figcaption{font-size:12px;color:#555}
figure img.big{position:fixed;inset:2%;width:96%;height:96%;object-fit:contain;background:#fff;z-index:10;
  cursor:zoom-out;box-shadow:0 0 0 100vmax rgba(0,0,0,.6)}
#browser{display:flex;gap:1em;align-items:flex-start;flex-wrap:wrap}
#scenes{flex:0 0 260px;max-height:560px;max-width:100%;overflow-y:auto;list-style:none;margin:0;padding:0;
  border:1px solid #ccc}
#scenes button{display:block;width:100%;text-align:left;border:0;background:none;padding:3px 6px;
  font:inherit;font-size:12px;cursor:pointer}
#scenes button[aria-current="true"]{background:#2060a0;color:#fff}
#view{flex:1 1 300px;min-width:0}
.metrics{font-size:11px;color:#333;margin:4px 0}
svg{max-width:100%;height:auto}
svg.top text{font-size:10px;fill:#666}
pre.reply{max-height:260px;overflow:auto;background:#f6f6f6;padding:6px;white-space:pre-wrap;font-size:11px}
.sample{border:1px solid #ddd;border-radius:6px;padding:6px;margin:6px 0}
.cats{font-size:11px;color:#444}
</style></head><body>
"""

# No network at view time: nothing but inline styles, inline scripts and data: images may load.
CSP = "default-src 'none'; img-src data:; style-src 'unsafe-inline'; script-src 'unsafe-inline'"
HEAD = HEAD.replace("%CSP%", CSP)

# The scene list between them: one button per scene (`scenes.scene_list`), in the page itself.
BROWSER_START = '<div id="browser">'
BROWSER_END = '<div id="view"><div id="pictures"></div><div id="samples"></div></div></div>'


SCRIPT = """<script>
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
    const layout = sample.layout ? `, ${sample.layout}` : "";
    const of = sample.repeats > 1 ? `; repeat ${sample.repeat} shown, of ${sample.repeats} repeats` : "";
    el("b", {}, box).textContent = `${sample.method}${variant} (${sample.arms} arms${layout}${of})`;
    el("span", {}, box).textContent = ` status ${sample.status}, parse ${sample.parse_status}`;
    if (sample.fruit_cat) {
      el("div", {class: "cats"}, box).textContent =
        `fruit: ${counts(sample.fruit_cat)}; waypoints: ${counts(sample.wp_cat) || "none"}`;
    }
    const row = el("div", {}, box);
    if (s.image) row.appendChild(imageView(s, sample));
    row.appendChild(topView(s, sample));
    el("div", {class: "metrics"}, box).textContent = sample.metrics.map(([k, v]) => `${k} ${v}`).join("; ");
    if (sample.reply) el("pre", {class: "reply"}, box).textContent = sample.reply;
    if (sample.error) el("pre", {class: "reply"}, box).textContent = "error: " + sample.error;
  });
}
const buttons = Array.from(document.querySelectorAll("#scenes button"));
function pick(i) {
  buttons.forEach((b, k) => b.setAttribute("aria-current", String(k === i)));
  show(i);
}
buttons.forEach((b, i) => b.addEventListener("click", () => pick(i)));
if (SCENES.length) pick(0);
for (const img of document.querySelectorAll("figure img")) {
  img.addEventListener("click", () => img.classList.toggle("big"));
  img.addEventListener("keydown", (e) => { if (e.key === "Enter" || e.key === "Escape") img.classList.toggle("big"); });
}
const root = document.documentElement;
document.body.setAttribute("data-scroll-width", String(root.scrollWidth));
document.body.setAttribute("data-client-width", String(root.clientWidth));
const seen = Array.from(document.querySelectorAll("th[data-headline]")).filter((e) => {
  const r = e.getBoundingClientRect();
  return r.width > 0 && r.left >= 0 && r.right <= root.clientWidth;
});
document.body.setAttribute("data-headline-visible", seen.length ? "yes" : "no");
const numbers = Array.from(document.querySelectorAll("table.numbers td.n"));
const aligns = new Set(numbers.map((c) => getComputedStyle(c).textAlign));
document.body.setAttribute("data-number-align", [...aligns].join(" "));
const lines = Array.from(document.querySelectorAll("table.numbers td.t")).map((c) => {
  const r = document.createRange();
  r.selectNodeContents(c);
  return r.getClientRects().length;
});
document.body.setAttribute("data-name-lines", String(Math.max(0, ...lines)));
document.body.setAttribute("data-rendered", "yes");
</script></body></html>
"""
