"""The run folder's ledger of provider batches (`batches.jsonl`), so that a killed run loses no
batch and submits no sample twice.

One strict-JSON line per event, each appended whole and flushed to disk (`atomic.append_line`):

- `intent`: written before a batch is submitted: its client tag, the model (and its provider),
  the sample keys of its requests and the time;
- `submitted`: the provider's batch id, written as soon as it is known;
- `seen`: the batch's state as a poll read it (the provider's status word and request counts),
  written when it changed, at most once a minute per batch (`SEEN_EVERY_S`);
- `closed`: the batch's results are in the records (`phase` says how it ended), or it was never
  accepted (`refused`), or the provider lists no batch with its tag (`dropped`: the run was
  killed before the submission reached the provider).

An intent without a `submitted` line is looked up by its tag at the provider before anything
new is submitted (`experiments/batch_run.py`). A torn or foreign line is skipped."""

from __future__ import annotations

import json
import secrets
import time
from collections import Counter
from dataclasses import dataclass
from pathlib import Path

from harvestbench.atomic import append_line

BATCHES = "batches.jsonl"
SEEN_EVERY_S = 60.0  # a batch's changed state is written at most this often


def new_tag() -> str:
    """A client tag: unique per batch (letters and digits only)."""
    return "hb" + secrets.token_hex(8)


@dataclass
class LedgerEntry:
    tag: str
    model: str
    keys: list[str]
    at: float  # Unix seconds of the intent
    batch_id: str | None = None
    submitted_at: float | None = None
    closed: str | None = None  # how it was closed; None: open (in flight, or never looked up)
    provider: str | None = None  # None: a ledger written before the provider was recorded
    seen: str | None = None  # the provider's status word when a poll last wrote it
    seen_at: float | None = None
    counts: tuple[int | None, int | None, int | None] = (None, None, None)  # total, completed, failed then


class Ledger:
    """The ledger of the run folder `run_dir` (created on the first event)."""

    def __init__(self, run_dir: Path) -> None:
        self.path = run_dir / BATCHES

    def entries(self) -> list[LedgerEntry]:
        """Every batch of the ledger, in the order of its intents, with its later events applied."""
        out: dict[str, LedgerEntry] = {}
        if not self.path.exists():
            return []
        for line in self.path.read_text(encoding="utf-8", errors="replace").splitlines():
            try:
                ev = json.loads(line)
                tag, kind = ev["tag"], ev["event"]
                if kind == "intent":
                    out[tag] = LedgerEntry(tag, str(ev["model"]), [str(k) for k in ev["keys"]], float(ev["at"]))
                    out[tag].provider = str(ev["provider"]) if ev.get("provider") else None
                elif tag in out and kind == "seen":
                    e = out[tag]
                    e.seen, e.seen_at = str(ev["status"]), float(ev["at"])
                    e.counts = (_count(ev.get("total")), _count(ev.get("completed")), _count(ev.get("failed")))
                elif tag in out and kind == "submitted":
                    out[tag].batch_id, out[tag].submitted_at = str(ev["batch_id"]), float(ev["at"])
                elif tag in out and kind == "closed":
                    out[tag].closed = str(ev["phase"])
            except (ValueError, KeyError, TypeError):  # a torn last line, a foreign line
                continue
        return list(out.values())

    def _write(self, event: str, tag: str, **fields: object) -> None:
        self.path.parent.mkdir(parents=True, exist_ok=True)
        append_line(self.path, json.dumps({"event": event, "tag": tag, "at": time.time(), **fields}))

    def intent(self, tag: str, model: str, keys: list[str], provider: str | None = None) -> LedgerEntry:
        self._write("intent", tag, model=model, provider=provider, keys=keys)
        return LedgerEntry(tag, model, keys, time.time(), provider=provider)

    def submitted(self, entry: LedgerEntry, batch_id: str) -> None:
        self._write("submitted", entry.tag, batch_id=batch_id)
        entry.batch_id, entry.submitted_at = batch_id, time.time()

    def seen(self, entry: LedgerEntry, status: str, total: int | None, completed: int | None,
             failed: int | None) -> None:  # fmt: skip
        """A poll's reading of the batch, written when it changed and the last is `SEEN_EVERY_S` old."""
        now, counts = time.time(), (total, completed, failed)
        if (status, counts) == (entry.seen, entry.counts):
            return
        if entry.seen_at is not None and now - entry.seen_at < SEEN_EVERY_S:
            return
        self._write("seen", entry.tag, status=status, total=total, completed=completed, failed=failed)
        entry.seen, entry.seen_at, entry.counts = status, now, counts

    def closed(self, entry: LedgerEntry, phase: str) -> None:
        self._write("closed", entry.tag, phase=phase)
        entry.closed = phase

    def in_flight(self) -> list[LedgerEntry]:
        """Batches submitted and not yet closed (what `harvestbench report` and the console show)."""
        return [e for e in self.entries() if e.closed is None and e.batch_id is not None]


def open_and_closed(run_dir: Path) -> tuple[list[LedgerEntry], Counter[str]] | None:
    """The open batches of a run folder's ledger (in flight, or an intent not yet looked up) and
    the closed ones counted by how they closed; None where the run has no ledger."""
    ledger = Ledger(run_dir)
    if not ledger.path.is_file():
        return None
    entries = ledger.entries()
    return [e for e in entries if e.closed is None], Counter(e.closed for e in entries if e.closed is not None)


def _count(v: object) -> int | None:
    return v if isinstance(v, int) and not isinstance(v, bool) else None


def in_flight_line(run_dir: Path) -> str | None:
    """One line on the provider batches of a run folder still in flight (None: none)."""
    flying = Ledger(run_dir).in_flight()
    if not flying:
        return None
    oldest = min(e.submitted_at or e.at for e in flying)
    hours = (time.time() - oldest) / 3600.0
    return (
        f"{len(flying)} provider batches in flight ({sum(len(e.keys) for e in flying)} samples, the oldest "
        f"submitted {hours:.1f} h ago): their samples have no record yet; rerun the run's command to collect them"
    )
