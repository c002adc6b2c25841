"""Where a planner's perceive stage runs on Ray: in actors, a pool per table entry with a perceive
stage, placed by the entry's declared resources (`PlannerSpec.perceive_gpus`), never by its name."""

from __future__ import annotations

from collections import Counter
from collections.abc import Sequence
from typing import TYPE_CHECKING, Any

import ray

from harvestbench.data.samples import Sample
from harvestbench.experiments.executors.ray_scenes import SceneFiles, ShippedScenes
from harvestbench.experiments.work import Perception, perceive_sample
from harvestbench.records import Record

if TYPE_CHECKING:
    from harvestbench.experiments.config import RunConfig
    from harvestbench.methods import PlannerSpec


class PerceptionWorker:
    """A perceive stage's worker, one per actor: a weight-loading model is built once per actor
    process (e.g. `perception.traditional.load_pipeline`)."""

    def perceive(self, sample: Sample, cfg: RunConfig, shipped: tuple[str, SceneFiles]) -> Perception | Record:
        scenes = ShippedScenes(sample.scene_dir, *shipped)
        out = perceive_sample(sample, cfg, scenes)
        return scenes.driver_paths(out) if isinstance(out, Record) else out


PerceptionActor = ray.remote(PerceptionWorker)


class Perceivers:
    """The perceive stages' actors: a pool for each table entry with a perceive stage, each actor
    asking for the entry's `perceive_gpus` when the cluster has GPUs (`perception_actors` of
    them, default one per such share of the GPUs), else one CPU (one actor, or
    `perception_actors`). A dead actor is restarted (on another node when its own died) and its
    call retried; a pool is killed when its last sample has finished (its resources go back)."""

    def __init__(self, samples: Sequence[Sample], cfg: RunConfig, gpus: int) -> None:
        self.left = Counter(spec for s in samples if (spec := _perceiving(s)) is not None)
        self.turn: Counter[PlannerSpec] = Counter()
        retries = max(cfg.executor.max_retries, 1)
        self.pools: dict[PlannerSpec, list[Any]] = {}
        for spec in self.left:
            on_gpu = bool(gpus and spec.perceive_gpus)
            need = {"num_gpus": spec.perceive_gpus} if on_gpu else {"num_cpus": 1}
            n = cfg.executor.perception_actors or (max(1, int(gpus // spec.perceive_gpus)) if on_gpu else 1)
            actor = PerceptionActor.options(**need, max_restarts=-1, max_task_retries=retries)
            self.pools[spec] = [actor.remote() for _ in range(n)]

    def perceive(self, s: Sample, cfg: RunConfig, shipped: Any) -> Any:
        """The sample's perceive stage submitted to its pool (an ObjectRef), or None without one."""
        spec = _perceiving(s)
        if spec is None:
            return None
        pool = self.pools[spec]
        actor = pool[self.turn[spec] % len(pool)]
        self.turn[spec] += 1
        return actor.perceive.remote(s, cfg, shipped)

    def release(self, s: Sample, kill: bool) -> None:
        spec = _perceiving(s)
        if spec is None:
            return
        self.left[spec] -= 1
        if self.left[spec] == 0 and kill:
            for actor in self.pools[spec]:
                ray.kill(actor)


def _perceiving(s: Sample) -> PlannerSpec | None:
    """The table entry of a planner sample whose entry has a perceive stage."""
    from harvestbench.methods import planner_spec

    if s.kind != "planner":
        return None
    spec = planner_spec(s.method)
    return spec if spec.perceive is not None else None
