"""Asynchronous model calls: per-provider connection limits, cache, retries with backoff.

Each attempt runs under a wall-clock deadline (`ModelRequest.timeout_s`) that covers the whole
call: connecting, waiting and reading the body, so a server that trickles its body is cut off.
A retryable failure (429, 5xx, deadline, dropped connection, malformed body) is retried with
exponential backoff and jitter, waiting at least Retry-After (seconds or an HTTP date) up to
`RetryPolicy.max_retry_after_s`; after `max_attempts` the outcome carries the error and the
sample is an `error` record: no model result. No exception of one call escapes `ask`. Usage
reported by failed attempts is kept.
"""

from __future__ import annotations

import asyncio
import random
import time
from collections.abc import Awaitable, Callable, Sequence
from dataclasses import dataclass, field

from harvestbench.vlm.cache import ResponseCache
from harvestbench.vlm.providers.base import Provider
from harvestbench.vlm.types import ModelReply, ModelRequest, ProviderError, Usage


@dataclass
class Outcome:
    """What one sample's model call came to."""

    reply: ModelReply | None
    error: str | None = None
    error_kind: str | None = None
    attempts: int = 0
    cached: bool = False
    usage: Usage = field(default_factory=Usage)  # every attempt's usage, failed ones included
    latency_s: float = 0.0

    @property
    def ok(self) -> bool:
        return self.reply is not None


@dataclass
class RetryPolicy:
    max_attempts: int = 5
    base_s: float = 1.0
    max_s: float = 60.0
    jitter: float = 0.5  # the delay is multiplied by a factor in [1 - jitter, 1 + jitter]
    max_retry_after_s: float = 120.0  # a longer Retry-After is cut to this

    def delay(self, attempt: int, retry_after: float | None, rng: random.Random) -> float:
        if retry_after is not None:
            return min(self.max_retry_after_s, retry_after)
        d = min(self.max_s, self.base_s * 2.0 ** (attempt - 1))
        return float(d * (1.0 + self.jitter * (2.0 * rng.random() - 1.0)))


class Querier:
    """Runs requests against providers with a cache and a retry policy."""

    def __init__(
        self,
        cache: ResponseCache | None = None,
        policy: RetryPolicy | None = None,
        sleep: Callable[[float], Awaitable[None]] = asyncio.sleep,
        seed: int = 0,
    ) -> None:
        self.cache = cache
        self.policy = policy or RetryPolicy()
        self.sleep = sleep
        self.rng = random.Random(seed)

    async def ask(self, provider: Provider, request: ModelRequest, limit: asyncio.Semaphore | None = None) -> Outcome:
        key = request.cache_key
        if self.cache is not None and key:
            hit = self.cache.get(key)
            if hit is not None:
                return Outcome(hit, cached=True, usage=hit.usage, latency_s=hit.latency_s)
        out = Outcome(None)
        t0 = time.perf_counter()
        for attempt in range(1, self.policy.max_attempts + 1):
            out.attempts = attempt
            try:
                if limit is not None:
                    async with limit:
                        reply = await _attempt(provider, request)
                else:
                    reply = await _attempt(provider, request)
            except ProviderError as exc:
                out.usage.add(exc.usage)
                out.error, out.error_kind = str(exc), exc.kind
                if not exc.retryable or attempt == self.policy.max_attempts:
                    break
                await self.sleep(self.policy.delay(attempt, exc.retry_after_s, self.rng))
                continue
            out.usage.add(reply.usage)
            out.reply, out.error, out.error_kind = reply, None, None
            if self.cache is not None and key:
                self.cache.put(key, provider.name, request.model_id, reply)
            break
        out.latency_s = time.perf_counter() - t0
        return out

    async def ask_batch(self, provider: Provider, requests: Sequence[ModelRequest]) -> list[Outcome]:
        """`ask` for a batch (a provider with a `batch_size`): the cache first, then the misses in
        one `complete_batch`; a retryable failure is tried again with the others that failed. Each
        outcome's latency is its reply's (an in-process model: its share of the batch's time)."""
        outs = [Outcome(None) for _ in requests]
        pending = []
        for i, request in enumerate(requests):
            hit = self.cache.get(request.cache_key) if self.cache is not None and request.cache_key else None
            if hit is None:
                pending.append(i)
            else:
                outs[i] = Outcome(hit, cached=True, usage=hit.usage, latency_s=hit.latency_s)
        attempt = 0
        while pending:
            attempt += 1
            t0 = time.perf_counter()
            results = await _batch_attempt(provider, [requests[i] for i in pending])
            share = (time.perf_counter() - t0) / len(pending)
            again, wait = [], None
            for i, res in zip(pending, results, strict=True):
                out = outs[i]
                out.attempts = attempt
                out.usage.add(res.usage)
                if isinstance(res, ProviderError):
                    out.error, out.error_kind, out.latency_s = str(res), res.kind, out.latency_s + share
                    if res.retryable and attempt < self.policy.max_attempts:
                        again.append(i)
                        if res.retry_after_s is not None:
                            wait = max(wait or 0.0, res.retry_after_s)
                    continue
                out.reply, out.error, out.error_kind, out.latency_s = res, None, None, res.latency_s
                key = requests[i].cache_key
                if self.cache is not None and key:
                    self.cache.put(key, provider.name, requests[i].model_id, res)
            pending = again
            if pending:
                await self.sleep(self.policy.delay(attempt, wait, self.rng))
        return outs


async def _batch_attempt(provider: Provider, requests: list[ModelRequest]) -> list[ModelReply | ProviderError]:
    """One `complete_batch`; an exception, or a wrong count of results, fails every request."""
    try:
        results = await provider.complete_batch(requests)
    except ProviderError as exc:
        return [exc for _ in requests]
    except Exception as exc:  # a bug or a surprise: these samples' error, never the run's
        return [ProviderError("internal", f"{type(exc).__name__}: {exc}"[:300]) for _ in requests]
    if len(results) != len(requests):
        return [ProviderError("internal", f"{len(results)} results for {len(requests)} requests") for _ in requests]
    bad = ProviderError("internal", "not a reply")
    return [r if isinstance(r, ProviderError | ModelReply) else bad for r in results]


async def _attempt(provider: Provider, request: ModelRequest) -> ModelReply:
    """One call under the request's wall-clock deadline; every failure becomes a ProviderError."""
    try:
        reply = await asyncio.wait_for(provider.complete(request), request.timeout_s)
    except ProviderError:
        raise
    except TimeoutError:
        raise ProviderError("timeout", f"no complete reply within the {request.timeout_s:g} s deadline") from None
    except Exception as exc:  # a bug or an SDK surprise: this sample's error, never the run's
        raise ProviderError("internal", f"{type(exc).__name__}: {exc}"[:300]) from None
    if not isinstance(reply.text, str):
        raise ProviderError("malformed", f"reply text is {type(reply.text).__name__}")
    return reply
