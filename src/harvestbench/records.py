"""Run records (docs/spec.md section 8): the typed `Record`, its writer (append, fsync, torn-line repair) and reader.

One record per sample. `done`: the sample produced output (a planner's plan, or a model's reply
whatever it says; its parsed plan, metrics and failure breakdown are kept, computed once when it
was scored). `error`: no output was obtained; the record names the kind and a one-line reason and
has no metrics. The record's parts are typed (`record_parts`). Records of older versions are read
and upgraded in memory with what needs no scene and no parser: schema 1 (no `schema` field,
status `failed`, no parsed plan for model replies, no robot parameters) and schema 2 (no stored
breakdown); `harvestbench rescore` re-parses and re-scores them and writes the current schema.
"""

from __future__ import annotations

import gc
import json
from collections.abc import Callable, Iterator, Sequence
from pathlib import Path
from typing import Any, Literal, Protocol

from pydantic import BaseModel, ConfigDict, Field, ValidationError

from harvestbench import robot as robot_defaults
from harvestbench.data.samples import Sample
from harvestbench.record_parts import (
    PerceptionRecord,
    PlanJSON,
    PlannerReportJSON,
    SceneMetrics,
    StoredBreakdown,
    UsageJSON,
)
from harvestbench.robot import Partition, RobotConfig

RECORD_SCHEMA = "harvestbench.record/3"
V2_SCHEMA = "harvestbench.record/2"
RECORDS = "records.jsonl"
Status = Literal["done", "error"]


class RobotParams(BaseModel):
    """The robot numbers of docs/spec.md section 3 that a run may set (the arm count is the sample's)."""

    model_config = ConfigDict(extra="forbid", frozen=True)
    speed: float = Field(default=robot_defaults.SPEED, gt=0, allow_inf_nan=False)  # per axis, m/s
    accel: float = Field(default=robot_defaults.ACCEL, gt=0, allow_inf_nan=False)  # per axis, m/s^2
    detach_time_s: float = Field(default=robot_defaults.DETACH_TIME_S, ge=0, allow_inf_nan=False)
    min_gap_m: float = Field(default=robot_defaults.MIN_GAP_M, ge=0, allow_inf_nan=False)  # Delta
    padding_m: float = Field(default=robot_defaults.PADDING_M, ge=0, allow_inf_nan=False)  # gamma

    def config(self, arms: int, rows: int = 1, partition: Partition = "equal_load") -> RobotConfig:
        return RobotConfig.uniform(
            arms, self.speed, self.accel, self.detach_time_s, self.min_gap_m, self.padding_m, rows, partition
        )


class Record(BaseModel):
    model_config = ConfigDict(extra="forbid", populate_by_name=True)

    schema_: Literal["harvestbench.record/3"] = Field(default="harvestbench.record/3", alias="schema")
    key: str
    sample: Sample
    scene_dir: str | None = None
    status: Status
    error_kind: str | None = None
    error: str | None = None  # one line
    robot: RobotParams = Field(default_factory=RobotParams)
    reply: str | None = None  # a model's raw reply
    plan: PlanJSON | None = None  # the plan that was scored (a planner's, or the parsed reply)
    parse_status: str | None = None
    metrics: SceneMetrics | None = None
    metrics_depth_lifted: SceneMetrics | None = None
    breakdown: StoredBreakdown | None = None  # None: written before schema 3 (`rescore` adds it)
    solver: PlannerReportJSON | None = None
    perception: PerceptionRecord | None = None
    usage: UsageJSON | None = None
    latency_s: float = 0.0
    cost_usd: float | None = None  # None: unknown
    cached: bool = False
    attempts: int = 0
    finish_reason: str | None = None
    request_id: str | None = None
    template_version: str | None = None
    prompt_sha256: str | None = None
    image_sha256: list[str] | None = None
    started_at: str | None = None
    finished_at: str | None = None

    @property
    def ok(self) -> bool:
        """A `done` record with metrics: it takes part in aggregates."""
        return self.status == "done" and self.metrics is not None

    @property
    def method(self) -> str:
        return self.sample.method

    def robot_config(self) -> RobotConfig:
        return self.robot.config(self.sample.arms, self.sample.rows, self.sample.partition)

    def to_json(self) -> dict[str, Any]:
        return self.model_dump(mode="json", by_alias=True)

    def to_line(self) -> str:
        """One strict-JSON line (no NaN or Infinity: a non-finite number is a bug, raised here)."""
        return json.dumps(self.to_json(), sort_keys=True, allow_nan=False)

    @classmethod
    def from_json(cls, data: dict[str, Any]) -> Record:
        """A record of any schema version, upgraded to this one."""
        schema = data.get("schema")
        if schema != RECORD_SCHEMA:
            data = {**(data if schema == V2_SCHEMA else _upgrade_v1(data)), "schema": RECORD_SCHEMA}
        return cls.model_validate(data)


_V1_DROP = ("model", "scene")  # fields of the `ask` record that schema 1 copied into run records


def _upgrade_v1(data: dict[str, Any]) -> dict[str, Any]:
    """A schema-1 record as schema 2 (a model's reply stays unparsed: `rescore` parses it)."""
    out = {k: v for k, v in data.items() if k not in _V1_DROP}
    if out.get("status") != "done" or out.get("metrics") is None:
        out["status"] = "error"
        out["metrics"] = None
        out.setdefault("error", "no output (schema-1 record)")
        out["error_kind"] = out.get("error_kind") or "unknown"
    try:  # schema-1 metrics that lack fields of today's: none until `rescore` scores the output again
        if out["metrics"] is not None:
            SceneMetrics.model_validate(out["metrics"])
    except ValidationError:
        out["metrics"] = None
    return out


class Outcome(Protocol):
    """What the error summaries read of a record (a `Record`, or a report's compact row)."""

    @property
    def status(self) -> str: ...
    @property
    def method(self) -> str: ...
    @property
    def error_kind(self) -> str | None: ...
    @property
    def error(self) -> str | None: ...
    @property
    def ok(self) -> bool: ...
    @property
    def breakdown(self) -> object: ...


def unscored(records: Sequence[Outcome]) -> int:
    """How many scored records have no stored breakdown (written before schema 3)."""
    return sum(rec.ok and rec.breakdown is None for rec in records)


def error_summary(records: Sequence[Outcome]) -> list[str]:
    """One line per (method, error kind) of the records that errored, with a sample reason."""
    groups: dict[tuple[str, str], list[str]] = {}
    for rec in records:
        if rec.status == "error":
            groups.setdefault((rec.method, rec.error_kind or "unknown"), []).append(rec.error or "")
    return [f"{method}: {len(msgs)} x {kind} (e.g. {msgs[0][:160]})" for (method, kind), msgs in sorted(groups.items())]


# ---------------------------------------------------------------- reading and writing


def read_records(run_dir: Path) -> list[Record]:
    """Every intact record in file order; a torn last line (a killed run) is dropped, and so is a
    line that is not a record (named on stderr), so one bad line never hides the others."""
    robots: dict[RobotParams, RobotParams] = {}  # one object per distinct robot (frozen), not one per record
    out = []
    for _, rec in iter_records(run_dir):
        rec.robot = robots.setdefault(rec.robot, rec.robot)
        out.append(rec)
    return out


def iter_records(run_dir: Path) -> Iterator[tuple[int, Record]]:
    """`read_records` as a stream: each intact record with the byte offset of its line
    (`records_at` reads it again), one at a time, so a reader that keeps only what it needs of
    each holds no more than that."""
    import sys

    path = run_dir / RECORDS
    if not path.is_file():
        return
    # Tens of thousands of small objects: the cyclic collector would walk the reader's growing
    # list again and again (two thirds of the time); nothing read here forms a cycle.
    collecting = gc.isenabled()
    gc.disable()
    try:
        with path.open("rb") as fh:
            offset = 0
            for n, line in enumerate(fh, start=1):
                at, offset = offset, offset + len(line)
                try:
                    rec = _record_of_line(line)
                except (json.JSONDecodeError, UnicodeDecodeError):
                    continue
                except (ValidationError, TypeError, AttributeError, ValueError) as exc:
                    print(f"warning: {path}:{n}: not a record ({type(exc).__name__}); skipped", file=sys.stderr)
                    continue
                yield at, rec
    finally:
        if collecting:
            gc.enable()


def records_at(path: Path, offsets: Sequence[int]) -> list[Record]:
    """The records whose lines start at these byte offsets of a records file (from
    `iter_records`), in the order given."""
    out = []
    with path.open("rb") as fh:
        for at in offsets:
            fh.seek(at)
            out.append(_record_of_line(fh.readline()))
    return out


_CURRENT = f'"schema": "{RECORD_SCHEMA}"'.encode()


def _record_of_line(line: bytes) -> Record:
    """A line as written by `Record.to_line` is validated from its JSON text directly; any other
    (an older schema, a torn or foreign line) goes through `Record.from_json`."""
    if _CURRENT in line:
        try:
            return Record.model_validate_json(line)
        except ValidationError:
            pass
    return Record.from_json(json.loads(line))


def latest_by_key(records: list[Record]) -> dict[str, Record]:
    """The last record of each sample (an errored sample retried on resume has two)."""
    return {rec.key: rec for rec in records}


def finished_keys(run_dir: Path) -> set[str]:
    """The samples of a run folder whose latest record is `done` (never run again)."""
    return {k for k, r in latest_by_key(read_records(run_dir)).items() if r.status == "done"}


class RecordWriter:
    """Appends one JSON line per record (the driver is the only writer), by group commit: lines
    handed to `write` are appended by a writer thread in batches, one fsync per batch (every
    line that arrived while the previous batch was being synced), and each line's `then` is
    called, in order, only after its batch is on disk, so a record counts as done only once it
    is durable; a killed process loses at most lines whose `then` was never called. A batch that
    cannot be written whole (no space) is cut back off and its lines appended one by one, so the
    file never ends in a torn line and keeps every line that fits; the error is raised by the
    next `write` and by `close`, which writes what is queued and ends the thread."""

    def __init__(self, path: Path) -> None:
        import threading
        from collections import deque

        path.parent.mkdir(parents=True, exist_ok=True)
        self._repair(path)
        self.path = path
        self._queue: deque[tuple[str, Callable[[], None] | None]] = deque()
        self._wake = threading.Condition()
        self._error: BaseException | None = None
        self._closed = False
        self._thread = threading.Thread(target=self._commit_loop, name="record-writer", daemon=True)
        self._thread.start()

    @staticmethod
    def _repair(path: Path) -> None:
        """Cut a torn last line so the next record starts on its own line."""
        if not path.is_file() or path.stat().st_size == 0:
            return
        data = path.read_bytes()
        if data.endswith(b"\n"):
            return
        cut = data.rfind(b"\n") + 1
        with path.open("r+b") as fh:
            fh.truncate(cut)

    def write(self, record: Record | str, then: Callable[[], None] | None = None) -> None:
        """Queue a record (or its `to_line()`); `then` runs once it is on disk."""
        line = record if isinstance(record, str) else record.to_line()
        with self._wake:
            if self._error is not None:
                raise self._error
            if self._closed:
                raise ValueError("write to a closed RecordWriter")
            self._queue.append((line, then))
            self._wake.notify()

    def _commit_loop(self) -> None:
        while True:
            with self._wake:
                while not self._queue and not self._closed:
                    self._wake.wait()
                if not self._queue:
                    return
                batch = list(self._queue)
                self._queue.clear()
            try:
                _append_batch(self.path, [line for line, _ in batch])
                for _, then in batch:
                    if then is not None:
                        then()
            except BaseException as exc:  # no space, a failing callback: raised by write and close
                with self._wake:
                    self._error = exc
                    self._queue.clear()
                return

    def close(self) -> None:
        """Write what is queued, end the writer thread; raise its error, if it had one."""
        with self._wake:
            self._closed = True
            self._wake.notify()
        self._thread.join()
        err, self._error = self._error, None  # raised once (a second close is a no-op)
        if err is not None:
            raise err


def _append_batch(path: Path, lines: list[str]) -> None:
    """Append the lines with one fsync; if they cannot be written whole, they are cut back off
    and appended one by one (`atomic.append_line`), so every line that fits is kept."""
    from harvestbench.atomic import append_line, append_lines

    if len(lines) == 1:
        append_line(path, lines[0])
        return
    try:
        append_lines(path, lines)
        return
    except OSError:  # cut back off whole: keep every line that fits, one by one
        pass
    for line in lines:
        append_line(path, line)


def rewrite_records(run_dir: Path, records: list[Record]) -> None:
    """Replace the records file whole (rescore), atomically."""
    from harvestbench.atomic import write_text_atomic

    write_text_atomic(run_dir / RECORDS, "".join(rec.to_line() + "\n" for rec in records))
