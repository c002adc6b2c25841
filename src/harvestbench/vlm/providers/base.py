"""The interface every provider implements."""

from __future__ import annotations

import re
from abc import ABC, abstractmethod
from types import ModuleType

from harvestbench.vlm.images import ImageLimits
from harvestbench.vlm.registry import ModelEntry
from harvestbench.vlm.types import ErrorKind, ModelReply, ModelRequest, ProviderError


def parse_retry_after(value: str | None) -> float | None:
    """Seconds from a Retry-After header (delta-seconds form; HTTP dates are ignored)."""
    if not value:
        return None
    try:
        return max(0.0, float(value.strip()))
    except ValueError:
        return None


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
        kind: ErrorKind = "server" if exc.status_code >= 500 else "client"
        return ProviderError(kind, message, exc.status_code, parse_retry_after(exc.response.headers.get("retry-after")))
    if isinstance(exc, sdk.APIResponseValidationError | ValueError):
        return ProviderError("malformed", message)
    return None


def redact(text: str, secrets: list[str | None]) -> str:
    """Remove API keys and bearer tokens from a message before it is logged or recorded."""
    for s in secrets:
        if s:
            text = text.replace(s, "[redacted]")
    text = re.sub(r"(?i)(bearer\s+)[A-Za-z0-9._\-]+", r"\1[redacted]", text)
    return re.sub(r"(sk-[A-Za-z0-9_\-]{4})[A-Za-z0-9_\-]+", r"\1[redacted]", text)


class Provider(ABC):
    """One model behind one SDK client. `complete` raises ProviderError on failure."""

    name: str = "base"
    limits: ImageLimits = ImageLimits()

    def __init__(self, entry: ModelEntry) -> None:
        self.entry = entry

    @abstractmethod
    async def complete(self, request: ModelRequest) -> ModelReply: ...

    async def aclose(self) -> None:
        return None
