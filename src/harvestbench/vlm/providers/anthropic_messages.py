"""Anthropic Claude, on the `anthropic` SDK (Messages API)."""

from __future__ import annotations

import json
import time
from typing import Any

from harvestbench.vlm.images import ImageLimits
from harvestbench.vlm.plan_schema import SCHEMA_DESCRIPTION, SCHEMA_NAME
from harvestbench.vlm.providers.base import (
    Provider,
    json_body,
    malformed,
    redact,
    schema_rejected,
    sdk_error,
    token_count,
)
from harvestbench.vlm.registry import ModelEntry
from harvestbench.vlm.types import ErrorKind, ModelReply, ModelRequest, ProviderError, Usage


class AnthropicProvider(Provider):
    name = "anthropic"
    # Anthropic: at most 5 MB per image; larger than ~1568 px on the long edge is downscaled
    limits = ImageLimits(max_long_edge=1568, max_bytes=5 * 1024 * 1024)

    def __init__(self, entry: ModelEntry, api_key: str | None = None, timeout_s: float = 120.0) -> None:
        super().__init__(entry)
        import anthropic

        self._sdk = anthropic
        self._key = api_key if api_key is not None else entry.api_key()
        self.client = anthropic.AsyncAnthropic(
            api_key=self._key, base_url=entry.base_url, max_retries=0, timeout=timeout_s
        )

    def request_body(self, request: ModelRequest) -> dict[str, Any]:
        """The Messages API body of a request (a batch request's `params`; a call sends the same)."""
        content: list[dict[str, Any]] = [
            {"type": "image", "source": {"type": "base64", "media_type": img.mime, "data": img.b64}}
            for img in request.images
        ]
        content.append({"type": "text", "text": request.text})
        body: dict[str, Any] = {"model": request.model_id, "max_tokens": request.params.max_output_tokens,
                                "messages": [{"role": "user", "content": content}], **request.params.extra}  # fmt: skip
        if request.params.temperature is not None:
            body["temperature"] = request.params.temperature
        if request.response_schema is not None:  # structured output: the plan as the forced tool's input
            body.update(plan_tool(request.response_schema))
        return body

    async def complete(self, request: ModelRequest) -> ModelReply:
        sdk = self._sdk
        body = self.request_body(request)
        # Sampling parameters go in the body as they are: this SDK's typed signature no longer
        # lists `temperature`, which the Messages API still accepts for the models that allow it.
        typed: dict[str, Any] = {k: body.pop(k) for k in ("model", "max_tokens", "messages", "tools", "tool_choice")
                                 if k in body}  # fmt: skip
        t0 = time.perf_counter()
        try:
            raw = await self.client.messages.with_raw_response.create(  # type: ignore[call-overload]
                timeout=request.timeout_s, **typed, **({"extra_body": body} if body else {})
            )
            data = await raw.read()
        except Exception as exc:
            err = sdk_error(sdk, exc, self.error_text(exc))
            if err is None:
                raise
            raise schema_rejected(err, request) from None
        latency = time.perf_counter() - t0
        tool = SCHEMA_NAME if request.response_schema is not None else None
        text, usage, stop, body_id = messages_reply(json_body(data), tool)
        return ModelReply(text, usage, latency, raw.request_id or body_id, stop)

    def error_text(self, exc: Exception) -> str:
        return redact(f"{type(exc).__name__}: {exc}", [self._key])

    async def aclose(self) -> None:
        await self.client.close()


# The Messages API's error types (also sent as `{"type": "error", ...}` after a 200 status)
ERROR_TYPES: dict[str, ErrorKind] = {
    "rate_limit_error": "rate_limit",
    "overloaded_error": "server",
    "api_error": "server",
    "timeout_error": "timeout",
    "authentication_error": "auth",
    "permission_error": "auth",
    "invalid_request_error": "client",
    "not_found_error": "client",
    "request_too_large": "client",
    "billing_error": "client",
}


def plan_tool(schema: dict[str, Any]) -> dict[str, Any]:
    """The Messages API fields of a structured output: one tool whose input schema is the plan
    schema, and that tool forced, so the reply is a `tool_use` block holding the plan."""
    tool = {"name": SCHEMA_NAME, "description": SCHEMA_DESCRIPTION, "input_schema": schema}
    return {"tools": [tool], "tool_choice": {"type": "tool", "name": SCHEMA_NAME}}


def messages_reply(body: Any, tool: str | None = None) -> tuple[str, Usage, str | None, str | None]:
    """(text, usage, stop reason, id) of a Messages API body, checked field by field.

    Text blocks are joined; other blocks (thinking, tool use) are not the answer, so a reply of
    only those, or none (a refusal), is an empty reply. With `tool` (a structured output) the
    answer is the input of the first `tool_use` block of that name, as JSON text; a reply without
    one falls back to its text. An error object with status 200 is an
    error of its type; anything else that is not the wire format is a malformed-body error."""
    if not isinstance(body, dict):
        raise malformed(f"expected a JSON object, got {type(body).__name__}")
    blocks = body.get("content")
    if not isinstance(blocks, list):
        err = body.get("error") if body.get("type") == "error" else None
        kind = ERROR_TYPES.get(str(err.get("type"))) if isinstance(err, dict) else None
        if kind is not None:
            raise ProviderError(kind, f"error in a 200 response: {str(err)[:200]}")
        if err is not None:
            raise malformed(f"error object in a 200 response: {str(err)[:200]}")
        what = "missing" if "content" not in body else type(blocks).__name__
        raise malformed(f"'content' is {what}, not a list")
    parts, tool_inputs = [], []
    for b in blocks:
        if not isinstance(b, dict):
            raise malformed(f"content block is {type(b).__name__}")
        if tool is not None and b.get("type") == "tool_use" and b.get("name") == tool:
            if not isinstance(b.get("input"), dict):
                raise malformed("tool_use block without an input object")
            tool_inputs.append(json.dumps(b["input"]))
        if b.get("type") == "text":
            if not isinstance(b.get("text"), str):
                raise malformed("text block without text")
            parts.append(b["text"])
    u = body.get("usage")
    usage = Usage.unknown()
    if isinstance(u, dict):  # a cache count left out is 0; one of the wrong type is unknown
        cached = token_count(u, "cache_read_input_tokens") if u.get("cache_read_input_tokens") is not None else 0
        usage = Usage(token_count(u, "input_tokens"), token_count(u, "output_tokens"), 0, cached)
    stop, ident = body.get("stop_reason"), body.get("id")
    text = tool_inputs[0] if tool_inputs else "".join(parts)
    return text, usage, stop if isinstance(stop, str) else None, ident if isinstance(ident, str) else None
