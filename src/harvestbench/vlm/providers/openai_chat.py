"""OpenAI and any OpenAI-compatible server (vLLM, Ollama, SGLang, LM Studio, hosted GLM), on `openai`."""

from __future__ import annotations

import time
from typing import Any

from harvestbench.vlm.images import ImageLimits
from harvestbench.vlm.providers.base import Provider, redact, sdk_error
from harvestbench.vlm.registry import ModelEntry
from harvestbench.vlm.types import ModelReply, ModelRequest, ProviderError, Usage


class OpenAIProvider(Provider):
    name = "openai"
    limits = ImageLimits(max_long_edge=2048, max_bytes=20 * 1024 * 1024)
    token_param = "max_completion_tokens"

    def __init__(self, entry: ModelEntry, api_key: str | None = None, timeout_s: float = 120.0) -> None:
        super().__init__(entry)
        import openai

        self._openai = openai
        self._key = api_key if api_key is not None else entry.api_key()
        self.client = openai.AsyncOpenAI(
            api_key=self._key or "not-needed", base_url=entry.base_url, max_retries=0, timeout=timeout_s
        )

    def _messages(self, request: ModelRequest) -> list[dict[str, Any]]:
        content: list[dict[str, Any]] = [
            {"type": "image_url", "image_url": {"url": f"data:{img.mime};base64,{img.b64}"}} for img in request.images
        ]
        content.append({"type": "text", "text": request.text})
        return [{"role": "user", "content": content}]

    async def complete(self, request: ModelRequest) -> ModelReply:
        openai = self._openai
        kwargs: dict[str, Any] = {self.token_param: request.params.max_output_tokens, **request.params.extra}
        if request.params.temperature is not None:
            kwargs["temperature"] = request.params.temperature
        t0 = time.perf_counter()
        try:
            resp = await self.client.chat.completions.create(
                model=request.model_id,
                messages=self._messages(request),  # type: ignore[arg-type]
                timeout=request.timeout_s,
                **kwargs,
            )
        except Exception as exc:
            err = sdk_error(openai, exc, self._msg(exc))
            if err is None:
                raise
            raise err from None
        latency = time.perf_counter() - t0
        if not getattr(resp, "choices", None):
            raise ProviderError("malformed", "response without choices")
        choice = resp.choices[0]
        text = choice.message.content if choice.message is not None else None
        u = resp.usage
        usage = Usage()
        if u is not None:
            usage.input_tokens = int(u.prompt_tokens or 0)
            usage.output_tokens = int(u.completion_tokens or 0)
            details = getattr(u, "completion_tokens_details", None)
            usage.reasoning_tokens = int(getattr(details, "reasoning_tokens", 0) or 0)
            pdetails = getattr(u, "prompt_tokens_details", None)
            usage.cached_tokens = int(getattr(pdetails, "cached_tokens", 0) or 0)
        request_id = getattr(resp, "_request_id", None) or getattr(resp, "id", None)
        return ModelReply(text or "", usage, latency, request_id, choice.finish_reason)

    def _msg(self, exc: Exception) -> str:
        return redact(f"{type(exc).__name__}: {exc}", [self._key])

    async def aclose(self) -> None:
        await self.client.close()


class OpenAICompatibleProvider(OpenAIProvider):
    """Self-hosted and third-party servers: `max_tokens`, key optional."""

    name = "openai-compatible"
    token_param = "max_tokens"

    def __init__(self, entry: ModelEntry, api_key: str | None = None, timeout_s: float = 120.0) -> None:
        key = api_key if api_key is not None else entry.api_key(required=False)
        super().__init__(entry, api_key=key or "", timeout_s=timeout_s)
