"""OpenAI and any OpenAI-compatible server (vLLM, Ollama, SGLang, LM Studio, hosted GLM), on `openai`."""

from __future__ import annotations

import time
from typing import Any

from harvestbench.vlm.images import ImageLimits
from harvestbench.vlm.plan_schema import SCHEMA_NAME
from harvestbench.vlm.providers.base import (
    Provider,
    detail_count,
    json_body,
    malformed,
    redact,
    schema_rejected,
    sdk_error,
    token_count,
)
from harvestbench.vlm.registry import ModelEntry
from harvestbench.vlm.types import ModelReply, ModelRequest, Usage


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
            {"type": "image_url", "image_url": {"url": img.data_url}} for img in request.images
        ]
        content.append({"type": "text", "text": request.text})
        return [{"role": "user", "content": content}]

    def request_body(self, request: ModelRequest) -> dict[str, Any]:
        """The chat-completions body of a request (a call's, and a batch line's `body`)."""
        body: dict[str, Any] = {"model": request.model_id, "messages": self._messages(request)}
        body.update({self.token_param: request.params.max_output_tokens, **request.params.extra})
        if request.params.temperature is not None:
            body["temperature"] = request.params.temperature
        if request.response_schema is not None:
            body["response_format"] = json_schema_format(request.response_schema)
        return body

    async def complete(self, request: ModelRequest) -> ModelReply:
        openai = self._openai
        t0 = time.perf_counter()
        try:
            # The raw body is read and checked here: the SDK does not validate what it parses, and
            # servers that speak "OpenAI-compatible" differ (content as a list of parts, no usage).
            raw = await self.client.chat.completions.with_raw_response.create(
                timeout=request.timeout_s, **self.request_body(request)
            )
            content = raw.content
        except Exception as exc:
            err = sdk_error(openai, exc, self.error_text(exc))
            if err is None:
                raise
            raise schema_rejected(err, request) from None
        latency = time.perf_counter() - t0
        text, usage, finish, body_id = chat_completion(json_body(content))
        return ModelReply(text, usage, latency, raw.request_id or body_id, finish)

    def error_text(self, exc: Exception) -> str:
        return redact(f"{type(exc).__name__}: {exc}", [self._key])

    async def aclose(self) -> None:
        await self.client.close()


class OpenAICompatibleProvider(OpenAIProvider):
    """Self-hosted and third-party servers: `max_tokens`, key optional."""

    name = "openai-compatible"
    token_param = "max_tokens"

    def __init__(self, entry: ModelEntry, api_key: str | None = None, timeout_s: float = 120.0) -> None:
        if not entry.base_url:
            raise ValueError(
                f"{entry.name}: an OpenAI-compatible model needs a base URL (--base-url, base_url in the run "
                "config, or base_url / base_url_env in the registry); it is never sent to a hosted API by default"
            )
        key = api_key if api_key is not None else entry.api_key()
        super().__init__(entry, api_key=key or "", timeout_s=timeout_s)


def json_schema_format(schema: dict[str, Any]) -> dict[str, Any]:
    """The chat-completions `response_format` of a strict JSON schema (OpenAI's structured outputs;
    vLLM's and SGLang's guided decoding read the same field)."""
    return {"type": "json_schema", "json_schema": {"name": SCHEMA_NAME, "strict": True, "schema": schema}}


def chat_completion(body: Any) -> tuple[str, Usage, str | None, str | None]:
    """(text, usage, finish reason, id) of a chat-completions body, checked field by field.

    Text content given as a list of parts is joined; null content is an empty reply (the model
    said nothing); anything else that is not the wire format is a malformed-body error. Usage
    that is missing or not a count is unknown, never 0."""
    if not isinstance(body, dict):
        raise malformed(f"expected a JSON object, got {type(body).__name__}")
    choices = body.get("choices")
    if not isinstance(choices, list):
        if "error" in body:
            raise malformed(f"error object in a 200 response: {str(body['error'])[:200]}")
        raise malformed(f"'choices' is {type(choices).__name__ if choices is not None else 'missing'}, not a list")
    if not choices:
        raise malformed("'choices' is empty")
    choice = choices[0]
    message = choice.get("message") if isinstance(choice, dict) else None
    if not isinstance(message, dict):
        raise malformed("choices[0].message is not an object")
    text = message_text(message.get("content"))
    u = body.get("usage")
    usage = Usage.unknown()
    if isinstance(u, dict):
        usage = Usage(
            token_count(u, "prompt_tokens"),
            token_count(u, "completion_tokens"),
            detail_count(u, "completion_tokens_details", "reasoning_tokens"),
            detail_count(u, "prompt_tokens_details", "cached_tokens"),
        )
    finish = choice.get("finish_reason")
    ident = body.get("id")
    return text, usage, finish if isinstance(finish, str) else None, ident if isinstance(ident, str) else None


def message_text(content: Any) -> str:
    """A message's text: a string, null (empty), or a list of parts whose text parts are joined."""
    if content is None:
        return ""
    if isinstance(content, str):
        return content
    if isinstance(content, list):
        out = []
        for part in content:
            if isinstance(part, str):
                out.append(part)
            elif isinstance(part, dict) and isinstance(part.get("text"), str):
                out.append(part["text"])
            elif not isinstance(part, dict):
                raise malformed(f"content part is {type(part).__name__}")
        return "".join(out)
    raise malformed(f"message content is {type(content).__name__}, not text")
