"""The response cache (SQLite): a hit makes no call.

The key covers everything that decides a reply (docs/spec.md section 8): provider, model id, base URL, the
rendered message (text and the hashes of the exact image bytes), generation parameters, the
template version, the package version and the repeat index (so N repeats are N calls). Only
replies that passed the provider's body checks are stored; a row that cannot be read back is
a miss, never an error.
"""

from __future__ import annotations

import hashlib
import json
import sqlite3
import threading
import time
from pathlib import Path
from typing import Any

from harvestbench.vlm.types import ModelReply, ModelRequest, Usage


def package_version() -> str:
    from harvestbench import _version

    return _version()


def cache_key(provider: str, request: ModelRequest, template_version: str, repeat: int = 0) -> str:
    payload = {
        "provider": provider,
        "repeat": repeat,
        "request": request.describe(),
        "template_version": template_version,
        "package_version": package_version(),
    }
    return hashlib.sha256(json.dumps(payload, sort_keys=True, separators=(",", ":")).encode()).hexdigest()


class ResponseCache:
    def __init__(self, path: Path) -> None:
        path.parent.mkdir(parents=True, exist_ok=True)
        self.path = path
        self._lock = threading.Lock()
        self._db = sqlite3.connect(str(path), check_same_thread=False, timeout=30)
        self._db.execute("PRAGMA journal_mode=WAL")
        self._db.execute(
            "CREATE TABLE IF NOT EXISTS responses (key TEXT PRIMARY KEY, created REAL, provider TEXT, "
            "model_id TEXT, reply TEXT, usage TEXT, latency REAL, request_id TEXT, finish_reason TEXT)"
        )
        self._db.commit()

    def get(self, key: str) -> ModelReply | None:
        with self._lock:
            row = self._db.execute(
                "SELECT reply, usage, latency, request_id, finish_reason FROM responses WHERE key = ?", (key,)
            ).fetchone()
        if row is None or not isinstance(row[0], str):
            return None
        try:
            usage: Any = json.loads(row[1]) if row[1] else None
            latency = float(row[2] or 0.0)
        except (TypeError, ValueError):
            return None
        return ModelReply(row[0], Usage.from_json(usage), latency, row[3], row[4])

    def put(self, key: str, provider: str, model_id: str, reply: ModelReply) -> None:
        with self._lock:
            self._db.execute(
                "INSERT OR REPLACE INTO responses VALUES (?, ?, ?, ?, ?, ?, ?, ?, ?)",
                (
                    key,
                    time.time(),
                    provider,
                    model_id,
                    reply.text,
                    json.dumps(reply.usage.to_json()),
                    reply.latency_s,
                    reply.request_id,
                    reply.finish_reason,
                ),
            )
            self._db.commit()

    def __len__(self) -> int:
        with self._lock:
            return int(self._db.execute("SELECT COUNT(*) FROM responses").fetchone()[0])

    def close(self) -> None:
        with self._lock:
            self._db.close()
