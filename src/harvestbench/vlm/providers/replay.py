"""Replay: replies read from saved records or a JSONL file, for re-scoring and tests.

Each line is a JSON object with a `reply` and one of: `cache_key` (the request's cache key),
`scene` (matched against the request's tag), or neither (used in file order).
"""

from __future__ import annotations

import json
from pathlib import Path

from harvestbench.vlm.providers.base import Provider
from harvestbench.vlm.registry import ModelEntry
from harvestbench.vlm.types import ModelReply, ModelRequest, ProviderError, Usage


class ReplayProvider(Provider):
    name = "replay"

    def __init__(self, entry: ModelEntry, path: Path | None = None, **_: object) -> None:
        super().__init__(entry)
        source = path or (Path(entry.base_url) if entry.base_url else None)
        if source is None:
            raise ValueError("replay needs a JSONL file (give it as the base URL)")
        self.by_key: dict[str, dict[str, object]] = {}
        self.by_scene: dict[str, dict[str, object]] = {}
        self.in_order: list[dict[str, object]] = []
        for n, line in enumerate(Path(source).read_text(encoding="utf-8").splitlines(), start=1):
            if not line.strip():
                continue
            try:
                rec = json.loads(line)
            except json.JSONDecodeError as exc:
                raise ValueError(f"{source}:{n}: not JSON ({exc.msg})") from None
            if "reply" not in rec:
                continue
            if rec.get("cache_key"):
                self.by_key[str(rec["cache_key"])] = rec
            if rec.get("scene"):
                self.by_scene[str(rec["scene"])] = rec
            self.in_order.append(rec)
        self._next = 0

    async def complete(self, request: ModelRequest) -> ModelReply:
        rec = self.by_key.get(request.cache_key or "") or self.by_scene.get(request.tag or "")
        if rec is None:
            if self._next >= len(self.in_order):
                raise ProviderError("client", f"replay: no saved reply for {request.tag or 'this request'}")
            rec = self.in_order[self._next]
            self._next += 1
        usage = rec.get("usage")
        return ModelReply(
            str(rec["reply"]),
            Usage.from_json(usage) if isinstance(usage, dict) else Usage(),
            0.0,
            str(rec.get("request_id")) if rec.get("request_id") else None,
            "replay",
        )
