"""The local executor: every stage of a sample (`experiments/work.py`) in this process; planner
samples one after another, model samples of all models at once on one event loop (each model
with its own connection limit), each reply finished as soon as its call returns."""

from __future__ import annotations

import asyncio
from collections.abc import Sequence

from harvestbench.data.samples import Sample
from harvestbench.experiments.executors.base import Emit, Executor, RunContext
from harvestbench.experiments.work import Called, SceneCache, call_models, finish_call, planner_sample
from harvestbench.scene import Scene

__all__ = ["LocalExecutor", "RunContext", "SceneCache", "model_samples"]


async def model_samples(samples: Sequence[Sample], ctx: RunContext, emit: Emit, scenes: SceneCache) -> None:
    """Every model sample called (`work.call_models`) and finished here, in this process."""

    async def here(called: Called, scene: Scene) -> None:
        emit(finish_call(called, scene, ctx.cfg.robot, ctx.cfg.lift_depth))

    await call_models(samples, ctx, emit, scenes, here)


class LocalExecutor(Executor):
    name = "local"

    def run(self, samples: Sequence[Sample], ctx: RunContext, emit: Emit) -> None:
        scenes = SceneCache()
        for s in (s for s in samples if s.kind == "planner"):
            emit(planner_sample(s, ctx.cfg, scenes))
        models = [s for s in samples if s.kind == "model"]
        if models:
            asyncio.run(model_samples(models, ctx, emit, scenes))
