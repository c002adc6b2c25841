"""The Ray executor: the same samples and records as the local executor, on a Ray cluster.

Where the work runs (docs/scaling.md):
- planner samples (optimal, baselines): one Ray task each, `num_cpus=cpus_per_task` (the
  resource request only), CP-SAT with the config's `threads` workers (part of the deterministic
  budget: never taken from `cpus_per_task`, so a plan does not depend on the cluster); the task
  plans and scores and returns the `Record`;
- the Traditional pipeline: perception in a pool of actors (`PerceptionWorker`, detector and
  segmenter built once per actor, `num_gpus=1` when the cluster has GPUs), then planning and
  scoring as a task like any planner sample;
- model samples: the call is made from the driver's event loop, so the response cache and one
  connection limit per provider hold cluster-wide by construction; the reply is scored (and
  depth-lifted) by a task.

Scene data reaches the workers through the object store: each scene folder is read once by the
Ray driver, `ray.put` as its files' bytes, and written into a temporary folder on the worker that
uses it, so no shared file system is assumed.

Two processes: the Ray driver is a child process (multiprocessing, "spawn"; `_driver_main`),
apart from the run's process, which holds the folder lock and alone calls `emit` (the only
writer of records). The child connects to Ray (or starts a local instance), makes the model
calls from its event loop, submits the tasks and sends each finished `Record` with its node
over a pipe (then `done`); the parent emits them as they arrive. A task that still fails after
`max_retries` (its worker or node died) becomes an `error` record of kind `worker`, retried when
the run is resumed. When the driver's own raylet (its node, or the head it runs on) is lost, one
of two things comes first: the child's watch (`ray_watch`) sees the raylet refusing and the
child records every unfinished sample as `worker` and stops; or Ray ends the child's process
(it does, within seconds, when its raylet goes), and the parent, seeing the child end without
`done`, records every sample it has no record of as `worker`. Either way every sample has one
record, the run ends with its summary and exit status 3, and a rerun finishes it.
"""

from __future__ import annotations

import asyncio
import contextlib
import dataclasses
import hashlib
import multiprocessing
import os
import pickle
import shutil
import sys
import tempfile
import time
from collections import Counter, OrderedDict
from collections.abc import Callable, Sequence
from multiprocessing.connection import Connection
from multiprocessing.process import BaseProcess
from pathlib import Path
from typing import TYPE_CHECKING, Any

import ray
import ray.exceptions

from harvestbench.data.samples import Sample
from harvestbench.experiments.executors.base import Emit, Executor, RunContext
from harvestbench.experiments.executors.local import SceneCache, model_samples, planner_sample
from harvestbench.experiments.executors.ray_watch import FRESH_S, WATCH_EVERY_S, ClusterLost, Watch
from harvestbench.experiments.work import error_record, now, outcome_record, planner_record
from harvestbench.records import Record, RobotParams
from harvestbench.scene import Scene

if TYPE_CHECKING:
    from harvestbench.experiments.config import RunConfig
    from harvestbench.perception.config import PerceptionConfig
    from harvestbench.vlm.query import Outcome
    from harvestbench.vlm.registry import ModelEntry
    from harvestbench.vlm.types import ModelRequest

TRADITIONAL = "traditional"
SceneFiles = dict[str, bytes]  # path inside the scene folder -> contents
PROGRESS_EVERY_S = 10.0
STOP_S = 30.0  # how long the parent waits for the driver process to leave Ray and end
Finished = Callable[[Record, str], None]  # a sample's record and the node that made it


# ---------------------------------------------------------------- scenes through the object store


def pack_scene(folder: str | Path) -> tuple[str, SceneFiles]:
    """Every file of a scene folder as bytes, and a digest of them (the worker's cache key)."""
    root = Path(folder)
    files: SceneFiles = {}
    for path in sorted(root.rglob("*")):
        if path.is_file():
            files[path.relative_to(root).as_posix()] = path.read_bytes()
    digest = hashlib.sha256()
    for name, data in files.items():
        digest.update(name.encode() + b"\0" + hashlib.sha256(data).digest())
    return digest.hexdigest()[:24], files


class WorkerScenes:
    """Scenes this worker process has written from the object store, the latest `keep` kept."""

    def __init__(self, keep: int = 32) -> None:
        self.root = Path(tempfile.mkdtemp(prefix=f"harvestbench-ray-{os.getpid()}-"))
        self.keep = keep
        self._folders: OrderedDict[str, Path] = OrderedDict()

    def folder(self, digest: str, files: SceneFiles, name: str) -> Path:
        """The local folder holding these files (written on first use); `name` is the driver's
        folder name, so a message naming a file names one the user recognises."""
        if digest in self._folders:
            self._folders.move_to_end(digest)
            return self._folders[digest]
        folder = self.root / digest / name
        tmp = self.root / f"{digest}.tmp"
        shutil.rmtree(tmp, ignore_errors=True)
        for rel, data in files.items():
            path = tmp / name / rel
            path.parent.mkdir(parents=True, exist_ok=True)
            path.write_bytes(data)
        (tmp / name).mkdir(parents=True, exist_ok=True)
        os.replace(tmp, self.root / digest)
        self._folders[digest] = folder
        while len(self._folders) > self.keep:
            _, old = self._folders.popitem(last=False)
            shutil.rmtree(old.parent, ignore_errors=True)
        return folder


_WORKER: WorkerScenes | None = None


def worker_scenes() -> WorkerScenes:
    global _WORKER
    if _WORKER is None:
        _WORKER = WorkerScenes()
    return _WORKER


class ShippedScenes(SceneCache):
    """The `SceneCache` of a task: the driver's folder name maps to the shipped copy."""

    def __init__(self, driver_folder: str, digest: str, files: SceneFiles) -> None:
        super().__init__()
        self.driver_folder = driver_folder
        self.local = worker_scenes().folder(digest, files, Path(driver_folder).name or "scene")

    def __call__(self, folder: str) -> Scene:
        return super().__call__(str(self.local) if folder == self.driver_folder else folder)

    def driver_paths(self, rec: Record) -> Record:
        """The record with the worker's folder replaced by the driver's in its error message."""
        if rec.error and str(self.local) in rec.error:
            return rec.model_copy(update={"error": rec.error.replace(str(self.local), self.driver_folder)})
        return rec


def _node() -> str:
    return ray.get_runtime_context().get_node_id()


# ---------------------------------------------------------------- tasks and actors


@ray.remote
def plan_task(sample: Sample, cfg: RunConfig, shipped: tuple[str, SceneFiles]) -> tuple[Record, str]:
    """One planner sample on a worker (CP-SAT with the config's `threads` workers)."""
    scenes = ShippedScenes(sample.scene_dir, *shipped)
    return scenes.driver_paths(planner_sample(sample, RunContext(cfg), scenes)), _node()


@ray.remote
def scene_on_worker(driver_folder: str, shipped: tuple[str, SceneFiles]) -> tuple[str, str, str]:
    """Where a worker reads a shipped scene: (its local folder, the scene id, the node)."""
    scenes = ShippedScenes(driver_folder, *shipped)
    return str(scenes.local), scenes(driver_folder).id, _node()


@dataclasses.dataclass
class Perceived:
    """What the Traditional pipeline's perception hands its planning task."""

    centers: list[tuple[float, float, float]] | None = None
    record: dict[str, Any] | None = None  # the record's `perception` field (`perception_record`)
    seconds: float = 0.0
    error: Record | None = None  # the sample's error record when perception failed


class PerceptionWorker:
    """The Traditional pipeline's perception stage (detect -> segment -> lift), one per actor:
    `load_pipeline` builds each pipeline's models with weights once per actor process."""

    def perceive(self, sample: Sample, shipped: tuple[str, SceneFiles], pipeline: PerceptionConfig) -> Perceived:
        from harvestbench.perception.pipeline import perceive
        from harvestbench.perception.traditional import load_pipeline, perception_record

        started, t0 = now(), time.perf_counter()
        scenes = ShippedScenes(sample.scene_dir, *shipped)
        try:
            scene = scenes(sample.scene_dir)
            result = perceive(scene, *load_pipeline(pipeline, scene))
            record = perception_record(pipeline, result, scene)
        except Exception as exc:  # an unreadable scene, a model fault: this sample only
            return Perceived(error=scenes.driver_paths(error_record(sample, exc, started)))
        centers = [(float(c[0]), float(c[1]), float(c[2])) for c in result.centers]
        return Perceived(centers, record, time.perf_counter() - t0)


def _is_traditional(s: Sample) -> bool:
    return s.kind == "planner" and s.method.partition(":")[0] == TRADITIONAL


@ray.remote
def traditional_task(
    sample: Sample, cfg: RunConfig, shipped: tuple[str, SceneFiles], perceived: Perceived
) -> tuple[Record, str]:
    """The Traditional pipeline's planning and scoring on the perceived fruit."""
    if perceived.error is not None:
        return perceived.error, _node()
    scenes = ShippedScenes(sample.scene_dir, *shipped)
    started = now()
    try:
        rec = traditional_record(sample, scenes(sample.scene_dir), cfg, perceived)
    except Exception as exc:
        rec = error_record(sample, exc, started)
    return scenes.driver_paths(rec), _node()


def traditional_record(sample: Sample, scene: Scene, cfg: RunConfig, perceived: Perceived) -> Record:
    """`work.planner_record` of a Traditional sample whose perception ran in an actor."""
    from harvestbench.methods import Planned, PlanOptions
    from harvestbench.planners import Instance, run_planner

    t0 = time.perf_counter()
    rc = cfg.robot.config(sample.arms)
    inst = Instance.from_scene(scene, rc, perceived.centers)
    result = run_planner("optimal", inst, cfg.time_limit_s, cfg.threads, wall_limit_s=cfg.wall_limit_s)
    opts = PlanOptions(cfg.time_limit_s, cfg.threads, wall_limit_s=cfg.wall_limit_s)
    rec = planner_record(sample, scene, cfg.robot, opts, Planned(result, {"perception": perceived.record}))
    return rec.model_copy(update={"latency_s": perceived.seconds + time.perf_counter() - t0})


@ray.remote
def score_task(
    sample: Sample,
    shipped: tuple[str, SceneFiles],
    entry: ModelEntry,
    outcome: Outcome,
    request: ModelRequest,
    robot: RobotParams,
    lift_depth: bool,
    started: str,
) -> tuple[Record, str]:
    """A model reply parsed, scored and (with `lift_depth`) depth-lifted on a worker; `request`
    comes without its image bytes (their hashes are set by the driver)."""
    scenes = ShippedScenes(sample.scene_dir, *shipped)
    try:
        rec = outcome_record(sample, scenes(sample.scene_dir), entry, outcome, request, robot, lift_depth, started)
    except Exception as exc:
        rec = error_record(sample, exc, started)
    return scenes.driver_paths(rec), _node()


# ---------------------------------------------------------------- the driver side


class _Scenes:
    """The driver's shipped scenes: `ray.put` once, dropped when the last sample using it ends."""

    def __init__(self, samples: Sequence[Sample]) -> None:
        self.uses = Counter(s.scene_dir for s in samples)
        self.refs: dict[str, Any] = {}

    def get(self, folder: str) -> Any:
        if folder not in self.refs:
            self.refs[folder] = ray.put(pack_scene(folder))
        return self.refs[folder]

    def release(self, folder: str) -> None:
        self.uses[folder] -= 1
        if self.uses[folder] <= 0:
            self.refs.pop(folder, None)


class RayExecutor(Executor):
    """Runs samples on a Ray cluster (see the module docstring). The methods called by the run
    (`describe`, `run`, `status`) are the parent's: they start the driver process and read its
    messages; `drive` and what it calls run in the driver process."""

    name = "ray"

    def __init__(self, address: str | None = None, cpus_per_task: int | None = None) -> None:
        self.address = address
        self.cpus_per_task = cpus_per_task
        self.by_node: dict[str, Counter[str]] = {}  # node id -> done / failed counts
        self.running = 0
        self._last_progress = 0.0
        self.watch = Watch({})  # the driver's raylet, checked while samples run (in the driver process)
        self._driver: tuple[BaseProcess, Connection] | None = None  # the driver process, from the parent
        self._description = ""

    # -- the driver process, from the parent

    def _start(self) -> None:
        """The driver process, started and connected to Ray (its `ready` message read)."""
        if self._driver is not None:
            return
        address = self.address
        if address is None and ray.is_initialized():  # the caller's cluster (a benchmark's), as before
            address = ray.get_runtime_context().gcs_address
        spawn = multiprocessing.get_context("spawn")
        mine, theirs = spawn.Pipe()
        proc = spawn.Process(
            target=_driver_main, args=(theirs, address, self.cpus_per_task), name="harvestbench-ray", daemon=True
        )
        proc.start()
        theirs.close()
        self._driver = (proc, mine)
        msg = self._receive()
        if msg is None or msg[0] != "ready":
            self._stop()
            if msg is not None and msg[0] == "raise":
                raise msg[1]
            raise ClusterLost(f"ray: the driver process ended before it connected ({self._ended(proc)})")
        self._description = msg[1]

    def _receive(self) -> tuple[Any, ...] | None:
        """The driver's next message, or None once it has ended (what it sent before is read first)."""
        assert self._driver is not None
        proc, conn = self._driver
        while not conn.poll(0.2):
            if not proc.is_alive() and not conn.poll(0):
                return None
        try:
            msg: tuple[Any, ...] = conn.recv()
            return msg
        except Exception:  # EOF, or a message torn by the end of the process
            return None

    def _stop(self) -> None:
        """The driver process ended (it leaves Ray by itself once its pipe closes)."""
        if self._driver is None:
            return
        proc, conn = self._driver
        conn.close()
        proc.join(STOP_S)
        if proc.is_alive():
            proc.kill()
            proc.join()
        self._driver = None

    @staticmethod
    def _ended(proc: BaseProcess) -> str:
        proc.join(STOP_S)
        code = proc.exitcode
        if code is None:
            return "still running"
        return f"killed by signal {-code}" if code < 0 else f"exit status {code}"

    def describe(self) -> str:
        self._start()
        return self._description

    def run(self, samples: Sequence[Sample], ctx: RunContext, emit: Emit) -> None:
        """The samples sent to the driver process and its records emitted as they arrive; if it
        ends without saying it is done, every sample not yet recorded gets a `worker` record."""
        if not samples:
            self._stop()  # one `describe` started: it leaves Ray
            return
        self._start()
        assert self._driver is not None
        proc, conn = self._driver
        left = {s.key: s for s in samples}
        ended: ClusterLost | None = None
        try:
            with contextlib.suppress(OSError):  # it has ended: `_receive` says so
                conn.send(("run", list(samples), ctx))
            while True:
                msg = self._receive()
                if msg is None:
                    how = self._ended(proc)
                    ended = ClusterLost(
                        f"ray: the driver process ended ({how}) before the sample finished; rerun to retry"
                    )
                    break
                if msg[0] == "done":
                    break
                if msg[0] == "raise":
                    raise msg[1]
                _, rec, node, self.running = msg
                if left.pop(rec.key, None) is not None:
                    self._count(node, rec)
                    emit(rec)
        finally:
            self._stop()
        if left and ended is None:  # not expected: the driver said it was done with samples unrecorded
            ended = ClusterLost("ray: the driver process ended without the sample's record; rerun to retry")
        if ended is not None:  # every sample not finished: a `worker` record, retried on a rerun
            self.running = 0
            for s in left.values():
                rec = error_record(s, ended, kind="worker")
                self._count("lost", rec)
                emit(rec)
        if self.by_node:
            print(self.progress_line(), file=sys.stderr)

    # -- progress (the parent)

    def _count(self, node: str, rec: Record) -> None:
        counts = self.by_node.setdefault(node, Counter())
        counts["failed" if rec.status == "error" else "done"] += 1
        # the progress bar shows `status()`; a log file (no terminal) gets a line now and then
        if not sys.stderr.isatty() and time.monotonic() - self._last_progress >= PROGRESS_EVERY_S:
            self._last_progress = time.monotonic()
            print(self.progress_line(), file=sys.stderr)

    def status(self) -> str:
        """Running tasks and per node (the first 8 hex digits of its id) done/failed samples."""
        nodes = ", ".join(f"{n[:8]} {c['done']}/{c['failed']}" for n, c in sorted(self.by_node.items()))
        return f"| {self.running} running; per node done/failed: {nodes or '-'}"

    def progress_line(self) -> str:
        """Samples done, failed and running, and per node."""
        done = sum(c["done"] for c in self.by_node.values())
        failed = sum(c["failed"] for c in self.by_node.values())
        return f"ray: {done} done, {failed} failed, " + self.status()[2:]

    # -- the driver process

    def connect(self) -> None:
        if not ray.is_initialized():
            kwargs: dict[str, Any] = {"log_to_driver": False, "configure_logging": False}
            if self.address is None:  # a fresh local instance on loopback, not a running cluster
                kwargs |= {"include_dashboard": False, "_node_ip_address": "127.0.0.1"}
            ray.init(address=self.address or "local", **kwargs)
        if not self.watch.vital:  # Ray Client (ray://): the driver's process is the server's, not watched
            self.watch = Watch.of_driver(watched=not (self.address or "").startswith("ray://"))

    def resources(self) -> tuple[int, float, int]:
        """(alive nodes, CPUs, GPUs) of the cluster."""
        self.connect()
        total: dict[str, float] = ray.cluster_resources()
        nodes = len([n for n in ray.nodes() if n.get("Alive")])  # type: ignore[no-untyped-call]
        return nodes, float(total.get("CPU", 0.0)), int(total.get("GPU", 0.0))

    def where(self) -> str:
        """The console's line on the cluster (`describe`)."""
        nodes, cpus, gpus = self.resources()
        where = self.address or ray.get_runtime_context().gcs_address
        return f"ray {where}: {nodes} nodes, {cpus:g} CPUs, {gpus} GPUs"

    def drive(self, samples: Sequence[Sample], ctx: RunContext, send: Finished) -> None:
        """Every sample on the cluster, each record handed to `send` with its node, once."""
        self.connect()
        emitted: set[str] = set()

        def once(rec: Record, node: str) -> None:
            emitted.add(rec.key)
            send(rec, node)

        try:
            asyncio.run(self._watched(samples, ctx, once))
        except ClusterLost as exc:  # every sample not finished: a `worker` record, retried on a rerun
            self.running = 0
            for s in samples:
                if s.key not in emitted:
                    once(error_record(s, exc, kind="worker"), "lost")

    async def _watched(self, samples: Sequence[Sample], ctx: RunContext, emit: Finished) -> None:
        """`_run`, stopped (`ClusterLost`) as soon as the driver's raylet is gone."""

        async def watch() -> None:
            while True:
                self.watch.check()
                await asyncio.sleep(WATCH_EVERY_S)

        work, watcher = asyncio.create_task(self._run(samples, ctx, emit)), asyncio.create_task(watch())
        await asyncio.wait({work, watcher}, return_when=asyncio.FIRST_COMPLETED)
        for task in (work, watcher):
            task.cancel()
        if self.watch.lost is not None:
            raise self.watch.lost
        await work  # its result, or the exception it raised

    async def _run(self, samples: Sequence[Sample], ctx: RunContext, emit: Finished) -> None:
        cfg = ctx.cfg
        cpus = self.cpus_per_task or cfg.threads  # the Ray request; the workers stay cfg.threads
        opts = {"num_cpus": cpus, "max_retries": cfg.executor.max_retries, "retry_exceptions": False}
        _, total_cpus, gpus = self.resources()
        largest = max((n["Resources"].get("CPU", 0.0) for n in ray.nodes() if n.get("Alive")), default=0.0)  # type: ignore[no-untyped-call]
        if any(s.kind == "planner" for s in samples) and cpus > largest:
            raise ValueError(
                f"executor: planning tasks need {cpus} CPUs (cpus_per_task, default the config's threads) but the "
                f"largest node of the Ray cluster has {largest:g}; lower cpus_per_task or threads"
            )
        window = asyncio.Semaphore(max(2, 2 * int(total_cpus // cpus)))  # planner tasks in flight
        scenes = _Scenes(samples)
        actors = self._perception_actors(samples, cfg, gpus)
        traditional_left = sum(_is_traditional(s) for s in samples)
        turn = 0

        def finish(s: Sample, rec: Record, node: str) -> None:
            scenes.release(s.scene_dir)
            emit(rec, node)

        async def remote(s: Sample, submit: Any, started: str) -> None:
            """Await one task; a task that failed after its retries is the sample's error record."""
            if self.watch.gone(FRESH_S):  # submitting to a dead raylet ends the process; `drive` records it
                return
            self.running += 1
            try:
                rec, node = await submit()
            except ray.exceptions.RayError as exc:  # its worker, node or actor died, retries spent
                rec, node = error_record(s, exc, started, kind="worker"), "lost"
            except Exception as exc:  # a scene folder the driver cannot read, a harness fault
                rec, node = error_record(s, exc, started), "driver"
            finally:
                self.running -= 1
            if rec.status == "error" and self.watch.gone():  # a fault of the lost cluster: `drive` records it
                return
            if self.watch.lost is None:  # a task lost with the cluster is recorded by `drive`
                finish(s, rec, node)

        async def planner(s: Sample) -> None:
            nonlocal turn, traditional_left
            try:
                if _is_traditional(s):
                    actor = actors[turn % len(actors)]
                    turn += 1

                    def submit() -> Any:
                        shipped = scenes.get(s.scene_dir)
                        perceived = actor.perceive.remote(s, shipped, cfg.pipeline(s.method))
                        return traditional_task.options(**opts).remote(s, cfg, shipped, perceived)

                else:

                    def submit() -> Any:
                        return plan_task.options(**opts).remote(s, cfg, scenes.get(s.scene_dir))

                await remote(s, _awaiting(submit), now())
            finally:
                window.release()
                if _is_traditional(s):
                    traditional_left -= 1
                    if traditional_left == 0 and self.watch.lost is None:  # the actors' resources go back
                        for actor in actors:
                            ray.kill(actor)

        async def planners() -> None:
            pending: set[asyncio.Task[None]] = set()
            for s in samples:
                if s.kind == "planner":
                    await window.acquire()
                    task = asyncio.create_task(planner(s))
                    pending.add(task)
                    task.add_done_callback(pending.discard)
            while pending:
                await asyncio.gather(*list(pending))

        models = [s for s in samples if s.kind == "model"]
        await asyncio.gather(planners(), self._models(models, ctx, scenes, remote, finish))

    def _perception_actors(self, samples: Sequence[Sample], cfg: RunConfig, gpus: int) -> list[Any]:
        """The Traditional pipeline's perception actors: one per GPU (`num_gpus=1`), or
        `perception_actors` of them; one on CPU when the cluster has no GPU. A dead actor is
        restarted (on another node when its own died) and its call retried."""
        if not any(_is_traditional(s) for s in samples):
            return []
        n = cfg.executor.perception_actors or max(1, gpus)
        need = {"num_gpus": 1} if gpus else {"num_cpus": 1}
        retries = max(cfg.executor.max_retries, 1)
        return [PerceptionActor.options(**need, max_restarts=-1, max_task_retries=retries).remote() for _ in range(n)]

    async def _models(self, samples: list[Sample], ctx: RunContext, scenes: _Scenes, remote: Any, finish: Any) -> None:
        """Every model sample through `local.model_samples` (the call from this event loop: the
        cache first, one connection limit per model), its reply scored as a task."""
        if not samples:
            return
        cfg = ctx.cfg
        by_key = {s.key: s for s in samples}
        score_opts = {"num_cpus": 1, "max_retries": cfg.executor.max_retries, "retry_exceptions": False}

        async def after_call(
            s: Sample, scene: Scene, entry: ModelEntry, outcome: Outcome, request: ModelRequest, started: str
        ) -> None:
            hashes = [im.sha256 for im in request.images]
            light = dataclasses.replace(request, images=())  # the images stay here; their hashes go in the record

            async def submit() -> Any:
                ref = score_task.options(**score_opts).remote(
                    s, scenes.get(s.scene_dir), entry, outcome, light, cfg.robot, cfg.lift_depth, started
                )
                rec, node = await ref
                return rec.model_copy(update={"image_sha256": hashes}), node

            await remote(s, submit, started)

        def emit(rec: Record) -> None:  # an error before or during the call: made on the driver
            finish(by_key[rec.key], rec, "driver")

        await model_samples(samples, ctx, emit, SceneCache(), after_call)


def _driver_main(conn: Connection, address: str | None, cpus_per_task: int | None) -> None:
    """The driver process: connect (`ready`), run the samples the parent sends (a `record`
    message per sample, then `done`), or say what it raised (`raise`); it leaves Ray at the end."""
    driver = RayExecutor(address, cpus_per_task)
    try:
        driver.connect()
        conn.send(("ready", driver.where()))
        msg = conn.recv()
        if msg[0] == "run":
            _, samples, ctx = msg
            driver.drive(samples, ctx, lambda rec, node: conn.send(("record", rec, node, driver.running)))
        conn.send(("done",))
    except (EOFError, BrokenPipeError):  # the parent has ended: nobody to record anything
        pass
    except Exception as exc:  # a config error (tasks larger than every node), a harness fault
        try:
            pickle.dumps(exc)
            conn.send(("raise", exc))
        except Exception:
            conn.send(("raise", RuntimeError(f"{type(exc).__name__}: {exc}")))
    finally:
        if ray.is_initialized():
            ray.shutdown()


def _awaiting(submit: Any) -> Any:
    """An async `submit` for `remote` from one that returns an ObjectRef."""

    async def run() -> Any:
        return await submit()

    return run


PerceptionActor = ray.remote(PerceptionWorker)
