"""Where an in-process model (a provider table entry with `local_weights`, e.g. `transformers`)
runs on Ray: in actors that each hold one copy of the model (`ModelWorker`: its weights loaded
once, in the actor's process), fed batches from the driver's event loop by `ActorPool`, the
provider that stands for them there. The driver keeps what it keeps for every model: the
response cache, the batches' order and the records; the actors only generate.

Actors: `executor.model_actors` of them, default one per `options.num_gpus` share of the
cluster's GPUs (each asking for `num_gpus`), or one without GPUs (asking for `num_cpus`). A dead
actor is restarted (on another node when its own died) and its batch retried by Ray; a batch
that still fails is an error of kind `worker` for each of its samples, retried on resume."""

from __future__ import annotations

import asyncio
import importlib
from collections.abc import Callable, Sequence
from typing import TYPE_CHECKING, Any

import ray
import ray.exceptions

from harvestbench.vlm.providers.base import Provider, batch_of_one
from harvestbench.vlm.registry import ModelEntry
from harvestbench.vlm.types import ModelReply, ModelRequest, ProviderError

if TYPE_CHECKING:
    from harvestbench.experiments.config import RunConfig


class ModelWorker:
    """One copy of an in-process model, in an actor's process."""

    def __init__(self, entry: ModelEntry, timeout_s: float) -> None:
        from harvestbench.vlm.providers import make_provider

        self.provider = make_provider(entry, timeout_s=timeout_s)

    def generate(self, requests: list[ModelRequest]) -> list[ModelReply | ProviderError]:
        """A reply or an error for each request of the batch, in order."""
        return asyncio.run(self.provider.complete_batch(requests))


ModelActor = ray.remote(ModelWorker)


class ActorPool(Provider):
    """The driver's provider for an in-process model on Ray: each batch goes to an idle actor (at
    most one batch per actor at once); its limits and identity (the cache key's share) are the
    provider class's own, computed here without loading the model."""

    def __init__(self, entry: ModelEntry, actors: list[Any], timeout_s: float) -> None:
        from harvestbench.vlm.providers.table import provider_spec

        super().__init__(entry)
        spec = provider_spec(entry.provider)
        cls: type[Provider] = getattr(importlib.import_module(spec.module), spec.cls)
        self.name, self.limits = cls.name, cls.limits
        self.identity = cls.identity_of(entry)
        self.batch_size = entry.batch_size or 1
        self.batch_slots = len(actors)
        self.actors = actors
        self._idle: asyncio.Queue[Any] = asyncio.Queue()
        for actor in actors:
            self._idle.put_nowait(actor)

    async def complete(self, request: ModelRequest) -> ModelReply:
        return await batch_of_one(self, request)

    async def complete_batch(self, requests: Sequence[ModelRequest]) -> list[ModelReply | ProviderError]:
        actor = await self._idle.get()
        try:
            result: list[ModelReply | ProviderError] = await actor.generate.remote(list(requests))
            return result
        except ray.exceptions.RayError as exc:  # its actor died and its retries are spent
            why = f"ray: the model actor failed ({type(exc).__name__}); rerun to retry"
            return [ProviderError("worker", why) for _ in requests]
        finally:
            self._idle.put_nowait(actor)

    async def aclose(self) -> None:
        for actor in self.actors:
            ray.kill(actor)


def actor_pool(entry: ModelEntry, cfg: RunConfig, gpus: int, timeout_s: float) -> ActorPool:
    """The actors of an in-process model (see the module docstring), started, and their pool."""
    from harvestbench.vlm.providers.weights import local_options

    opts = local_options(entry.options, entry.name)
    on_gpu = bool(gpus and opts.num_gpus)
    need = {"num_gpus": opts.num_gpus} if on_gpu else {"num_cpus": opts.num_cpus}
    n = cfg.executor.model_actors or (max(1, int(gpus // opts.num_gpus)) if on_gpu else 1)
    retries = max(cfg.executor.max_retries, 1)
    actor = ModelActor.options(**need, max_restarts=-1, max_task_retries=retries)
    return ActorPool(entry, [actor.remote(entry, timeout_s) for _ in range(n)], timeout_s)


def model_providers(cfg: RunConfig, gpus: int) -> Callable[[ModelEntry, float], Provider]:
    """`work.call_models`' provider factory on Ray: in-process models in actors, the others as
    on the local executor (their calls from the driver's event loop)."""
    from harvestbench.vlm.providers import make_provider
    from harvestbench.vlm.providers.table import provider_spec

    def make(entry: ModelEntry, timeout_s: float) -> Provider:
        if provider_spec(entry.provider).local_weights:
            return actor_pool(entry, cfg, gpus, timeout_s)
        return make_provider(entry, timeout_s=timeout_s)

    return make
