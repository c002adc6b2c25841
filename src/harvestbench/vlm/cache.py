"""The response cache (SQLite): a hit makes no call.

The key covers everything that decides a reply (docs/spec.md section 8): provider, model id, base URL, the
rendered message (text and the hashes of the exact image bytes), generation parameters, the
template version, the package version and the repeat index (so N repeats are N calls). Only
replies that passed the provider's body checks are stored; a row that cannot be read back is
a miss, never an error, and a cache file that SQLite cannot read is moved aside and replaced by
a fresh one (`ResponseCache`).
"""

from __future__ import annotations

import functools
import hashlib
import json
import sqlite3
import threading
import time
import warnings
from pathlib import Path
from typing import Any

from harvestbench.vlm.types import ModelReply, ModelRequest, Usage


@functools.cache
def package_version() -> str:
    """The installed package's version, read once per process (reading the distribution's
    metadata costs milliseconds: it was a third of the harness's CPU per call)."""
    import harvestbench

    return harvestbench.__version__


def cache_key(
    provider: str, request: ModelRequest, template_version: str, repeat: int = 0, identity: str | None = None
) -> str:
    """`identity`: what else decides the reply (an in-process model's weights fingerprint)."""
    payload: dict[str, Any] = {
        "provider": provider,
        "repeat": repeat,
        "request": request.describe(),
        "template_version": template_version,
        "package_version": package_version(),
    }
    if identity is not None:  # absent otherwise, so the keys of the API providers stay as they were
        payload["weights"] = identity
    return hashlib.sha256(json.dumps(payload, sort_keys=True, separators=(",", ":")).encode()).hexdigest()


class CacheWarning(RuntimeWarning):
    """The response cache could not be used as it was (healed, a miss, a skipped store)."""


_SCHEMA = (
    "CREATE TABLE IF NOT EXISTS responses (key TEXT PRIMARY KEY, created REAL, provider TEXT, "
    "model_id TEXT, reply TEXT, usage TEXT, latency REAL, request_id TEXT, finish_reason TEXT)"
)


def _open(path: Path) -> sqlite3.Connection:
    """A connection to a readable cache at `path` (created when absent); sqlite3.DatabaseError when
    the file is not a database or fails SQLite's quick check (truncated, overwritten)."""
    db = sqlite3.connect(str(path), check_same_thread=False, timeout=30)
    try:
        db.execute("PRAGMA journal_mode=WAL")
        problem = db.execute("PRAGMA quick_check(1)").fetchone()
        if problem is None or problem[0] != "ok":
            raise sqlite3.DatabaseError(f"quick_check: {problem[0] if problem else 'no answer'}")
        db.execute(_SCHEMA)
        db.commit()
        db.text_factory = bytes
    except BaseException:
        db.close()
        raise
    return db


def _move_aside(path: Path) -> Path:
    """Rename an unreadable cache (and its -wal/-shm files) to `<name>.corrupt-<time>`."""
    stamp = time.strftime("%Y%m%dT%H%M%S", time.gmtime())
    aside = path.with_name(f"{path.name}.corrupt-{stamp}")
    n = 1
    while aside.exists():
        aside, n = path.with_name(f"{path.name}.corrupt-{stamp}-{n}"), n + 1
    path.replace(aside)
    for tail in ("-wal", "-shm"):
        side = path.with_name(path.name + tail)
        if side.exists():
            side.replace(aside.with_name(aside.name + tail))
    return aside


def _text(value: Any) -> str | None:
    """A TEXT column read as bytes (so a row that is not UTF-8 is this row's problem, not the cache's)."""
    return value.decode("utf-8") if isinstance(value, bytes) else None


def _row_reply(row: tuple[Any, ...]) -> ModelReply | None:
    """The reply of a row, or None for an unreadable row (not UTF-8, bad JSON, wrong types): a miss."""
    try:
        text = _text(row[0])
        if text is None:
            return None
        usage: Any = json.loads(row[1]) if row[1] else None
        return ModelReply(text, Usage.from_json(usage), float(row[2] or 0.0), _text(row[3]), _text(row[4]))
    except Exception:  # UnicodeDecodeError, JSONDecodeError, TypeError, ValueError: a miss
        return None


class ResponseCache:
    """The cache at `path`. An unreadable file (truncated, overwritten, not a database) is moved
    aside to `<name>.corrupt-<time>` with a CacheWarning naming both files, and a fresh cache
    starts (records are the results; the cache only saves calls). A cache that cannot be opened
    at all (a locked or read-only file) is no cache, with a warning. Errors of `get` and `put`
    later (the file broken mid-run) are a miss and a skipped store, with one warning each."""

    def __init__(self, path: Path) -> None:
        path.parent.mkdir(parents=True, exist_ok=True)
        self.path = path
        self._lock = threading.Lock()
        self._warned: set[str] = set()
        self._db: sqlite3.Connection | None = None
        try:
            self._db = _open(path)
        except sqlite3.OperationalError as exc:  # locked, read-only, cannot open: not the file's content
            self._warn("open", f"response cache {path} cannot be opened ({exc}); running without a cache")
        except sqlite3.DatabaseError as exc:  # not a database, malformed: the file itself
            aside = _move_aside(path)
            self._warn(
                "open",
                f"response cache {path} is unreadable ({exc}); moved it aside to {aside} and started a fresh cache",
            )
            self._db = _open(path)

    def _warn(self, what: str, message: str) -> None:
        if what not in self._warned:
            self._warned.add(what)
            warnings.warn(message, CacheWarning, stacklevel=3)

    def get(self, key: str) -> ModelReply | None:
        """The stored reply, or None: no row, an unreadable row, or a cache that fails to read."""
        try:
            with self._lock:
                if self._db is None:
                    return None
                row = self._db.execute(
                    "SELECT reply, usage, latency, request_id, finish_reason FROM responses WHERE key = ?", (key,)
                ).fetchone()
        except sqlite3.Error as exc:
            self._warn("get", f"response cache {self.path} cannot be read ({exc}); lookups are misses")
            return None
        return None if row is None else _row_reply(row)

    def put(self, key: str, provider: str, model_id: str, reply: ModelReply) -> None:
        """Store a reply; a cache that fails to write skips the store (one warning)."""
        values = (key, time.time(), provider, model_id, reply.text, json.dumps(reply.usage.to_json()),
                  reply.latency_s, reply.request_id, reply.finish_reason)  # fmt: skip
        try:
            with self._lock:
                if self._db is None:
                    return
                self._db.execute("INSERT OR REPLACE INTO responses VALUES (?, ?, ?, ?, ?, ?, ?, ?, ?)", values)
                self._db.commit()
        except sqlite3.Error as exc:
            self._warn("put", f"response cache {self.path} cannot be written ({exc}); replies are not stored")

    def __len__(self) -> int:
        with self._lock:
            if self._db is None:
                return 0
            return int(self._db.execute("SELECT COUNT(*) FROM responses").fetchone()[0])

    def close(self) -> None:
        with self._lock:
            if self._db is not None:
                self._db.close()
