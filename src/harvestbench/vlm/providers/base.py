"""The interface every provider implements."""

from __future__ import annotations

import datetime
import email.utils
import json
import math
import re
import time
from abc import ABC, abstractmethod
from collections.abc import Sequence
from types import ModuleType
from typing import Any

from harvestbench.vlm.images import ImageLimits
from harvestbench.vlm.registry import ModelEntry
from harvestbench.vlm.types import ErrorKind, ModelReply, ModelRequest, ProviderError


def parse_retry_after(value: str | None, now: float | None = None) -> float | None:
    """Seconds to wait from a Retry-After header: delta-seconds, or an HTTP date (RFC 9110)."""
    if not value or not isinstance(value, str):
        return None
    text = value.strip()
    try:
        seconds = float(text)
    except ValueError:
        try:
            when = email.utils.parsedate_to_datetime(text)
        except (TypeError, ValueError, IndexError):
            return None
        if when.tzinfo is None:  # HTTP dates are GMT
            when = when.replace(tzinfo=datetime.UTC)
        seconds = when.timestamp() - (time.time() if now is None else now)
    return max(0.0, seconds) if math.isfinite(seconds) else None


def malformed(what: str) -> ProviderError:
    """A 200 response whose body is not what the wire format promises."""
    return ProviderError("malformed", f"malformed response body: {what}")


def token_count(obj: Any, *names: str) -> int | None:
    """A non-negative integer count from `obj[name]` (the first name present), else None (unknown)."""
    if not isinstance(obj, dict):
        return None
    for name in names:
        if name in obj:
            v = obj[name]
            return v if isinstance(v, int) and not isinstance(v, bool) and v >= 0 else None
    return None


def detail_count(usage: dict[str, Any], details: str, name: str) -> int | None:
    """A count inside a usage details object (`completion_tokens_details.reasoning_tokens`): 0
    when the details or the count are not reported, None (unknown) when either has the wrong type."""
    obj = usage.get(details)
    if obj is None:
        return 0
    if not isinstance(obj, dict):
        return None
    return 0 if obj.get(name) is None else token_count(obj, name)


def json_body(content: bytes | str) -> Any:
    """The decoded JSON body of a response, or a malformed-body error."""
    try:
        return json.loads(content)
    except (ValueError, UnicodeDecodeError):
        text = content if isinstance(content, str) else content[:60].decode("utf-8", errors="replace")
        head = text[:60].replace("\n", " ")
        raise malformed(f"not JSON ({head!r}...)") from None


def sdk_error(sdk: ModuleType, exc: Exception, message: str) -> ProviderError | None:
    """The ProviderError for an exception of the `openai` or `anthropic` SDK (both share one error
    hierarchy), or None when it is not one of theirs."""
    if isinstance(exc, sdk.RateLimitError):
        return ProviderError("rate_limit", message, 429, parse_retry_after(exc.response.headers.get("retry-after")))
    if isinstance(exc, sdk.APITimeoutError):  # a subclass of APIConnectionError: test it first
        return ProviderError("timeout", message)
    if isinstance(exc, sdk.APIConnectionError):
        return ProviderError("connection", message)
    if isinstance(exc, sdk.AuthenticationError | sdk.PermissionDeniedError):
        return ProviderError("auth", message, exc.status_code)
    if isinstance(exc, sdk.APIStatusError):
        code = exc.status_code
        kind: ErrorKind = "server" if code >= 500 else "timeout" if code == 408 else "client"  # 408: retried
        return ProviderError(kind, message, code, parse_retry_after(exc.response.headers.get("retry-after")))
    if isinstance(exc, sdk.APIResponseValidationError | ValueError):
        return ProviderError("malformed", message)
    return None


def schema_rejected(err: ProviderError, request: ModelRequest) -> ProviderError:
    """A client error (4xx) of a request constrained to the plan schema names that setting, since
    the likeliest cause is a model or server that does not take the schema (the provider's own
    reason follows); other errors are returned as they are."""
    if request.response_schema is None or err.kind != "client":
        return err
    message = f"the provider refused the request with response_format json_schema (the plan schema): {err}"
    return ProviderError("client", message, err.status, err.retry_after_s, err.usage)


def redact(text: str, secrets: list[str | None]) -> str:
    """Remove API keys and bearer tokens from a message before it is logged or recorded."""
    for s in secrets:
        if s:
            text = text.replace(s, "[redacted]")
    text = re.sub(r"(?i)(bearer\s+)[A-Za-z0-9._\-]+", r"\1[redacted]", text)
    return re.sub(r"(sk-[A-Za-z0-9_\-]{4})[A-Za-z0-9_\-]+", r"\1[redacted]", text)


class Provider(ABC):
    """One model behind one SDK client. `complete` raises ProviderError on failure.

    A provider with a `batch_size` (an in-process model) gets its samples `batch_size` at a
    time through `complete_batch`, at most `batch_slots` batches at once (one per model copy);
    `identity` is what else decides its replies (its weights), part of the cache key."""

    name: str = "base"
    limits: ImageLimits = ImageLimits()
    batch_size: int | None = None  # None: one request per `complete`, `entry.concurrency` at once
    batch_slots: int = 1
    identity: str | None = None

    def __init__(self, entry: ModelEntry) -> None:
        self.entry = entry

    @classmethod
    def identity_of(cls, entry: ModelEntry) -> str | None:
        """The `identity` this provider would have for `entry`, without building it."""
        return None

    @abstractmethod
    async def complete(self, request: ModelRequest) -> ModelReply: ...

    async def complete_batch(self, requests: Sequence[ModelRequest]) -> list[ModelReply | ProviderError]:
        """A reply or an error for each request, in order (here: each request on its own)."""
        out: list[ModelReply | ProviderError] = []
        for request in requests:
            try:
                out.append(await self.complete(request))
            except ProviderError as exc:
                out.append(exc)
        return out

    async def aclose(self) -> None:
        return None


async def batch_of_one(provider: Provider, request: ModelRequest) -> ModelReply:
    """`complete` of a provider whose own call is `complete_batch`: the request as a batch of one."""
    out = (await provider.complete_batch([request]))[0]
    if isinstance(out, ProviderError):
        raise out
    return out
