"""Gemini batch mode on the `google-genai` SDK: one batch job of inline requests per batch, the
client tag as the job's display name, each request's custom id in its metadata, and the inline
responses read back (in request order, matched by their metadata where the service echoes it).
Each inline request is exactly what a per-call request sends (`GeminiProvider.request_parts`)."""

from __future__ import annotations

import datetime
import json
from typing import Any

from harvestbench.vlm.batches.base import BatchBackend, BatchState, Phase, status_error
from harvestbench.vlm.providers.gemini import GeminiProvider, generate_content_reply
from harvestbench.vlm.registry import ModelEntry
from harvestbench.vlm.types import ModelReply, ModelRequest, ProviderError

PHASES: dict[str, Phase] = {
    "JOB_STATE_SUCCEEDED": "ended", "JOB_STATE_PARTIALLY_SUCCEEDED": "ended", "JOB_STATE_FAILED": "failed",
    "JOB_STATE_CANCELLED": "expired", "JOB_STATE_EXPIRED": "expired",
}  # fmt: skip
CID = "custom_id"  # the metadata field of an inline request that holds its custom id


class GeminiBatches(BatchBackend):
    name = "gemini"
    limits = GeminiProvider.limits

    def __init__(self, entry: ModelEntry, api_key: str | None = None, timeout_s: float = 120.0) -> None:
        self.calls = GeminiProvider(entry, api_key=api_key, timeout_s=timeout_s)
        self.client = self.calls.client
        self.model_id = entry.model_id
        self._order: dict[str, list[str]] = {}  # batch name -> custom ids in request order (this process)

    async def submit(self, tag: str, items: list[tuple[str, ModelRequest]]) -> str:
        from google.genai import types

        src = []
        for cid, r in items:
            contents, config = self.calls.request_parts(r)
            gen = types.GenerateContentConfig(**config)
            src.append(types.InlinedRequest(contents=contents, config=gen, metadata={CID: cid}))
        try:
            job = await self.client.aio.batches.create(model=self.model_id, src=src, config={"display_name": tag})
        except Exception as exc:
            raise self._error(exc) from None
        name = str(job.name)
        self._order[name] = [cid for cid, _ in items]
        return name

    async def find(self, tag: str, since: float) -> list[str]:
        found = []
        try:
            pager = await self.client.aio.batches.list(config={"page_size": 100})
            async for job in pager:
                created = _seconds(job.create_time)
                if job.display_name == tag and (created is None or created >= since):
                    found.append(str(job.name))
        except Exception as exc:
            raise self._error(exc) from None
        return found

    async def state(self, batch_id: str) -> BatchState:
        try:
            job = await self.client.aio.batches.get(name=batch_id)
        except Exception as exc:
            raise self._error(exc) from None
        state = str(getattr(job.state, "name", job.state) or "")
        error = getattr(job, "error", None)
        message = str(getattr(error, "message", "") or "")[:500] or (
            f"batch {state}" if state.endswith("FAILED") else ""
        )
        stats = job.completion_stats
        done = getattr(stats, "successful_count", None) if stats is not None else None
        failed = getattr(stats, "failed_count", None) if stats is not None else None
        return BatchState(batch_id, PHASES.get(state, "running"), None, _int(done), _int(failed), message, state)

    async def results(self, batch_id: str) -> dict[str, ModelReply | ProviderError]:
        try:
            job = await self.client.aio.batches.get(name=batch_id)
        except Exception as exc:
            raise self._error(exc) from None
        responses = list((job.dest.inlined_responses or []) if job.dest is not None else [])
        order = self._order.get(batch_id, [])
        out: dict[str, ModelReply | ProviderError] = {}
        for i, item in enumerate(responses):
            meta = item.metadata or {}
            cid = meta.get(CID) or (order[i] if i < len(order) else None)
            if cid is None:
                continue
            out[cid] = inline_result(item)
        return out

    def _error(self, exc: Exception) -> ProviderError:
        err = self.calls.provider_error(exc)
        return err if err is not None else ProviderError("internal", self.calls.error_text(exc)[:300])

    async def aclose(self) -> None:
        await self.calls.aclose()


def inline_result(item: Any) -> ModelReply | ProviderError:
    """One inline response: its generateContent body checked as a per-call body is, or its error."""
    if item.error is not None:
        err = item.error if isinstance(item.error, dict) else vars(item.error)
        code = err.get("code")
        return status_error(code if isinstance(code, int) else None, f"{err.get('message', '')}")
    if item.response is None:
        return ProviderError("malformed", "inline response without a response or an error")
    body = json.loads(item.response.model_dump_json(by_alias=True, exclude_none=True))
    try:
        text, usage, finish, ident = generate_content_reply(body)
    except ProviderError as exc:
        return exc
    return ModelReply(text, usage, 0.0, ident, finish)


def _int(v: Any) -> int | None:
    return v if isinstance(v, int) and not isinstance(v, bool) else None


def _seconds(t: Any) -> float | None:
    if isinstance(t, datetime.datetime):
        return (t if t.tzinfo else t.replace(tzinfo=datetime.UTC)).timestamp()
    return None
