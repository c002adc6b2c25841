"""OpenAI's Batch API on the `openai` SDK: the requests as a JSONL file (Files, purpose `batch`),
one batch over `/v1/chat/completions` with the client tag in its metadata, and the output and
error files read back line by line. The body of each line is exactly what a per-call request
sends (`OpenAIProvider.request_body`)."""

from __future__ import annotations

import json
from typing import Any, Final

from harvestbench.vlm.batches.base import TAG_KEY, BatchBackend, BatchState, Phase, status_error
from harvestbench.vlm.providers.base import sdk_error
from harvestbench.vlm.providers.openai_chat import OpenAICompatibleProvider, OpenAIProvider, chat_completion
from harvestbench.vlm.registry import ModelEntry
from harvestbench.vlm.types import ErrorKind, ModelReply, ModelRequest, ProviderError

ENDPOINT: Final = "/v1/chat/completions"
PHASES: dict[str, Phase] = {
    "validating": "running", "in_progress": "running", "finalizing": "running", "cancelling": "running",
    "completed": "ended", "expired": "expired", "cancelled": "expired", "failed": "failed",
}  # fmt: skip


class OpenAIBatches(BatchBackend):
    name = "openai"
    limits = OpenAIProvider.limits

    def __init__(self, entry: ModelEntry, api_key: str | None = None, timeout_s: float = 120.0) -> None:
        self.calls = self.provider(entry, api_key=api_key, timeout_s=timeout_s)  # its client and request bodies
        self.client = self.calls.client

    provider: type[OpenAIProvider] = OpenAIProvider

    async def submit(self, tag: str, items: list[tuple[str, ModelRequest]]) -> str:
        lines = [
            json.dumps({"custom_id": cid, "method": "POST", "url": ENDPOINT, "body": self.calls.request_body(r)})
            for cid, r in items
        ]
        data = ("\n".join(lines) + "\n").encode()
        try:
            upload = await self.client.files.create(file=(f"{tag}.jsonl", data), purpose="batch")
            batch = await self.client.batches.create(
                input_file_id=upload.id, endpoint=ENDPOINT, completion_window="24h", metadata={TAG_KEY: tag}
            )
        except Exception as exc:
            raise self._error(exc) from None
        return batch.id

    async def find(self, tag: str, since: float) -> list[str]:
        found = []
        try:
            async for b in self.client.batches.list(limit=100):  # newest first
                if b.created_at < since:
                    break
                if (b.metadata or {}).get(TAG_KEY) == tag:
                    found.append(b.id)
        except Exception as exc:
            raise self._error(exc) from None
        return found

    async def state(self, batch_id: str) -> BatchState:
        try:
            b = await self.client.batches.retrieve(batch_id)
        except Exception as exc:
            raise self._error(exc) from None
        counts = b.request_counts
        errors = [e.message or e.code or "" for e in (b.errors.data or [])] if b.errors is not None else []
        message = "; ".join(str(e) for e in errors if e)[:500] or (f"batch {b.status}" if b.status == "failed" else "")
        return BatchState(
            batch_id, PHASES.get(b.status, "running"), counts.total if counts else None,
            counts.completed if counts else None, counts.failed if counts else None, message, b.status,
        )  # fmt: skip

    async def results(self, batch_id: str) -> dict[str, ModelReply | ProviderError]:
        try:
            b = await self.client.batches.retrieve(batch_id)
            texts = [(await self.client.files.content(f)).text for f in (b.output_file_id, b.error_file_id) if f]
        except Exception as exc:
            raise self._error(exc) from None
        out: dict[str, ModelReply | ProviderError] = {}
        for text in texts:
            for line in text.splitlines():
                if line.strip():
                    cid, result = result_line(line)
                    out[cid] = result
        return out

    def _error(self, exc: Exception) -> ProviderError:
        import openai

        message = self.calls.error_text(exc)
        err = sdk_error(openai, exc, message)
        return err if err is not None else ProviderError("internal", message[:300])

    async def aclose(self) -> None:
        await self.calls.aclose()


class OpenAICompatibleBatches(OpenAIBatches):
    """The same Files + Batches on an OpenAI-compatible server that offers them (`probe.py` asks
    first): the entry's base URL, key optional, each line's body the compatible per-call body."""

    name = "openai-compatible"
    limits = OpenAICompatibleProvider.limits
    provider = OpenAICompatibleProvider

    async def find(self, tag: str, since: float) -> list[str]:
        """As OpenAI's, without taking the list to be newest first, and a batch whose metadata the
        server did not keep known by its input file's custom ids (each begins with the tag)."""
        found = []
        try:
            async for b in self.client.batches.list(limit=100):
                meta = b.metadata or {}
                if b.created_at < since or meta.get(TAG_KEY) not in (tag, None):
                    continue
                if meta.get(TAG_KEY) == tag or await self._input_tagged(b.input_file_id, tag):
                    found.append(b.id)
        except Exception as exc:
            raise self._error(exc) from None
        return found

    async def _input_tagged(self, file_id: str, tag: str) -> bool:
        first = (await self.client.files.content(file_id)).text.split("\n", 1)[0]
        try:
            return str(json.loads(first)["custom_id"]).startswith(tag + "-")
        except (ValueError, KeyError, TypeError):
            return False


def result_line(line: str) -> tuple[str, ModelReply | ProviderError]:
    """(custom id, reply or error) of one line of a batch's output or error file."""
    try:
        obj: Any = json.loads(line)
        cid = obj["custom_id"]
    except (ValueError, KeyError, TypeError):
        raise ProviderError("malformed", f"batch result line is not a result: {line[:120]!r}") from None
    err, resp = obj.get("error"), obj.get("response")
    if isinstance(err, dict):
        code = str(err.get("code") or "")
        kind: ErrorKind = "batch_expired" if code == "batch_expired" else "client"
        return cid, ProviderError(kind, f"{code}: {err.get('message') or ''}"[:500])
    if not isinstance(resp, dict):
        return cid, ProviderError("malformed", "batch result without a response")
    status, body = resp.get("status_code"), resp.get("body")
    if status != 200:
        detail = body.get("error") if isinstance(body, dict) else None
        message = detail.get("message") if isinstance(detail, dict) else str(body)[:300]
        return cid, status_error(status if isinstance(status, int) else None, f"HTTP {status}: {message}")
    try:
        text, usage, finish, ident = chat_completion(body)
    except ProviderError as exc:
        return cid, exc
    request_id = resp.get("request_id")
    return cid, ModelReply(text, usage, 0.0, request_id if isinstance(request_id, str) else ident, finish)
