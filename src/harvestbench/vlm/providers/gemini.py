"""Google Gemini, on the `google-genai` SDK."""

from __future__ import annotations

import time
from typing import Any

from harvestbench.vlm.images import ImageLimits
from harvestbench.vlm.providers.base import (
    Provider,
    json_body,
    malformed,
    parse_retry_after,
    redact,
    schema_rejected,
    token_count,
)
from harvestbench.vlm.registry import ModelEntry
from harvestbench.vlm.types import ErrorKind, ModelReply, ModelRequest, ProviderError, Usage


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

    def request_parts(self, request: ModelRequest) -> tuple[list[Any], dict[str, Any]]:
        """(contents, generation config) of a request (a call's, and a batch job's inline request)."""
        types = self._types
        parts: list[Any] = [types.Part.from_bytes(data=img.data, mime_type=img.mime) for img in request.images]
        parts.append(types.Part.from_text(text=request.text))
        config: dict[str, Any] = {"max_output_tokens": request.params.max_output_tokens, **request.params.extra}
        if request.params.temperature is not None:
            config["temperature"] = request.params.temperature
        if request.response_schema is not None:  # structured output: the reply constrained to the plan schema
            config["response_mime_type"] = "application/json"
            config["response_json_schema"] = request.response_schema
        return [types.Content(role="user", parts=parts)], config

    async def complete(self, request: ModelRequest) -> ModelReply:
        types = self._types
        contents, config = self.request_parts(request)
        # The raw body, checked here field by field: the SDK's typed parse rejects a whole reply
        # for a usage field of the wrong type, and reads a string of candidates as characters.
        config["should_return_http_response"] = True
        t0 = time.perf_counter()
        try:
            resp = await self.client.aio.models.generate_content(
                model=request.model_id, contents=contents, config=types.GenerateContentConfig(**config)
            )
        except Exception as exc:
            err = self.provider_error(exc)
            if err is None:
                raise
            raise schema_rejected(err, request) from None
        latency = time.perf_counter() - t0
        raw = getattr(getattr(resp, "sdk_http_response", None), "body", None)
        text, usage, finish, ident = generate_content_reply(json_body(raw if isinstance(raw, str | bytes) else b""))
        return ModelReply(text, usage, latency, ident, finish)

    def provider_error(self, exc: BaseException) -> ProviderError | None:
        """The ProviderError of an exception of the SDK or its HTTP client (None: not one of theirs)."""
        if isinstance(exc, self._errors.APIError):
            code = int(getattr(exc, "code", 0) or 0)
            headers = getattr(getattr(exc, "response", None), "headers", None) or {}
            retry = parse_retry_after(headers.get("retry-after") if hasattr(headers, "get") else None)
            if retry is None:
                retry = retry_info(getattr(exc, "details", None))
            return ProviderError(status_kind(code), self.error_text(exc), code or None, retry)
        if isinstance(exc, self._timeouts):
            return ProviderError("timeout", self.error_text(exc))
        if isinstance(exc, self._transport):
            return ProviderError("connection", self.error_text(exc))
        if isinstance(exc, ValueError | KeyError | TypeError):
            return ProviderError("malformed", self.error_text(exc))
        return None

    def error_text(self, exc: BaseException) -> str:
        return redact(f"{type(exc).__name__}: {exc}", [self._key])

    async def aclose(self) -> None:
        aclose = getattr(self.client.aio, "aclose", None)
        if aclose is not None:
            await aclose()


def status_kind(code: int) -> ErrorKind:
    """The error kind of an HTTP status (or a google.rpc.Status code given with status 200)."""
    if code == 429:
        return "rate_limit"
    if code in (401, 403):
        return "auth"
    if 400 <= code < 500:
        return "client"
    return "server" if code >= 500 else "malformed"


def retry_info(details: Any) -> float | None:
    """Seconds from a google.rpc.RetryInfo in an error body (`"retryDelay": "1.5s"`), else None."""
    err = details.get("error") if isinstance(details, dict) else None
    for d in (err.get("details") if isinstance(err, dict) else None) or []:
        delay = d.get("retryDelay") if isinstance(d, dict) else None
        if isinstance(delay, str) and delay.endswith("s"):
            return parse_retry_after(delay[:-1])
    return None


def generate_content_reply(body: Any) -> tuple[str, Usage, str | None, str | None]:
    """(text, usage, finish reason, id) of a generateContent body, checked field by field.

    Thought parts are not the answer. A candidate without content or parts (a SAFETY stop, an
    empty turn) and a prompt blocked by `promptFeedback.blockReason` are readable answers with
    no text; an error object with status 200 is an error of its code; anything else that is not
    the wire format is a malformed-body error."""
    if not isinstance(body, dict):
        raise malformed(f"expected a JSON object, got {type(body).__name__}")
    usage = usage_metadata(body.get("usageMetadata"))
    ident = body.get("responseId") if isinstance(body.get("responseId"), str) else None
    candidates = body.get("candidates")
    if candidates is None or candidates == []:
        err, feedback = body.get("error"), body.get("promptFeedback")
        if isinstance(err, dict) and isinstance(err.get("code"), int) and err["code"] >= 400:
            raise ProviderError(status_kind(err["code"]), f"error in a 200 response: {str(err)[:200]}", err["code"])
        block = feedback.get("blockReason") if isinstance(feedback, dict) else None
        if isinstance(block, str):
            return "", usage, f"prompt blocked: {block}", ident
        raise malformed("no candidates" if candidates == [] else f"no candidates: {str(body)[:200]}")
    if not isinstance(candidates, list):
        raise malformed(f"'candidates' is {type(candidates).__name__}, not a list")
    cand = candidates[0]
    if not isinstance(cand, dict):
        raise malformed(f"candidate is {type(cand).__name__}")
    content = cand.get("content")
    parts = content.get("parts") if isinstance(content, dict) else None
    if not (content is None or isinstance(content, dict)) or not (parts is None or isinstance(parts, list)):
        raise malformed(f"candidate content is {type(content).__name__}, parts {type(parts).__name__}")
    texts = []
    for part in parts or []:
        if not isinstance(part, dict) or not isinstance(part.get("text", ""), str):
            raise malformed(f"a part is not text: {str(part)[:100]}")
        if "text" in part and part.get("thought") is not True:
            texts.append(part["text"])
    finish = cand.get("finishReason")
    return "".join(texts), usage, finish if isinstance(finish, str) else None, ident


def usage_metadata(m: Any) -> Usage:
    """Usage of a `usageMetadata`; proto3 JSON leaves out zero counts, so an absent thought or
    candidate count is 0 (the latter is found from the total), a count of the wrong type unknown."""
    if not isinstance(m, dict):
        return Usage.unknown()
    prompt = _count(m, "promptTokenCount", None)
    thoughts = _count(m, "thoughtsTokenCount", 0)
    if "candidatesTokenCount" in m:
        visible = _count(m, "candidatesTokenCount", None)
        output = None if visible is None or thoughts is None else visible + thoughts
    else:  # visible output 0, or not reported: the total says which
        total, tools = _count(m, "totalTokenCount", None), _count(m, "toolUsePromptTokenCount", 0)
        output = None
        if total is not None and prompt is not None and tools is not None and total >= prompt + tools:
            output = total - prompt - tools
    return Usage(prompt, output, thoughts, _count(m, "cachedContentTokenCount", 0))


def _count(m: dict[str, Any], name: str, absent: int | None) -> int | None:
    """A count (proto3 JSON allows a decimal string), `absent` when left out, None when not a count."""
    v = m.get(name)
    if v is None:
        return absent
    if isinstance(v, str) and v.isascii() and v.isdigit():
        return int(v)
    return token_count(m, name)
