"""The local executor: planner samples one after another in this process, model samples of all
models at once on one event loop (each model with its own connection limit)."""

from __future__ import annotations

import asyncio
from collections.abc import Awaitable, Callable, Sequence
from typing import TYPE_CHECKING

from harvestbench.data.samples import Sample
from harvestbench.experiments.executors.base import Emit, Executor, RunContext
from harvestbench.experiments.work import error_record, now, outcome_record, planner_record
from harvestbench.records import Record
from harvestbench.scene import Scene, load_scene

if TYPE_CHECKING:
    from harvestbench.vlm.query import Outcome
    from harvestbench.vlm.registry import ModelEntry
    from harvestbench.vlm.types import ModelRequest


class SceneCache:
    """Each scene folder loaded once per run."""

    def __init__(self) -> None:
        self._scenes: dict[str, Scene] = {}

    def __call__(self, folder: str) -> Scene:
        if folder not in self._scenes:
            self._scenes[folder] = load_scene(folder)
        return self._scenes[folder]


def planner_sample(sample: Sample, ctx: RunContext, scenes: SceneCache | None = None) -> Record:
    """One planner sample, start to record; a fault of the sample is its error record."""
    from harvestbench.methods import PlanOptions

    started = now()
    try:
        scene = (scenes or SceneCache())(sample.scene_dir)
        perception = ctx.cfg.pipeline(sample.method) if sample.method.startswith("traditional") else None
        opts = PlanOptions(ctx.cfg.time_limit_s, ctx.cfg.threads, perception, ctx.cfg.wall_limit_s)
        return planner_record(sample, scene, ctx.cfg.robot, opts)
    except Exception as exc:  # a broken scene file, a planner fault: this sample only
        return error_record(sample, exc, started)


AfterCall = Callable[[Sample, Scene, "ModelEntry", "Outcome", "ModelRequest", str], Awaitable[None]]


async def model_samples(
    samples: Sequence[Sample], ctx: RunContext, emit: Emit, scenes: SceneCache, after_call: AfterCall | None = None
) -> None:
    """Every model sample at once, each model with its own connection limit; a request (with its
    encoded images) is built only when its slot opens. No exception of one sample reaches
    another: each ends as a `done` or an `error` record. The reply is parsed and scored here,
    or by `after_call` (an executor that scores elsewhere), once the call's slot is free."""
    from harvestbench.data.suites import cache_root
    from harvestbench.vlm.cache import ResponseCache
    from harvestbench.vlm.query import Querier, RetryPolicy

    cfg = ctx.cfg
    cache = ResponseCache(ctx.cache_path or cache_root() / "responses.sqlite") if ctx.use_cache else None
    querier = Querier(cache, RetryPolicy(max_attempts=cfg.max_attempts, base_s=cfg.retry_base_s), seed=cfg.seed)
    by_model: dict[str, list[Sample]] = {}
    for s in samples:
        by_model.setdefault(s.method, []).append(s)

    async def one_model(name: str, group: list[Sample]) -> None:
        from harvestbench.vlm.providers import make_provider
        from harvestbench.vlm.route import build_request, prompt_spec

        entry = ctx.entries[name]
        try:
            provider = make_provider(entry, timeout_s=cfg.timeout_s)
        except Exception as exc:  # an SDK that cannot start: every sample of this model errs
            for s in group:
                emit(error_record(s, exc, kind="config"))
            return
        slots = asyncio.Semaphore(cfg.concurrency or entry.concurrency)

        async def one(s: Sample) -> None:
            async with slots:
                started = now()
                try:
                    scene = scenes(s.scene_dir)
                    spec = prompt_spec(scene, s.arms, s.variant, s.zone, s.depth)
                    request = build_request(scene, entry, spec, provider.limits, cfg.timeout_s, s.repeat)
                    outcome = await querier.ask(provider, request)
                except Exception as exc:  # an unreadable scene file, a harness fault: this sample only
                    emit(error_record(s, exc, started))
                    return
            if after_call is not None:
                await after_call(s, scene, entry, outcome, request, started)
                return
            try:
                rec = outcome_record(s, scene, entry, outcome, request, cfg.robot, cfg.lift_depth, started)
            except Exception as exc:
                rec = error_record(s, exc, started)
            emit(rec)

        try:
            await asyncio.gather(*(one(s) for s in group))
        finally:
            await provider.aclose()

    try:
        await asyncio.gather(*(one_model(n, g) for n, g in by_model.items()))
    finally:
        if cache is not None:
            cache.close()


class LocalExecutor(Executor):
    name = "local"

    def run(self, samples: Sequence[Sample], ctx: RunContext, emit: Emit) -> None:
        scenes = SceneCache()
        for s in (s for s in samples if s.kind == "planner"):
            emit(planner_sample(s, ctx, scenes))
        models = [s for s in samples if s.kind == "model"]
        if models:
            asyncio.run(model_samples(models, ctx, emit, scenes))
