"""One sample's pipeline, the same for every executor, which only decides where and when each
stage runs (docs/scaling.md):

- inputs: the scene (`SceneCache`); a planner's options (`plan_options`); a model's request
  (`model_request`);
- a planner's optional perceive stage (`perceive_sample`: the table entry's `perceive`), then its
  plan stage on what was perceived and the record (`planner_sample`, which perceives first itself
  when not given the perception);
- a model's call (`call_models`: every model sample at once, each model with its connection limit;
  the executor's `FinishCall` says where each reply is finished);
- finish: parse and score once (`scored_fields`: metrics, parse status, failure breakdown) into
  the `Record` (`planned_record`, `outcome_record`, `finish_call`); `error_record` for a fault.

Scoring happens here and only here (docs/spec.md section 5 on the plan that is kept in the record)."""

from __future__ import annotations

import asyncio
import hashlib
import time
from collections.abc import Awaitable, Callable, Sequence
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any, TypeVar

from harvestbench.data.samples import Sample
from harvestbench.records import Record, RobotParams
from harvestbench.scene import Scene, load_scene

if TYPE_CHECKING:
    from harvestbench.experiments.config import RunConfig
    from harvestbench.experiments.executors.base import RunContext
    from harvestbench.methods import Perceived, Planned, PlanOptions
    from harvestbench.metrics import SceneScore
    from harvestbench.plan import ParseResult
    from harvestbench.robot import RobotConfig
    from harvestbench.vlm.images import ImageLimits
    from harvestbench.vlm.providers.base import Provider
    from harvestbench.vlm.query import Outcome, Querier
    from harvestbench.vlm.registry import ModelEntry
    from harvestbench.vlm.types import ModelRequest

Emit = Callable[[Record], None]
T = TypeVar("T")
ProviderFactory = Callable[["ModelEntry", float], "Provider"]  # (entry, timeout_s) -> its provider


def now() -> str:
    return time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime())


def metrics_record(score: SceneScore) -> dict[str, Any]:
    """docs/spec.md section 6 keys, the extended metrics, the per-fruit errors that aggregation needs, and the
    values of the metric table's computed metrics."""
    from harvestbench.metric_table import computed

    return {
        **score.to_record(),
        "lateral_errors_m": list(score.lateral_errors_m),
        "depth_errors_m": list(score.depth_errors_m),
        **computed(score),
    }


def score_parsed(scene: Scene, parsed: ParseResult, robot: RobotConfig) -> dict[str, Any]:
    from harvestbench.metrics import score_plan

    return metrics_record(score_plan(scene, parsed, robot))


def scored_fields(scene: Scene, parsed: ParseResult, robot: RobotConfig) -> dict[str, Any]:
    """A scored plan's record fields, computed once here: its metrics, parse status and failure
    breakdown (`harvestbench.failures`), which the report reads without the scene."""
    from harvestbench.failures import breakdown

    metrics = score_parsed(scene, parsed, robot)
    b = breakdown(scene, parsed.plan, robot)
    return {
        "metrics": metrics,
        "parse_status": metrics["parse_status"],
        "breakdown": {"fruit": list(b.fruit), "waypoints": [c for _, c in b.waypoints]},
    }


def lifted_metrics(scene: Scene, parsed: ParseResult, robot: RobotConfig) -> dict[str, Any] | None:
    """The plan's metrics with every waypoint lifted onto the depth image (None without depth)."""
    from harvestbench.vlm.waypoint_lift import lift_plan

    depth = scene.depth_m()
    if depth is None:
        return None
    from harvestbench.plan import ParseResult as PR

    radius = sum(f.diameter_m for f in scene.fruits) / (2 * len(scene.fruits))
    lifted = PR(lift_plan(parsed.plan, depth, scene.camera, radius), parsed.status, parsed.dropped_waypoints,
                parsed.dropped_arms)  # fmt: skip
    return score_parsed(scene, lifted, robot)


# ---------------------------------------------------------------- inputs


class SceneCache:
    """The most recently used scene folders, each loaded once while kept (per run, or per worker
    process); samples come scene by scene, so a bounded cache hits and a run over many scenes
    does not keep them all."""

    def __init__(self, size: int = 64) -> None:
        from collections import OrderedDict

        self.size = size
        self._scenes: OrderedDict[str, Scene] = OrderedDict()

    def __call__(self, folder: str) -> Scene:
        scene = self._scenes.get(folder)
        if scene is None:
            scene = self._scenes[folder] = load_scene(folder)
            while len(self._scenes) > self.size:
                self._scenes.popitem(last=False)
        else:
            self._scenes.move_to_end(folder)
        return scene


def plan_options(sample: Sample, cfg: RunConfig) -> PlanOptions:
    """A planner sample's limits, and for a planner with a perceive stage the run's perception
    pipeline of its method (`RunConfig.pipeline`)."""
    from harvestbench.methods import PlanOptions, planner_spec

    perception = cfg.pipeline(sample.method) if planner_spec(sample.method).perceive is not None else None
    return PlanOptions(cfg.time_limit_s, cfg.threads, perception, cfg.wall_limit_s)


def model_request(
    sample: Sample, scene: Scene, entry: ModelEntry, limits: ImageLimits, cfg: RunConfig, identity: str | None = None
) -> ModelRequest:
    """A model sample's request: the prompt with the scene's priors and the encoded images
    (`identity`: the provider's, in the cache key)."""
    from harvestbench.vlm.route import build_request, prompt_spec

    spec = prompt_spec(scene, sample.arms, sample.variant, sample.zone, sample.depth, sample.rows, sample.partition,
                       cfg.robot.padding_m)  # fmt: skip
    return build_request(scene, entry, spec, limits, cfg.timeout_s, sample.repeat, sample.response_format, identity)


# ---------------------------------------------------------------- a planner sample


@dataclass(frozen=True)
class Perception:
    """A perceive stage's result on its way to the plan stage (it may cross processes)."""

    perceived: Perceived
    seconds: float  # counted in the sample's latency
    started: str


def perceive_sample(sample: Sample, cfg: RunConfig, scenes: SceneCache) -> Perception | Record:
    """The perceive stage of a planner sample whose table entry has one; a fault of the sample
    is its error record."""
    from harvestbench.methods import planner_spec

    started, t0 = now(), time.perf_counter()
    perceive = planner_spec(sample.method).perceive
    assert perceive is not None, sample.method
    try:
        perceived = perceive(scenes(sample.scene_dir), plan_options(sample, cfg))
    except Exception as exc:  # an unreadable scene, a model fault: this sample only
        return error_record(sample, exc, started)
    return Perception(perceived, time.perf_counter() - t0, started)


def planner_sample(
    sample: Sample, cfg: RunConfig, scenes: SceneCache | None = None, perception: Perception | Record | None = None
) -> Record:
    """One planner sample to its record: its perceive stage (unless `perception` is given: run
    elsewhere), its plan stage and the finish; a fault of the sample is its error record."""
    from harvestbench.methods import Seen, planner_spec

    scenes = scenes or SceneCache()
    try:
        spec = planner_spec(sample.method)
    except KeyError as exc:  # a planner registered in another process only: this sample's error
        return error_record(sample, exc)
    if spec.perceive is not None and perception is None:
        perception = perceive_sample(sample, cfg, scenes)
    if isinstance(perception, Record):  # the perceive stage's error record
        return perception
    started = perception.started if perception is not None else now()
    try:
        scene = scenes(sample.scene_dir)
        t0 = time.perf_counter() - (perception.seconds if perception is not None else 0.0)
        seen = scene if perception is None else Seen(scene, perception.perceived)
        planned = spec.plan(
            seen, cfg.robot.config(sample.arms, sample.rows, sample.partition), plan_options(sample, cfg)
        )
        return planned_record(sample, scene, cfg.robot, planned, started, t0)
    except Exception as exc:  # a broken scene file, a planner fault: this sample only
        return error_record(sample, exc, started)


def planned_record(
    sample: Sample, scene: Scene, robot: RobotParams, planned: Planned, started: str, t0: float
) -> Record:
    """The finish stage of a planner sample: its plan scored (the planner's own plan, not
    re-parsed); `t0` the `perf_counter` its latency counts from."""
    from harvestbench.plan import ParseResult

    if planned.result.report.status == "unknown":  # no plan in the time: the run's fault, retried
        raise TimeoutError(f"{sample.method}: {planned.result.report.note}")
    rc = robot.config(sample.arms, sample.rows, sample.partition)
    plan = planned.result.plan
    return Record(
        key=sample.key,
        sample=sample,
        scene_dir=sample.scene_dir,
        status="done",
        robot=robot,
        plan=plan.to_json(),
        solver=planned.result.report.to_json(),
        **scored_fields(scene, ParseResult(plan, "ok"), rc),  # the planner's own plan, not re-parsed
        latency_s=time.perf_counter() - t0,
        cost_usd=0.0,
        started_at=started,
        finished_at=now(),
        **planned.extra,
    )


# ---------------------------------------------------------------- a model sample


@dataclass(frozen=True)
class Called:
    """A model sample after its call: what `finish_call` turns into its record."""

    sample: Sample
    entry: ModelEntry
    request: ModelRequest
    outcome: Outcome
    started: str


FinishCall = Callable[[Called, Scene], Awaitable[None]]  # where a reply is finished: the executor's choice


async def call_models(samples: Sequence[Sample], ctx: RunContext, emit: Emit, scenes: SceneCache,
                      finish: FinishCall, providers: ProviderFactory | None = None) -> None:  # fmt: skip
    """Every model sample's call on this event loop, each model with its own connection limit;
    a sample's task (and its request, with its encoded images) is started only when its slot
    opens (`dispatch`), and `finish` is awaited once the slot is free; a provider with a
    `batch_size` (an in-process model) gets its samples in batches (`call_batches`). No exception
    of one sample reaches another: a fault before or during the call is the sample's error
    record, handed to `emit`. `providers` builds each model's provider (default `make_provider`;
    the Ray executor's puts in-process models in actors)."""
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

        entry = ctx.entries[name]
        try:
            provider = providers(entry, cfg.timeout_s) if providers else make_provider(entry, timeout_s=cfg.timeout_s)
        except Exception as exc:  # an SDK that cannot start, weights that do not load: every sample errs
            for s in group:
                emit(error_record(s, exc, kind="config"))
            return
        slots = asyncio.Semaphore(cfg.concurrency or entry.concurrency)

        async def one(s: Sample) -> None:  # started with its slot taken
            started = now()
            try:
                scene = scenes(s.scene_dir)
                request = model_request(s, scene, entry, provider.limits, cfg, provider.identity)
                outcome = await querier.ask(provider, request)
            except Exception as exc:  # an unreadable scene file, a harness fault: this sample only
                emit(error_record(s, exc, started))
                return
            finally:
                slots.release()
            await finish(Called(s, entry, request, outcome, started), scene)

        try:
            if provider.batch_size is not None:
                await call_batches(group, Stages(cfg, entry, provider, querier, emit, scenes, finish))
            else:
                await dispatch(group, slots, one)
        finally:
            await provider.aclose()

    try:
        await asyncio.gather(*(one_model(n, g) for n, g in by_model.items()))
    finally:
        if cache is not None:
            cache.close()


@dataclass(frozen=True)
class Stages:
    """What a model's samples go through: its provider and querier, and where records go."""

    cfg: RunConfig
    entry: ModelEntry
    provider: Provider
    querier: Querier
    emit: Emit
    scenes: SceneCache
    finish: FinishCall


async def call_batches(group: Sequence[Sample], st: Stages) -> None:
    """A batched provider's samples, `batch_size` at a time in their order (scene by scene), at
    most `batch_slots` batches at once (one per model copy): each batch's requests built, asked
    together (`Querier.ask_batch`: cache hits are not generated), each reply then finished."""
    size = st.provider.batch_size or 1
    chunks = [tuple(group[i : i + size]) for i in range(0, len(group), size)]
    slots = asyncio.Semaphore(st.provider.batch_slots)

    async def one(chunk: tuple[Sample, ...]) -> None:  # started with its slot taken
        started = now()
        ready: list[tuple[Sample, Scene, ModelRequest]] = []
        try:
            for s in chunk:
                try:
                    scene = st.scenes(s.scene_dir)
                    ready.append((s, scene, model_request(s, scene, st.entry, st.provider.limits, st.cfg,
                                                          st.provider.identity)))  # fmt: skip
                except Exception as exc:  # an unreadable scene file: this sample only
                    st.emit(error_record(s, exc, started))
            outcomes = await st.querier.ask_batch(st.provider, [r for _, _, r in ready])
        except Exception as exc:  # a harness fault: this batch's samples only
            for s, _, _ in ready:
                st.emit(error_record(s, exc, started))
            return
        finally:
            slots.release()
        for (s, scene, request), outcome in zip(ready, outcomes, strict=True):
            await st.finish(Called(s, st.entry, request, outcome, started), scene)

    await dispatch(chunks, slots, one)


async def dispatch(items: Sequence[T], slots: asyncio.Semaphore, one: Callable[[T], Awaitable[None]]) -> None:
    """Each item's task (a sample's, a batch's) started, in order (scene by scene), only once a
    slot is free, so only the calls in flight and the replies being finished are alive; the
    first exception of a task stops the dispatch and is raised once the started tasks are over."""
    running: set[asyncio.Task[None]] = set()
    failed: list[BaseException] = []

    def over(task: asyncio.Task[None]) -> None:
        running.discard(task)
        if not task.cancelled() and task.exception() is not None:
            failed.append(task.exception())  # type: ignore[arg-type]

    try:
        for s in items:
            await slots.acquire()
            if failed:
                slots.release()
                break
            task = asyncio.ensure_future(one(s))
            running.add(task)
            task.add_done_callback(over)
        if running:
            await asyncio.gather(*running, return_exceptions=True)
    finally:
        for task in running:
            task.cancel()
    if failed:
        raise failed[0]


def finish_call(called: Called, scene: Scene, robot: RobotParams, lift_depth: bool) -> Record:
    """The finish stage of a model sample (`outcome_record`); a fault is its error record."""
    c = called
    try:
        return outcome_record(c.sample, scene, c.entry, c.outcome, c.request, robot, lift_depth, c.started)
    except Exception as exc:
        return error_record(c.sample, exc, c.started)


def outcome_record(
    sample: Sample,
    scene: Scene,
    entry: ModelEntry,
    outcome: Outcome,
    request: ModelRequest,
    robot: RobotParams,
    lift_depth: bool = False,
    started: str | None = None,
) -> Record:
    """The record of one model call (docs/spec.md section 8). A call that got a reply is `done`, whatever the
    reply says (one that does not parse is a model failure, counted in the parse-failure rate);
    one that got no usable reply is `error`, with no metrics, its kind and a one-line reason.
    With `lift_depth`, `metrics_depth_lifted` scores the same plan with depth-lifted waypoints."""
    from harvestbench.plan import parse_reply
    from harvestbench.vlm.prompt import ARRAY_TEMPLATE_VERSION, TEMPLATE_VERSION

    u = outcome.usage
    cost = None if not u.known else entry.price_per_mtok.cost(u.input_tokens or 0, u.output_tokens or 0)
    common: dict[str, Any] = {
        "key": sample.key,
        "sample": sample,
        "scene_dir": sample.scene_dir,
        "robot": robot,
        "usage": u.to_json(),
        "latency_s": outcome.latency_s,
        "cost_usd": cost,
        "cached": outcome.cached,
        "attempts": outcome.attempts,
        "template_version": TEMPLATE_VERSION if sample.rows == 1 else ARRAY_TEMPLATE_VERSION,
        "prompt_sha256": hashlib.sha256(request.text.encode()).hexdigest(),
        "image_sha256": [im.sha256 for im in request.images],
        "started_at": started,
        "finished_at": now(),
    }
    if outcome.reply is None:
        kind, reason = outcome.error_kind or "internal", _one_line(outcome.error or "no reply")
        return Record(**common, status="error", error_kind=kind, error=reason)
    rc = robot.config(sample.arms, sample.rows, sample.partition)
    parsed = parse_reply(outcome.reply.text, sample.arms)
    return Record(
        **common,
        status="done",
        reply=outcome.reply.text,
        plan=parsed.plan.to_json(),
        **scored_fields(scene, parsed, rc),
        metrics_depth_lifted=lifted_metrics(scene, parsed, rc) if lift_depth else None,
        finish_reason=outcome.reply.finish_reason,
        request_id=outcome.reply.request_id,
    )


def error_record(sample: Sample, exc: BaseException, started: str | None = None, kind: str | None = None) -> Record:
    """A sample that produced no output (an unreadable scene file, a fault of the harness): status
    `error`, no metrics, the kind and a one-line reason; resuming the run retries it."""
    from harvestbench.scene import SceneError

    if kind is None:
        timeout, unreadable = isinstance(exc, TimeoutError), isinstance(exc, SceneError | OSError)
        kind = "timeout" if timeout else "input" if unreadable else "internal"
    return Record(
        key=sample.key,
        sample=sample,
        scene_dir=sample.scene_dir,
        status="error",
        error_kind=kind,
        error=_one_line(f"{type(exc).__name__}: {exc}" if str(exc) else type(exc).__name__),
        started_at=started or now(),
        finished_at=now(),
    )


def _one_line(text: str) -> str:
    return " ".join(text.split())[:500]
