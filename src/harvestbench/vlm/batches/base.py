"""What every batch backend offers: submit a batch of requests under a client tag, find the
batches that carry a tag, read a batch's state, and read its per-request results."""

from __future__ import annotations

from abc import ABC, abstractmethod
from dataclasses import dataclass
from typing import Literal

from harvestbench.vlm.images import ImageLimits
from harvestbench.vlm.types import ErrorKind, ModelReply, ModelRequest, ProviderError

# running: accepted, not finished; ended: every request has its result; expired: the provider
# stopped it (expired or cancelled) with some requests unfinished; failed: rejected as a whole
# (validation), no request ran
Phase = Literal["running", "ended", "expired", "failed"]
TAG_KEY = "harvestbench_tag"  # the batch metadata field that carries the client tag


@dataclass(frozen=True)
class BatchState:
    batch_id: str
    phase: Phase
    total: int | None = None  # request counts as the provider reports them (None: not reported)
    completed: int | None = None
    failed: int | None = None
    message: str = ""  # the provider's reason, for a failed batch
    status: str = ""  # the provider's own word for the state (`in_progress`, `JOB_STATE_RUNNING`, ...)


def custom_id(tag: str, key: str) -> str:
    """A request's custom id: the client tag and the sample key (letters, digits and '-': every
    provider's custom-id alphabet), so a result names its sample and its batch."""
    return f"{tag}-{key}"


def key_of(cid: str) -> str:
    """The sample key of a custom id (`custom_id`)."""
    return cid.rsplit("-", 1)[-1]


class BatchBackend(ABC):
    """One model's batches through its provider's official SDK."""

    name: str = "base"
    limits: ImageLimits = ImageLimits()  # the provider's image limits (as its per-call adapter's)

    @abstractmethod
    async def submit(self, tag: str, items: list[tuple[str, ModelRequest]]) -> str:
        """Submit (custom id, request) pairs as one batch carrying `tag`; returns the batch id."""

    @abstractmethod
    async def find(self, tag: str, since: float) -> list[str]:
        """Ids of the provider's batches that carry `tag`, created at or after `since` (Unix s)."""

    @abstractmethod
    async def state(self, batch_id: str) -> BatchState: ...

    @abstractmethod
    async def results(self, batch_id: str) -> dict[str, ModelReply | ProviderError]:
        """Each finished request's reply or error, by custom id (unfinished ones are absent)."""

    async def aclose(self) -> None:
        return None


def status_error(code: int | None, message: str) -> ProviderError:
    """A per-request error of a batch result as the error kind its HTTP status means."""
    kind: ErrorKind = (
        "rate_limit" if code == 429 else "auth" if code in (401, 403) else "timeout" if code == 408
        else "server" if code is None or code >= 500 else "client"
    )  # fmt: skip
    return ProviderError(kind, message[:500], code)
