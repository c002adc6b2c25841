"""Google Gemini, on the `google-genai` SDK."""

from __future__ import annotations

import time
from typing import Any

from harvestbench.vlm.images import ImageLimits
from harvestbench.vlm.providers.base import Provider, malformed, parse_retry_after, redact
from harvestbench.vlm.registry import ModelEntry
from harvestbench.vlm.types import ModelReply, ModelRequest, ProviderError, Usage


def _http_exceptions() -> tuple[tuple[type[BaseException], ...], tuple[type[BaseException], ...]]:
    """Timeout and transport error classes of whichever HTTP client google-genai uses."""
    import importlib

    timeouts: list[type[BaseException]] = []
    transport: list[type[BaseException]] = []
    for name in ("httpx2", "httpx"):
        try:
            mod = importlib.import_module(name)
        except ImportError:
            continue
        timeouts.append(mod.TimeoutException)
        transport.append(mod.TransportError)
    return tuple(timeouts) or (TimeoutError,), tuple(transport) or (ConnectionError,)


class GeminiProvider(Provider):
    name = "gemini"
    # inline data: the whole request at most 20 MB
    limits = ImageLimits(max_long_edge=3072, max_bytes=7 * 1024 * 1024)

    def __init__(self, entry: ModelEntry, api_key: str | None = None, timeout_s: float = 120.0) -> None:
        super().__init__(entry)
        from google import genai
        from google.genai import errors, types

        self._types, self._errors = types, errors
        self._timeouts, self._transport = _http_exceptions()
        self._key = api_key if api_key is not None else entry.api_key()
        options: dict[str, Any] = {
            "timeout": int(timeout_s * 1000),
            "retry_options": types.HttpRetryOptions(attempts=1),
        }
        if entry.base_url:
            options["base_url"] = entry.base_url
        self.client = genai.Client(api_key=self._key, http_options=types.HttpOptions(**options))

    async def complete(self, request: ModelRequest) -> ModelReply:
        types, errors = self._types, self._errors
        parts: list[Any] = [types.Part.from_bytes(data=img.data, mime_type=img.mime) for img in request.images]
        parts.append(types.Part.from_text(text=request.text))
        config: dict[str, Any] = {"max_output_tokens": request.params.max_output_tokens, **request.params.extra}
        if request.params.temperature is not None:
            config["temperature"] = request.params.temperature
        t0 = time.perf_counter()
        try:
            resp = await self.client.aio.models.generate_content(
                model=request.model_id,
                contents=[types.Content(role="user", parts=parts)],
                config=types.GenerateContentConfig(**config),
            )
        except errors.APIError as exc:
            code = int(getattr(exc, "code", 0) or 0)
            headers = getattr(getattr(exc, "response", None), "headers", None) or {}
            retry = parse_retry_after(headers.get("retry-after") if hasattr(headers, "get") else None)
            if code == 429:
                raise ProviderError("rate_limit", self._msg(exc), 429, retry) from None
            if code in (401, 403):
                raise ProviderError("auth", self._msg(exc), code) from None
            raise ProviderError("server" if code >= 500 else "client", self._msg(exc), code, retry) from None
        except self._timeouts as exc:
            raise ProviderError("timeout", self._msg(exc)) from None
        except self._transport as exc:
            raise ProviderError("connection", self._msg(exc)) from None
        except (ValueError, KeyError, TypeError) as exc:
            raise ProviderError("malformed", self._msg(exc)) from None
        latency = time.perf_counter() - t0
        try:
            return self._reply(resp, latency)
        except (AttributeError, TypeError, ValueError, IndexError) as exc:
            raise malformed(f"{type(exc).__name__}: {exc}") from None

    @staticmethod
    def _reply(resp: Any, latency: float) -> ModelReply:
        candidates = getattr(resp, "candidates", None)
        if not candidates:
            raise malformed("response without candidates")
        content = candidates[0].content
        text = "".join(
            p.text
            for p in ((content.parts if content is not None else None) or [])
            if isinstance(getattr(p, "text", None), str) and not getattr(p, "thought", False)
        )
        m = resp.usage_metadata
        thoughts = _count(getattr(m, "thoughts_token_count", None)) or 0
        visible = _count(getattr(m, "candidates_token_count", None))
        usage = Usage(
            input_tokens=_count(getattr(m, "prompt_token_count", None)),
            output_tokens=None if visible is None else visible + thoughts,
            reasoning_tokens=thoughts,
            cached_tokens=_count(getattr(m, "cached_content_token_count", None)) or 0,
        )
        if m is None:
            usage = Usage.unknown()
        finish = candidates[0].finish_reason
        return ModelReply(
            text,
            usage,
            latency,
            getattr(resp, "response_id", None),
            str(getattr(finish, "value", finish)) if finish is not None else None,
        )

    def _msg(self, exc: BaseException) -> str:
        return redact(f"{type(exc).__name__}: {exc}", [self._key])

    async def aclose(self) -> None:
        aclose = getattr(self.client.aio, "aclose", None)
        if aclose is not None:
            await aclose()


def _count(v: Any) -> int | None:
    return v if isinstance(v, int) and not isinstance(v, bool) and v >= 0 else None
