"""Model samples through provider batch APIs (`batch:` in a run config, `run --batch`): the
run's side of `vlm/batches/`.

Samples are grouped per model into batches of at most `batch.size` requests; each request's
custom id is the batch's client tag and the sample key. Before a batch is submitted its intent
(tag, model, keys) is in the run folder's ledger (`vlm/batches/ledger.py`); the batch id is
written as soon as the provider returns it. A run first adopts what an earlier, killed run
left: an intent without an id is looked up at the provider by its tag (found: adopted; not
found: it never reached the provider, and its samples are free again); a sample in an open batch
is never submitted again. Then it submits what was never submitted, runs the other samples
(the executor), and polls its batches every `poll_s` until they end or `max_wait_h` has passed
(those still in flight are collected by the next run of the same command). Each request's
result becomes that sample's record: `done` with its reply, or `error` with the provider's
per-request error; an expired or cancelled batch leaves its unfinished samples as `error` of
kind `batch_expired`, a batch rejected at validation each of its samples an `error` with the
provider's message. A batch sample's cost is at the registry's batch discount (unknown where
the discount is). An OpenAI-compatible model goes through batches where its server answers the
probe (`vlm/batches/probe.py`, once per base URL and key at the start of the run); elsewhere, and for
providers without a batch API, its samples run per call, with a notice naming the model and why."""

from __future__ import annotations

import asyncio
import time
from collections.abc import Callable, Sequence
from typing import TYPE_CHECKING

from harvestbench.data.samples import Sample
from harvestbench.experiments.config import BatchConfig, RunConfig
from harvestbench.experiments.work import Emit, SceneCache, error_record, model_request, outcome_record
from harvestbench.vlm.batches import batch_limits, has_batches, make_batch_backend, per_call_reasons
from harvestbench.vlm.batches.base import BatchBackend, BatchState, custom_id
from harvestbench.vlm.batches.ledger import Ledger, LedgerEntry, new_tag
from harvestbench.vlm.cache import ResponseCache
from harvestbench.vlm.types import ModelReply, ProviderError

if TYPE_CHECKING:
    from pathlib import Path

    from harvestbench.experiments.executors.base import RunContext
    from harvestbench.vlm.registry import ModelEntry
    from harvestbench.vlm.types import ModelRequest


def batch_config(cfg: RunConfig) -> BatchConfig | None:
    """The run's batch settings, or None when batches are off."""
    if cfg.batch is False:
        return None
    return BatchConfig() if cfg.batch is True else cfg.batch


def split_batched(
    todo: Sequence[Sample], cfg: RunConfig, entries: dict[str, ModelEntry], run_dir: Path
) -> tuple[list[Sample], list[Sample], dict[str, str]]:
    """(samples sent through batches, the others, the models with samples to do that run per
    call with batches on, each with why): with batches on, every model sample whose provider has
    a batch API (an OpenAI-compatible server's probed here, once per base URL and key); with batches
    off, those in a batch an earlier run left open (they are collected from it, never called
    again)."""
    on = batch_config(cfg) is not None
    open_keys = {k for e in Ledger(run_dir).entries() if e.closed is None for k in e.keys}
    models = {s.method for s in todo if s.kind == "model"}
    per_call = per_call_reasons(entries[m] for m in sorted(models)) if on else {}
    batched = [
        s for s in todo
        if s.kind == "model" and has_batches(entries[s.method].provider)
        and (s.key in open_keys or (on and s.method not in per_call))
    ]  # fmt: skip
    keys = {s.key for s in batched}
    return batched, [s for s in todo if s.key not in keys], per_call


def _iso(t: float) -> str:
    return time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime(t))


class BatchRun:
    """The batch samples of one run: `submit` (adopting first), then `collect`."""

    def __init__(self, samples: Sequence[Sample], ctx: RunContext, emit: Emit, run_dir: Path,
                 status: Callable[[str], None] = lambda line: None, per_call: Sequence[str] = ()) -> None:  # fmt: skip
        opts = batch_config(ctx.cfg)
        self.per_call = set(per_call)  # models whose new samples run per call (their server has no batches now)
        self.freed: list[Sample] = []  # samples neither in a batch nor recorded: the caller runs them per call
        self.opts = opts if opts is not None else BatchConfig()
        self.ctx, self.emit, self.status = ctx, emit, status
        self.ledger = Ledger(run_dir)
        self.by_key = {s.key: s for s in samples}
        self.models = sorted({s.method for s in samples})
        self.scenes = SceneCache()
        self.flying: list[LedgerEntry] = []
        self.states: dict[str, BatchState] = {}
        self.done_batches = 0
        self.stuck: list[LedgerEntry] = []  # batches whose state the provider refused to give (left open)
        self._cache: ResponseCache | None = None
        if ctx.use_cache:  # a hit is not submitted; a batch's replies are stored as a call's are
            from harvestbench.data.suites import cache_root

            self._cache = ResponseCache(ctx.cache_path or cache_root() / "responses.sqlite")

    # ------------------------------------------------------------ submit

    def submit(self) -> list[Sample]:
        """Adopt, then submit; the samples left to run per call (of an intent that never reached
        a server that now runs per call, or with batches off)."""
        asyncio.run(self._submit())
        return self.freed

    async def _submit(self) -> None:
        for name in self.models:
            entry = self.ctx.entries[name]
            group = [s for s in self.by_key.values() if s.method == name]
            try:
                backend = make_batch_backend(entry, timeout_s=self.ctx.cfg.timeout_s)
            except Exception as exc:  # an SDK that cannot start: every sample of this model errs
                for s in group:
                    self.emit(error_record(s, exc, kind="config"))
                continue
            try:
                if await self._adopt(name, backend, group):
                    busy = {k for e in self.flying for k in e.keys}
                    fresh = [s for s in group if s.key not in busy]
                    if batch_config(self.ctx.cfg) is not None and name not in self.per_call:
                        await self._send(entry, backend, fresh)
                    else:
                        self.freed += fresh
            finally:
                await backend.aclose()
        self._report()

    async def _adopt(self, name: str, backend: BatchBackend, group: list[Sample]) -> bool:
        """Take over this model's open batches from the ledger; an intent without a batch id is
        looked up at the provider by its tag. False (with an error record for each sample) when
        the provider cannot be asked: nothing may be submitted while an intent is unresolved."""
        blocked: ProviderError | None = None
        for e in self.ledger.entries():
            if e.model != name or e.closed is not None:
                continue
            if e.batch_id is None:
                try:
                    found = await backend.find(e.tag, e.at - 600.0)
                except ProviderError as exc:
                    blocked = exc
                    continue
                if not found:
                    self.ledger.closed(e, "dropped")  # never reached the provider
                    continue
                self.ledger.submitted(e, found[0])
            self.flying.append(e)
        if blocked is None:
            return True
        busy = {k for e in self.flying for k in e.keys}
        for s in group:
            if s.key not in busy:  # (those of adopted batches are collected as usual)
                why = f"a batch left by an earlier run cannot be looked up yet, so none is submitted: {blocked}"
                self.emit(error_record(s, RuntimeError(why), kind=blocked.kind))
        return False

    async def _send(self, entry: ModelEntry, backend: BatchBackend, fresh: list[Sample]) -> None:
        items: list[tuple[Sample, ModelRequest]] = []
        for s in fresh:
            built = self._request(s, entry, backend)
            hit = self._cache.get(built.cache_key) if built and built.cache_key and self._cache else None
            if hit is not None:
                self._record(s, priced(entry), hit, time.time(), cached=True)
            elif built is not None:
                items.append((s, built))
        for i in range(0, len(items), self.opts.size):
            chunk = items[i : i + self.opts.size]
            tag = new_tag()
            e = self.ledger.intent(tag, entry.name, [s.key for s, _ in chunk], entry.provider)
            try:
                batch_id = await backend.submit(tag, [(custom_id(tag, s.key), r) for s, r in chunk])
            except ProviderError as exc:
                if not exc.retryable:  # refused: nothing was accepted
                    self.ledger.closed(e, "refused")
                # else the submission may have reached the provider: the next run looks it up
                for s, _ in chunk:
                    self.emit(error_record(s, RuntimeError(f"batch submission failed: {exc}"), kind=exc.kind))
                continue
            self.ledger.submitted(e, batch_id)
            self.flying.append(e)

    def _request(self, s: Sample, entry: ModelEntry, backend: BatchBackend) -> ModelRequest | None:
        try:
            return model_request(s, self.scenes(s.scene_dir), entry, backend.limits, self.ctx.cfg)
        except Exception as exc:  # an unreadable scene file: this sample only
            self.emit(error_record(s, exc))
            return None

    # ------------------------------------------------------------ collect

    def collect(self) -> int:
        """Poll until every batch of the run has ended (or `max_wait_h`); the number left in flight."""
        try:
            if self.flying:
                asyncio.run(self._collect())
        finally:
            if self._cache is not None:
                self._cache.close()
        return len(self.flying) + len(self.stuck)

    async def _collect(self) -> None:
        deadline = time.monotonic() + self.opts.max_wait_h * 3600.0
        backends: dict[str, BatchBackend] = {}
        try:
            while self.flying:
                for e in list(self.flying):
                    if e.model not in backends:
                        backends[e.model] = make_batch_backend(
                            self.ctx.entries[e.model], timeout_s=self.ctx.cfg.timeout_s
                        )
                    backend = backends[e.model]
                    try:
                        st = self.states[e.tag] = await backend.state(str(e.batch_id))
                        self.ledger.seen(e, st.status or st.phase, st.total, st.completed, st.failed)
                        if st.phase != "running":
                            await self._finish(e, st, backend)
                    except ProviderError as exc:  # the provider could not be asked now: ask again
                        self.status(f"batch {e.batch_id}: state not read ({exc.kind}: {str(exc)[:120]})")
                        if not exc.retryable:  # unknown to the provider, or no access: left for a later run
                            self.flying.remove(e)
                            self.stuck.append(e)
                self._report()
                if not self.flying or time.monotonic() > deadline:
                    break
                await asyncio.sleep(self.opts.poll_s)
        finally:
            for b in backends.values():
                await b.aclose()

    async def _finish(self, e: LedgerEntry, st: BatchState, backend: BatchBackend) -> None:
        """Every sample of an ended batch to its record, then the batch closed in the ledger."""
        results = {} if st.phase == "failed" else await backend.results(str(e.batch_id))
        entry = priced(self.ctx.entries[e.model])
        submitted = e.submitted_at or e.at
        for key in e.keys:
            s = self.by_key.get(key)
            if s is None:  # not a sample this run has to do (done already, or not selected)
                continue
            result = results.get(custom_id(e.tag, key))
            if st.phase == "failed":
                result = ProviderError("client", f"batch {e.batch_id} rejected at validation: {st.message}")
            elif result is None and st.phase == "expired":
                result = ProviderError(
                    "batch_expired", f"batch {e.batch_id} expired or was cancelled before this request ran"
                )
            elif result is None:
                result = ProviderError("malformed", f"batch {e.batch_id} ended without a result for this request")
            self._record(s, entry, result, submitted)
        self.ledger.closed(e, st.phase)
        self.flying.remove(e)
        self.done_batches += 1

    def _record(self, s: Sample, entry: ModelEntry, result: ModelReply | ProviderError, submitted: float,
                cached: bool = False) -> None:  # fmt: skip
        from harvestbench.vlm.query import Outcome

        cfg = self.ctx.cfg
        try:
            scene = self.scenes(s.scene_dir)
            request = model_request(s, scene, entry, batch_limits(entry.provider), cfg)
            if isinstance(result, ModelReply):
                outcome = Outcome(result, attempts=0 if cached else 1, cached=cached, usage=result.usage)
                if not cached and self._cache is not None and request.cache_key:
                    self._cache.put(request.cache_key, entry.provider, request.model_id, result)
            else:
                outcome = Outcome(None, str(result), result.kind, attempts=1, usage=result.usage)
            outcome.latency_s = (
                result.latency_s if cached and isinstance(result, ModelReply) else time.time() - submitted
            )
            self.emit(outcome_record(s, scene, entry, outcome, request, cfg.robot, cfg.lift_depth, _iso(submitted)))
        except Exception as exc:  # a scene file broken since submission, a harness fault
            self.emit(error_record(s, exc, _iso(submitted)))

    # ------------------------------------------------------------ progress

    def _report(self) -> None:
        self.status(status_line(self.flying, self.states, self.done_batches))


def priced(entry: ModelEntry) -> ModelEntry:
    """The entry at its batch price (the registry's batch discount; unknown where that is)."""
    return entry.model_copy(update={"price_per_mtok": entry.batch_discount.applied(entry.price_per_mtok)})


def status_line(flying: Sequence[LedgerEntry], states: dict[str, BatchState], done: int) -> str:
    """Batches in progress (with request counts and the time since the oldest was submitted) and done."""
    if not flying and not done:
        return ""
    completed = sum((states[e.tag].completed or 0) + (states[e.tag].failed or 0) for e in flying if e.tag in states)
    total = sum(len(e.keys) for e in flying)
    oldest = min((e.submitted_at or e.at for e in flying), default=None)
    age = "" if oldest is None else f", oldest submitted {_age(time.time() - oldest)} ago"
    return (f"batches: {len(flying) + done} submitted, {len(flying)} in progress ({completed}/{total} requests){age}, "
            f"{done} done")  # fmt: skip


def _age(seconds: float) -> str:
    s = int(max(0.0, seconds))
    return f"{s // 3600}h{s % 3600 // 60:02d}m" if s >= 3600 else f"{s // 60}m{s % 60:02d}s"
