"""The Ray executor: the same samples and records as the local executor, on a Ray cluster.

Every stage is `experiments/work.py`'s, as on the local executor; this module decides only
where each runs (docs/scaling.md):
- a planner's perceive stage (a table entry with `perceive`, e.g. the Traditional pipeline):
  in a pool of actors per entry (`PerceptionWorker`: models with weights built once per actor),
  each asking for the entry's `perceive_gpus` when the cluster has GPUs, else one CPU;
- a planner's plan stage and finish: one Ray task per sample (`plan_task`), given the perceive
  actor's result, `num_cpus=cpus_per_task` (the resource request only), CP-SAT with the config's
  `threads` workers (part of the deterministic budget: never taken from `cpus_per_task`, so a
  plan does not depend on the cluster); it returns the `Record`;
- a model's call: from the driver's event loop (`work.call_models`), so the response cache and
  one connection limit per provider hold cluster-wide by construction; its finish (parse, score,
  depth lift) is a task (`score_task`).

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
import multiprocessing
import pickle
import sys
import time
from collections import Counter
from collections.abc import Callable, Sequence
from multiprocessing.connection import Connection
from multiprocessing.process import BaseProcess
from typing import TYPE_CHECKING, Any

import ray
import ray.exceptions

from harvestbench.data.samples import Sample
from harvestbench.experiments.executors.base import Emit, Executor, RunContext
from harvestbench.experiments.executors.ray_models import model_providers
from harvestbench.experiments.executors.ray_perceive import Perceivers, PerceptionWorker
from harvestbench.experiments.executors.ray_scenes import SceneFiles, ShippedScenes, pack_scene
from harvestbench.experiments.executors.ray_watch import FRESH_S, WATCH_EVERY_S, ClusterLost, Watch
from harvestbench.experiments.work import (
    Called,
    Perception,
    SceneCache,
    call_models,
    error_record,
    finish_call,
    now,
    planner_sample,
)
from harvestbench.records import Record, RobotParams
from harvestbench.scene import Scene

if TYPE_CHECKING:
    from harvestbench.experiments.config import RunConfig

__all__ = ["PerceptionWorker", "RayExecutor", "pack_scene", "plan_task", "scene_on_worker", "score_task"]

PROGRESS_EVERY_S = 10.0
STOP_S = 30.0  # how long the parent waits for the driver process to leave Ray and end
Finished = Callable[[Record, str], None]  # a sample's record and the node that made it


def _node() -> str:
    return ray.get_runtime_context().get_node_id()


# ---------------------------------------------------------------- tasks and actors


@ray.remote
def plan_task(
    sample: Sample, cfg: RunConfig, shipped: tuple[str, SceneFiles], perception: Perception | Record | None
) -> tuple[Record, str]:
    """A planner sample's plan stage and finish on a worker (CP-SAT with the config's `threads`
    workers), on what its perceive stage's actor made of the scene when its entry has one."""
    scenes = ShippedScenes(sample.scene_dir, *shipped)
    return scenes.driver_paths(planner_sample(sample, cfg, scenes, perception)), _node()


@ray.remote
def scene_on_worker(driver_folder: str, shipped: tuple[str, SceneFiles]) -> tuple[str, str, str]:
    """Where a worker reads a shipped scene: (its local folder, the scene id, the node)."""
    scenes = ShippedScenes(driver_folder, *shipped)
    return str(scenes.local), scenes(driver_folder).id, _node()


@ray.remote
def score_task(
    called: Called, shipped: tuple[str, SceneFiles], robot: RobotParams, lift_depth: bool
) -> tuple[Record, str]:
    """A model sample's finish on a worker (parse, score, with `lift_depth` depth-lift); its
    request comes without its image bytes (their hashes are set by the driver)."""
    scenes = ShippedScenes(called.sample.scene_dir, *shipped)
    try:
        scene = scenes(called.sample.scene_dir)
    except Exception as exc:
        return scenes.driver_paths(error_record(called.sample, exc, called.started)), _node()
    return scenes.driver_paths(finish_call(called, scene, robot, lift_depth)), _node()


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
        perceivers = Perceivers(samples, cfg, gpus)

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
            def submit() -> Any:
                shipped = scenes.get(s.scene_dir)
                perception = perceivers.perceive(s, cfg, shipped)  # None: no perceive stage
                return plan_task.options(**opts).remote(s, cfg, shipped, perception)

            try:
                await remote(s, _awaiting(submit), now())
            finally:
                window.release()
                perceivers.release(s, kill=self.watch.lost is None)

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
        await asyncio.gather(planners(), self._models(models, ctx, scenes, remote, finish, gpus))

    async def _models(
        self, samples: list[Sample], ctx: RunContext, scenes: _Scenes, remote: Any, finish: Any, gpus: int
    ) -> None:
        """Every model sample's call from this event loop (`work.call_models`: the cache first, one
        connection limit per model; an in-process model's batches in its actors, `ray_models`),
        its finish as a task."""
        if not samples:
            return
        cfg = ctx.cfg
        by_key = {s.key: s for s in samples}
        score_opts = {"num_cpus": 1, "max_retries": cfg.executor.max_retries, "retry_exceptions": False}

        async def on_a_worker(called: Called, scene: Scene) -> None:
            hashes = [im.sha256 for im in called.request.images]
            # the images stay here; their hashes go in the record
            light = dataclasses.replace(called, request=dataclasses.replace(called.request, images=()))

            async def submit() -> Any:
                ref = score_task.options(**score_opts).remote(
                    light, scenes.get(called.sample.scene_dir), cfg.robot, cfg.lift_depth
                )
                rec, node = await ref
                return rec.model_copy(update={"image_sha256": hashes}), node

            await remote(called.sample, submit, called.started)

        def emit(rec: Record) -> None:  # an error before or during the call: made on the driver
            finish(by_key[rec.key], rec, "driver")

        await call_models(samples, ctx, emit, SceneCache(), on_a_worker, model_providers(cfg, gpus))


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
