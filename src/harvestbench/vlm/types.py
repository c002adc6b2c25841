"""Requests, replies, usage and errors shared by every provider."""

from __future__ import annotations

import base64
import functools
import hashlib
from dataclasses import dataclass, field
from typing import Any, Literal

# Why a sample got no usable reply. "timeout" is the per-call wall-clock deadline; "input" is
# an unreadable scene file; "internal" an unexpected exception inside the harness; "resources"
# an in-process model out of memory on the sample alone (batches are split down to one first);
# "worker" a Ray worker, actor or node lost; "batch_expired": a provider batch expired or was
# cancelled before the sample's request ran.
ErrorKind = Literal[
    "rate_limit", "server", "timeout", "connection", "client", "auth", "malformed", "config", "input", "internal",
    "resources", "worker", "batch_expired",
]  # fmt: skip
RETRYABLE: frozenset[str] = frozenset({"rate_limit", "server", "timeout", "connection", "malformed"})


@dataclass(frozen=True)
class ImagePart:
    """The exact bytes sent for one image, with their hash."""

    data: bytes
    mime: str
    width: int
    height: int
    role: str = "rgb"  # rgb or depth

    @functools.cached_property
    def sha256(self) -> str:
        return hashlib.sha256(self.data).hexdigest()

    @functools.cached_property
    def b64(self) -> str:
        return base64.b64encode(self.data).decode("ascii")

    @functools.cached_property
    def data_url(self) -> str:
        """`data:<mime>;base64,...`, made once per encoded image: every request that sends the
        image shares this one string, instead of a copy of its bytes per call in flight."""
        return f"data:{self.mime};base64," + base64.b64encode(self.data).decode("ascii")

    def describe(self) -> dict[str, Any]:
        return {
            "role": self.role,
            "mime": self.mime,
            "width": self.width,
            "height": self.height,
            "bytes": len(self.data),
            "sha256": self.sha256,
        }


@dataclass(frozen=True)
class GenerationParams:
    max_output_tokens: int = 4096
    temperature: float | None = 0.0
    extra: dict[str, Any] = field(default_factory=dict)

    def to_json(self) -> dict[str, Any]:
        return {"max_output_tokens": self.max_output_tokens, "temperature": self.temperature, **self.extra}


@dataclass(frozen=True)
class ModelRequest:
    """One user turn: images first, then the prompt text."""

    model_id: str
    text: str
    images: tuple[ImagePart, ...]
    params: GenerationParams
    base_url: str | None = None
    timeout_s: float = 120.0  # wall-clock deadline of one call: connect, wait and body
    tag: str | None = None  # e.g. the scene id; not part of the cache key
    cache_key: str | None = None
    # structured outputs (`vlm.plan_schema`): the plan's JSON schema the reply is constrained to;
    # None is the free reply (and leaves the cache key as it was before the field existed)
    response_schema: dict[str, Any] | None = None

    def describe(self) -> dict[str, Any]:
        """What the cache key and the records see: the rendered message with image hashes."""
        return {
            "model_id": self.model_id,
            "base_url": self.base_url,
            "messages": [
                {"role": "user", "content": [*(i.describe() for i in self.images), {"type": "text", "text": self.text}]}
            ],
            "params": self.params.to_json(),
            **({"response_format": {"json_schema": self.response_schema}} if self.response_schema is not None else {}),
        }


def _count(value: Any) -> int | None:
    """A token count as a provider reports it, or None when it is absent or not a count."""
    if isinstance(value, bool) or not isinstance(value, int) or value < 0:
        return None
    return value


def _add(a: int | None, b: int | None) -> int | None:
    return None if a is None or b is None else a + b


@dataclass
class Usage:
    """Tokens as the provider reports them (reasoning tokens are part of output tokens).

    None means unknown (the provider reported no usage, or a value that is not a count):
    unknown is never 0, and a sum with an unknown part is unknown."""

    input_tokens: int | None = 0
    output_tokens: int | None = 0
    reasoning_tokens: int | None = 0
    cached_tokens: int | None = 0

    @classmethod
    def unknown(cls) -> Usage:
        return cls(None, None, None, None)

    @property
    def known(self) -> bool:
        return self.input_tokens is not None and self.output_tokens is not None

    @property
    def total_tokens(self) -> int | None:
        return _add(self.input_tokens, self.output_tokens)

    def add(self, other: Usage) -> None:
        self.input_tokens = _add(self.input_tokens, other.input_tokens)
        self.output_tokens = _add(self.output_tokens, other.output_tokens)
        self.reasoning_tokens = _add(self.reasoning_tokens, other.reasoning_tokens)
        self.cached_tokens = _add(self.cached_tokens, other.cached_tokens)

    def to_json(self) -> dict[str, int | None]:
        return {
            "input_tokens": self.input_tokens,
            "output_tokens": self.output_tokens,
            "reasoning_tokens": self.reasoning_tokens,
            "cached_tokens": self.cached_tokens,
            "total_tokens": self.total_tokens,
        }

    @classmethod
    def from_json(cls, d: Any) -> Usage:
        if not isinstance(d, dict):
            return cls.unknown()
        return cls(
            _count(d.get("input_tokens")),
            _count(d.get("output_tokens")),
            _count(d.get("reasoning_tokens", 0)),
            _count(d.get("cached_tokens", 0)),
        )


@dataclass
class ModelReply:
    text: str
    usage: Usage
    latency_s: float
    request_id: str | None = None
    finish_reason: str | None = None


class ProviderError(Exception):
    """A provider call that failed; `kind` decides whether it is retried."""

    def __init__(
        self,
        kind: ErrorKind,
        message: str,
        status: int | None = None,
        retry_after_s: float | None = None,
        usage: Usage | None = None,
    ) -> None:
        super().__init__(message)
        self.kind = kind
        self.status = status
        self.retry_after_s = retry_after_s
        self.usage = usage if usage is not None else Usage()

    @property
    def retryable(self) -> bool:
        return self.kind in RETRYABLE

    def __reduce__(self) -> tuple[Any, ...]:  # whole across processes (a Ray actor's reply)
        return (ProviderError, (self.kind, str(self), self.status, self.retry_after_s, self.usage))


class MissingKeyError(RuntimeError):
    """The API key's environment variable is not set."""
