"""Anthropic's Message Batches on the `anthropic` SDK (`messages.batches`): each request's
`params` exactly what a per-call request sends (`AnthropicProvider.request_body`), its custom id
carrying the client tag, and the JSONL results stream read back.

A Message Batch has no metadata, so a batch is known by its tag only from its results: `find`
reads the results of the batches created since the intent that have ended, and a batch created
since then that is still in progress cannot be told apart yet, which `find` says as a retryable
error (nothing is submitted for that model until the next run can tell)."""

from __future__ import annotations

import datetime
from typing import Any

from harvestbench.vlm.batches.base import BatchBackend, BatchState, Phase, status_error
from harvestbench.vlm.plan_schema import SCHEMA_NAME
from harvestbench.vlm.providers.anthropic_messages import ERROR_TYPES, AnthropicProvider, messages_reply
from harvestbench.vlm.providers.base import sdk_error
from harvestbench.vlm.registry import ModelEntry
from harvestbench.vlm.types import ModelReply, ModelRequest, ProviderError


class AnthropicBatches(BatchBackend):
    name = "anthropic"
    limits = AnthropicProvider.limits

    def __init__(self, entry: ModelEntry, api_key: str | None = None, timeout_s: float = 120.0) -> None:
        self.calls = AnthropicProvider(entry, api_key=api_key, timeout_s=timeout_s)
        self.client = self.calls.client

    async def submit(self, tag: str, items: list[tuple[str, ModelRequest]]) -> str:
        requests: list[Any] = [{"custom_id": cid, "params": self.calls.request_body(r)} for cid, r in items]
        try:
            batch = await self.client.messages.batches.create(requests=requests)
        except Exception as exc:
            raise self._error(exc) from None
        return batch.id

    async def find(self, tag: str, since: float) -> list[str]:
        found, undecided = [], []
        try:
            async for b in self.client.messages.batches.list(limit=100):  # newest first
                if _seconds(b.created_at) < since:
                    break
                if b.processing_status != "ended":
                    b = await self.client.messages.batches.retrieve(b.id)
                if b.processing_status != "ended":
                    undecided.append(b.id)
                    continue
                async for r in await self.client.messages.batches.results(b.id):
                    if r.custom_id.startswith(tag + "-"):
                        found.append(b.id)
                    break
        except Exception as exc:
            raise self._error(exc) from None
        if not found and undecided:
            why = f"cannot tell yet whether batch {undecided[0]} (in progress) carries tag {tag}"
            raise ProviderError("server", why + ": Message Batches list no metadata; rerun once it has ended")
        return found

    async def state(self, batch_id: str) -> BatchState:
        try:
            b = await self.client.messages.batches.retrieve(batch_id)
        except Exception as exc:
            raise self._error(exc) from None
        c = b.request_counts
        total = c.processing + c.succeeded + c.errored + c.canceled + c.expired
        if b.processing_status != "ended":
            return BatchState(batch_id, "running", total, c.succeeded, c.errored, status=b.processing_status)
        phase: Phase = "expired" if c.expired or c.canceled else "ended"
        failed = c.errored + c.expired + c.canceled
        return BatchState(batch_id, phase, total, c.succeeded, failed, status=b.processing_status)

    async def results(self, batch_id: str) -> dict[str, ModelReply | ProviderError]:
        out: dict[str, ModelReply | ProviderError] = {}
        try:
            async for r in await self.client.messages.batches.results(batch_id):
                out[r.custom_id] = result_of(r.result.model_dump(mode="json"))
        except Exception as exc:
            raise self._error(exc) from None
        return out

    def _error(self, exc: Exception) -> ProviderError:
        import anthropic

        message = self.calls.error_text(exc)
        err = sdk_error(anthropic, exc, message)
        return err if err is not None else ProviderError("internal", message[:300])

    async def aclose(self) -> None:
        await self.calls.aclose()


def result_of(result: dict[str, Any]) -> ModelReply | ProviderError:
    """One request's result (`succeeded`, `errored`, `expired`, `canceled`) as a reply or an error;
    a tool-use answer (structured outputs) is the plan tool's input as JSON text, as per call."""
    kind = result.get("type")
    if kind == "succeeded":
        try:
            text, usage, stop, ident = messages_reply(result.get("message"), SCHEMA_NAME)
        except ProviderError as exc:
            return exc
        return ModelReply(text, usage, 0.0, ident, stop)
    if kind == "errored":
        err = (result.get("error") or {}).get("error") or {}
        etype, message = str(err.get("type")), str(err.get("message") or "")
        mapped = ERROR_TYPES.get(etype)
        return (
            ProviderError(mapped, f"{etype}: {message}"[:500]) if mapped else status_error(None, f"{etype}: {message}")
        )
    if kind in ("expired", "canceled"):
        return ProviderError("batch_expired", f"the request {kind} before it ran (Message Batch {kind})")
    return ProviderError("malformed", f"batch result of unknown type {kind!r}")


def _seconds(t: Any) -> float:
    if isinstance(t, datetime.datetime):
        return (t if t.tzinfo else t.replace(tzinfo=datetime.UTC)).timestamp()
    return 0.0
