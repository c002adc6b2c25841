"""Paired comparisons: each prompt condition against the full prompt, per model and dataset.

A condition is (variant, zone, depth); the baseline is (V1, none, none). Samples are paired on
(scene, arms, repeat): the same scene answered under both conditions by the same model, so the
scene-to-scene spread cancels. The interval is a paired bootstrap over those scenes (the same
resamples for both sides); a difference whose interval excludes 0 is marked.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from harvestbench.metric_table import METRICS, Estimate, MetricSpec, metric, paired_difference_parts
from harvestbench.report.compact import Row

BASELINE = ("V1", "none", "none")
COMPARED = ("harvested@0.25", "detection", "order_violation", "trajectory_distance_m")


@dataclass(frozen=True)
class PairedRow:
    method: str
    dataset: str
    condition: tuple[str, str, str]
    n_pairs: int
    diffs: dict[str, Estimate]

    def excludes_zero(self, name: str) -> bool:
        e = self.diffs[name]
        return e.lo > 0 or e.hi < 0


def _condition(rec: Row) -> tuple[str, str, str]:
    return (rec.sample.variant, rec.sample.zone, rec.sample.depth)


def paired_rows(records: Sequence[Row], compared: Sequence[str] = COMPARED) -> list[PairedRow]:
    """Every (model, dataset, condition) with paired scenes against the baseline condition."""
    by: dict[tuple[str, str, tuple[str, str, str]], dict[tuple[str, int, int, str, int], Row]] = {}
    for r in records:
        if r.ok and r.sample.kind == "model":
            key = (r.method, r.sample.dataset, _condition(r))
            s = r.sample  # the same robot on both sides (an arm array's layout and partition too)
            by.setdefault(key, {})[(s.scene, s.arms, s.rows, s.partition, s.repeat)] = r
    specs: list[MetricSpec] = [metric(n) for n in compared]
    out = []
    for (method, dataset, cond), recs in sorted(by.items()):
        base = by.get((method, dataset, BASELINE))
        if cond == BASELINE or base is None:
            continue
        keys = sorted(set(recs) & set(base))
        if not keys:
            continue
        a, b = _parts([base[k] for k in keys]), _parts([recs[k] for k in keys])  # every row here is ok
        diffs = {s.name: paired_difference_parts(s, _of(a, s), _of(b, s)) for s in specs}
        out.append(PairedRow(method, dataset, cond, len(keys), diffs))
    return out


def _parts(rows: Sequence[Row]) -> np.ndarray:
    """The rows' `scene_parts` (rows x metrics x 2)."""
    data = b"".join(r.parts for r in rows if r.parts is not None)
    return np.frombuffer(data, float).reshape(-1, len(METRICS), 2)


def _of(parts: np.ndarray, spec: MetricSpec) -> np.ndarray:
    """One metric's (numerator, denominator) rows."""
    return np.ascontiguousarray(parts[:, [m.name for m in METRICS].index(spec.name)])


def _fmt(e: Estimate, spec: MetricSpec) -> str:
    k, d = (100.0, 1) if spec.unit == "%" else (1.0, 2)
    return f"{k * e.value:+.{d}f} [{k * e.lo:+.{d}f}, {k * e.hi:+.{d}f}]"


def paired_table(rows: Sequence[PairedRow], compared: Sequence[str] = COMPARED) -> tuple[list[str], list[list[str]]]:
    """(header, rows) of cells; a difference whose interval excludes 0 ends with ' *'."""
    specs = [metric(n) for n in compared]
    head = ["Model", "Dataset", "Condition", "Pairs", *(f"Δ {s.label}" for s in specs)]
    body = []
    for r in rows:
        cond = " ".join(c for c, b in zip(r.condition, BASELINE, strict=True) if c != b) or "V1"
        cells = [_fmt(r.diffs[s.name], s) + (" *" if r.excludes_zero(s.name) else "") for s in specs]
        body.append([r.method, r.dataset, cond, str(r.n_pairs), *cells])
    return head, body


def paired_markdown(rows: Sequence[PairedRow]) -> str:
    if not rows:
        return ""
    from harvestbench.report.rows import markdown_table

    note = (
        "Each condition minus the full prompt (V1, no zones, no depth) for the same model on the same scenes; "
        "[95 % paired bootstrap interval over scenes]; * = the interval excludes 0."
    )
    return markdown_table(*paired_table(rows), note)
