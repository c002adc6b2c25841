"""The report's rows: one compact row per sample, made in one streaming pass over records.jsonl.

A report never holds the parsed records. `load_rows` reads the records file once, record by
record, and keeps of each only what the tables, figures, failure, perception and layout tables and
paired comparisons read: the identity fields (shared strings), status and error, the row name,
every metric's (numerator, denominator) for aggregation (`metric_table.scene_parts`, packed
floats), tokens and cost, the planner's status, the failure breakdown summed by category, the
perception summary, and the byte offset of the record's line. The latest record of each key wins
during the pass (a key's row index). What only the scene browser, the qualitative figure and a
user's own figure show (replies, plans, per-card metrics) is read again from those offsets
(`full_records`), for the records shown only.
"""

from __future__ import annotations

import sys
from array import array
from collections import Counter
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any, NamedTuple

from harvestbench.failures import OUT_OF_REACH
from harvestbench.methods import planner_label
from harvestbench.metric_table import scene_parts
from harvestbench.record_parts import PerceptionRecord, SceneMetrics
from harvestbench.records import RECORDS, Record, iter_records, latest_by_key, records_at

LIFTED = " + depth lifting"  # the derived row of a model scored with depth-lifted waypoints as well


class RowSample:
    """A record's `Sample` as the report reads it: the same fields, as plain slots."""

    __slots__ = ("arms", "dataset", "depth", "fruit_group", "kind", "method", "partition", "repeat",
                 "response_format", "rows", "scene", "scene_dir", "variant", "zone")  # fmt: skip

    def __init__(self, fields: dict[str, Any]) -> None:
        for name in self.__slots__:
            value = fields[name]
            setattr(self, name, sys.intern(value) if isinstance(value, str) else value)

    dataset: str
    scene: str
    fruit_group: str
    method: str
    kind: str
    variant: str
    zone: str
    depth: str
    arms: int
    repeat: int
    response_format: str
    scene_dir: str
    rows: int
    partition: str


class SolverBrief(NamedTuple):
    """What the tables read of a planner's report."""

    planner: object
    status: object
    parking_waypoints: object  # as the report wrote it (an int for the optimal planner's parking fallback)


class BreakdownBrief(NamedTuple):
    """A stored failure breakdown, counted by category (the failure table sums these)."""

    fruit: tuple[tuple[str, int], ...]
    waypoints: tuple[tuple[str, int], ...]
    out_of_reach_by_arm: tuple[tuple[str, int], ...]  # arm arrays: the arm (`Arm_k (row r, col c)`) of each


@dataclass(frozen=True, slots=True)
class PerceptionBrief:
    """What the perception table pools of one record's `perception`."""

    label: str
    n_gt: int
    n_det: int
    matched: int
    region_matched: int
    region_in: int
    center_errors_m: tuple[float, ...]
    classes: tuple[tuple[str, int, int], ...]  # (visible-fraction class, n_gt, matched)


class Source:
    """Where the rows' full records are read again: the records file (by byte offset), or a list
    of records held in memory (by index; `rows_of`)."""

    def __init__(self, path: Path | None = None, records: Sequence[Record] = ()) -> None:
        self.path = path
        self.records = records

    def read(self, offsets: Sequence[int]) -> list[Record]:
        if self.path is None:
            return [self.records[i] for i in offsets]
        return records_at(self.path, offsets)


class Row:
    """One sample of the report (a record's compact form; see the module docstring)."""

    __slots__ = ("breakdown", "cost_usd", "depth_errors_m", "error", "error_kind", "key", "label",
                 "lateral_errors_m", "lifted", "n_gt", "offset", "parts", "perception", "sample", "scene_dir",
                 "solver", "source", "status", "tokens")  # fmt: skip

    key: str
    sample: RowSample
    scene_dir: str | None
    status: str
    error_kind: str | None
    error: str | None
    label: str  # the table's row name (`rows.label`)
    parts: bytes | None  # `scene_parts` of a scored sample, packed doubles; None: not scored
    n_gt: int
    tokens: int | None  # a model's total tokens; None: unknown (or a planner)
    cost_usd: float | None
    solver: SolverBrief | None
    breakdown: BreakdownBrief | None  # a scored sample's stored breakdown; None: none (or not scored)
    perception: PerceptionBrief | None
    lateral_errors_m: bytes | None  # packed doubles, kept only when asked (the errors figure)
    depth_errors_m: bytes | None
    source: Source
    offset: int
    lifted: bool

    @property
    def method(self) -> str:
        return self.sample.method

    @property
    def ok(self) -> bool:
        """A `done` sample with metrics: it takes part in aggregates (`Record.ok`)."""
        return self.parts is not None


def _packed(values: Sequence[float]) -> bytes:
    return array("d", values).tobytes()


def unpacked(data: bytes | None) -> list[float]:
    """Packed doubles of a row as floats."""
    return array("d", data or b"").tolist()


def record_label(kind: str, method: str, perception: PerceptionRecord | None) -> str:
    """The row name: a model's name, a planner's label, or a Traditional pipeline's own label."""
    if kind != "planner":
        return method
    pipeline = perception.pipeline if perception is not None else None
    return str(pipeline["label"]) if isinstance(pipeline, dict) and "label" in pipeline else planner_label(method)


class _Shared:
    """One object per distinct value of the small summaries many rows repeat."""

    def __init__(self) -> None:
        self.seen: dict[Any, Any] = {}

    def __call__(self, value: Any) -> Any:
        if value is None:
            return None
        return self.seen.setdefault((type(value), value), value)


def _counted(items: Sequence[str]) -> tuple[tuple[str, int], ...]:
    return tuple((sys.intern(k), n) for k, n in Counter(items).items())


def _breakdown(rec: Record) -> BreakdownBrief | None:
    b = rec.breakdown if rec.ok else None
    if b is None:
        return None
    reach: tuple[tuple[str, int], ...] = ()
    if rec.sample.rows > 1 and rec.plan is not None and OUT_OF_REACH in b.waypoints:
        robot = rec.robot_config()
        arms = [k for k, arm in enumerate(rec.plan.arm_waypoints()) for _ in arm]
        if len(arms) == len(b.waypoints):
            reach = _counted([robot.arm_name(k) for k, c in zip(arms, b.waypoints, strict=True) if c == OUT_OF_REACH])
    return BreakdownBrief(_counted(b.fruit), _counted(b.waypoints), reach)


def _solver(rec: Record) -> SolverBrief | None:
    s = rec.solver
    if s is None:
        return None
    parks = s.get("parking_waypoints")
    if not (parks is None or isinstance(parks, int | float | str)):  # a JSON list or object: its truth alone
        parks = "(not a count)" if parks else ""
    return SolverBrief(s.get("planner"), s.get("status"), parks)


def _int(v: object) -> int:
    return int(v) if isinstance(v, int | float) else 0


def _perception(rec: Record) -> PerceptionBrief | None:
    per = rec.perception
    if per is None:
        return None
    acc, region = per.accuracy, per.labelled_region
    by_vis = acc.get("recall_by_visibility")
    classes = tuple(
        (sys.intern(c), _int(v.get("n_gt")), _int(v.get("matched")))
        for c, v in (by_vis.items() if isinstance(by_vis, dict) else [])
        if isinstance(v, dict)
    )
    return PerceptionBrief(
        sys.intern(str(per.pipeline.get("label", rec.method))), _int(acc.get("n_gt")),
        _int(acc.get("n_detections")), _int(acc.get("matched_iou50")), _int(region.get("matched")),
        _int(region.get("in_region")), tuple(per.center_errors_m), classes,
    )  # fmt: skip


def _intern(s: str | None) -> str | None:
    return None if s is None else sys.intern(s)


def _row(rec: Record, source: Source, offset: int, share: _Shared, errors: bool) -> Row:
    row = Row()
    row.key, row.sample = rec.key, RowSample({**rec.sample.__dict__})
    row.scene_dir, row.status = _intern(rec.scene_dir), sys.intern(rec.status)
    row.error_kind, row.error = _intern(rec.error_kind), _intern(rec.error)
    row.label = sys.intern(record_label(rec.sample.kind, rec.method, rec.perception))
    row.tokens = rec.usage.total_tokens if rec.usage else None
    row.cost_usd, row.solver = rec.cost_usd, share(_solver(rec))
    row.breakdown, row.perception = share(_breakdown(rec)), _perception(rec)
    row.source, row.offset, row.lifted = source, offset, False
    _score(row, rec.metrics if rec.ok else None, errors)
    return row


def _score(row: Row, m: SceneMetrics | None, errors: bool) -> None:
    row.parts = None if m is None else _packed(scene_parts(m))
    row.n_gt = 0 if m is None else int(m["n_gt"])
    keep = errors and m is not None
    row.lateral_errors_m = _packed(m.lateral_errors_m) if keep and m is not None else None
    row.depth_errors_m = _packed(m.depth_errors_m) if keep and m is not None else None


def _lifted(rec: Record, row: Row, errors: bool) -> Row | None:
    """The derived row "<model> + depth lifting" of a model record scored with depth-lifted
    waypoints as well (None where it was not)."""
    lifted = rec.metrics_depth_lifted
    if not (rec.ok and lifted is not None and "n_harvested" in lifted):
        return None
    out = Row()
    for name in Row.__slots__:
        setattr(out, name, getattr(row, name))
    out.key, out.lifted = rec.key + "-lifted", True
    out.sample = RowSample({**rec.sample.__dict__, "method": rec.method + LIFTED})
    out.label = sys.intern(record_label(rec.sample.kind, out.sample.method, rec.perception))
    _score(out, lifted, errors)
    return out


def load_rows(run_dir: Path, errors: bool = False) -> list[Row]:
    """The latest record of every sample as a row, by key, each followed by its depth-lifted
    row where it has one (`load_records`' order); `errors`: keep the per-fruit lateral and depth
    errors (the errors figure's medians need every one)."""
    source, share = Source(run_dir / RECORDS), _Shared()
    at: dict[str, int] = {}
    pairs: list[tuple[Row, Row | None]] = []
    for offset, rec in iter_records(run_dir):
        row = _row(rec, source, offset, share, errors)
        pair = (row, _lifted(rec, row, errors))
        if rec.key in at:
            pairs[at[rec.key]] = pair
        else:
            at[rec.key] = len(pairs)
            pairs.append(pair)
    return [r for k in sorted(at) for r in pairs[at[k]] if r is not None]


def load_records(run_dir: Path) -> list[Record]:
    """`load_rows` as full records, all held (a user's figure is given these)."""
    from harvestbench.records import read_records

    recs = latest_by_key(read_records(run_dir))
    out: list[Record] = []
    for k in sorted(recs):
        out.append(recs[k])
        if (lifted := lifted_record(recs[k])) is not None:
            out.append(lifted)
    return out


def lifted_record(rec: Record) -> Record | None:
    """The depth-lifted record of a model record scored that way as well (None where it was not)."""
    lifted = rec.metrics_depth_lifted
    if not (rec.ok and lifted is not None and "n_harvested" in lifted):
        return None
    sample = rec.sample.model_copy(update={"method": rec.method + LIFTED})
    return rec.model_copy(update={"key": rec.key + "-lifted", "sample": sample, "metrics": lifted})


def rows_of(records: Sequence[Record], errors: bool = True) -> list[Row]:
    """Rows of records held in memory, in their order (no latest-by-key, no derived rows: the
    records are taken as a report's records, e.g. `load_records`')."""
    source, share = Source(records=records), _Shared()
    rows = []
    for i, rec in enumerate(records):
        row = _row(rec, source, i, share, errors)
        row.key = rec.key
        rows.append(row)
    return rows


def full_records(rows: Sequence[Row]) -> list[Record]:
    """The full records of these rows, read again (a derived row's as `lifted_record` makes it),
    in the rows' order."""
    out: list[Record] = []
    by_source: dict[int, list[int]] = {}
    for i, r in enumerate(rows):
        by_source.setdefault(id(r.source), []).append(i)
    got: dict[int, Record] = {}
    for idx in by_source.values():
        source = rows[idx[0]].source
        order = sorted(idx, key=lambda i: rows[i].offset)  # one forward pass over the file
        for i, rec in zip(order, source.read([rows[i].offset for i in order]), strict=True):
            got[i] = (lifted_record(rec) or rec) if rows[i].lifted else rec
    out = [got[i] for i in range(len(rows))]
    return out
