"""Anthropic Claude, on the `anthropic` SDK (Messages API)."""

from __future__ import annotations

import time
from typing import Any

from harvestbench.vlm.images import ImageLimits
from harvestbench.vlm.providers.base import Provider, redact, sdk_error
from harvestbench.vlm.registry import ModelEntry
from harvestbench.vlm.types import ModelReply, ModelRequest, ProviderError, Usage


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

    async def complete(self, request: ModelRequest) -> ModelReply:
        sdk = self._sdk
        content: list[dict[str, Any]] = [
            {"type": "image", "source": {"type": "base64", "media_type": img.mime, "data": img.b64}}
            for img in request.images
        ]
        content.append({"type": "text", "text": request.text})
        # Sampling parameters go in the body as they are: this SDK's typed signature no longer
        # lists `temperature`, which the Messages API still accepts for the models that allow it.
        body: dict[str, Any] = dict(request.params.extra)
        if request.params.temperature is not None:
            body["temperature"] = request.params.temperature
        kwargs: dict[str, Any] = {"extra_body": body} if body else {}
        t0 = time.perf_counter()
        try:
            resp = await self.client.messages.create(
                model=request.model_id,
                max_tokens=request.params.max_output_tokens,
                messages=[{"role": "user", "content": content}],  # type: ignore[list-item,misc]
                timeout=request.timeout_s,
                **kwargs,
            )
        except Exception as exc:
            err = sdk_error(sdk, exc, self._msg(exc))
            if err is None:
                raise
            raise err from None
        latency = time.perf_counter() - t0
        blocks = getattr(resp, "content", None)
        if blocks is None:
            raise ProviderError("malformed", "response without content")
        text = "".join(getattr(b, "text", "") or "" for b in blocks if getattr(b, "type", "") == "text")
        u = resp.usage
        usage = Usage(
            input_tokens=int(getattr(u, "input_tokens", 0) or 0),
            output_tokens=int(getattr(u, "output_tokens", 0) or 0),
            cached_tokens=int(getattr(u, "cache_read_input_tokens", 0) or 0),
        )
        request_id = getattr(resp, "_request_id", None) or getattr(resp, "id", None)
        return ModelReply(text, usage, latency, request_id, getattr(resp, "stop_reason", None))

    def _msg(self, exc: Exception) -> str:
        return redact(f"{type(exc).__name__}: {exc}", [self._key])

    async def aclose(self) -> None:
        await self.client.close()
