"""The model route at scale (issue 25): no per-call state outlives its record, and a record
counts as done only once it is on disk (the writer's group commit)."""

from __future__ import annotations

import asyncio
import gc
import os
import threading
import time
import weakref
from pathlib import Path
from typing import Any

import pytest

from harvestbench.data.samples import samples_of
from harvestbench.experiments.config import RunConfig
from harvestbench.experiments.executors import RunContext
from harvestbench.experiments.executors.local import SceneCache, model_samples
from harvestbench.records import Record, RecordWriter
from harvestbench.vlm.providers.base import Provider
from harvestbench.vlm.registry import ModelEntry
from harvestbench.vlm.types import ModelReply, ModelRequest, Usage

CONCURRENCY = 8


class _Tracked(Provider):
    """Answers at once and keeps a weak reference to every request and reply."""

    name = "openai-compatible"

    def __init__(self, entry: ModelEntry, **_: Any) -> None:
        super().__init__(entry)
        self.objects: list[weakref.ref[Any]] = []

    async def complete(self, request: ModelRequest) -> ModelReply:
        await asyncio.sleep(0.001)
        reply = ModelReply('{"trajectory_steps_meters": {}}', Usage(10, 2), 0.001)
        self.objects += [weakref.ref(request), weakref.ref(reply)]
        return reply

    def alive(self) -> int:
        return sum(ref() is not None for ref in self.objects)


def test_a_calls_request_and_reply_are_freed_once_its_record_is_emitted(
    synth_dir: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    entry = ModelEntry(name="fake", provider="openai-compatible", model_id="m", base_url="http://127.0.0.1:9/v1")
    provider = _Tracked(entry)
    monkeypatch.setattr("harvestbench.vlm.providers.make_provider", lambda *a, **k: provider)
    cfg = RunConfig(name="scale", datasets=[str(synth_dir)], repeats=50, concurrency=CONCURRENCY, models=["fake"])
    samples = samples_of(cfg, ["fake"])
    assert len(samples) == 300
    alive: list[int] = []
    records: list[str] = []

    def emit(rec: Record) -> None:
        assert rec.status == "done", rec.error
        records.append(rec.key)  # the key only: the record itself goes, as the driver's does once written
        alive.append(provider.alive())

    scenes = SceneCache(size=2)
    asyncio.run(model_samples(samples, RunContext(cfg, {"fake": entry}, use_cache=False), emit, scenes))
    assert len(records) == 300 and len(set(records)) == 300
    # at any record, only the calls in flight (and the one being finished) hold their request and reply
    assert max(alive) <= 2 * (CONCURRENCY + 1), max(alive)
    assert max(alive[100:]) <= max(alive[:100])  # not growing with the calls made
    gc.collect()
    assert provider.alive() == 0
    assert len(scenes._scenes) <= 2  # a bounded scene cache


def test_a_record_is_reported_done_only_once_it_is_on_disk_and_batches_share_an_fsync(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    path = tmp_path / "records.jsonl"
    synced: list[int] = []  # the file's size at each fsync
    real_fsync = os.fsync

    def slow_fsync(fd: int) -> None:
        time.sleep(0.005)
        real_fsync(fd)
        synced.append(os.fstat(fd).st_size)

    monkeypatch.setattr(os, "fsync", slow_fsync)
    writer = RecordWriter(path)
    reported: list[int] = []
    ends: list[int] = []
    end = 0

    def reported_done(i: int, end: int) -> None:
        assert synced and synced[-1] >= end  # synced to disk before it counts as done
        assert path.stat().st_size >= end
        reported.append(i)

    for i in range(200):
        line = f'{{"key": "k{i:03d}"}}'
        end += len(line) + 1
        ends.append(end)
        writer.write(line, lambda i=i, end=end: reported_done(i, end))  # type: ignore[misc]
        if i % 20 == 0:
            time.sleep(0.002)
    writer.close()
    assert reported == list(range(200))  # every record, in order
    assert len(synced) < 100  # one fsync per batch, not per record
    assert path.read_text().splitlines() == [f'{{"key": "k{i:03d}"}}' for i in range(200)]


def test_a_failed_batch_is_never_reported_and_its_error_is_raised(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    path = tmp_path / "records.jsonl"
    gate = threading.Event()
    real_fsync = os.fsync

    def fsync(fd: int) -> None:
        gate.wait(5)
        if os.fstat(fd).st_size > 40:
            raise OSError(28, "No space left on device")
        real_fsync(fd)

    monkeypatch.setattr(os, "fsync", fsync)
    writer = RecordWriter(path)
    reported: list[str] = []
    for key in ("a", "b", "c", "d"):
        line = f'{{"key": "{key}", "pad": "{"x" * 10}"}}'
        writer.write(line, lambda key=key: reported.append(key))  # type: ignore[misc]
    gate.set()
    with pytest.raises(OSError, match="No space"):
        writer.close()
    kept = path.read_bytes()
    assert kept.endswith(b"\n") or kept == b""  # no torn line
    assert len(reported) <= len(kept.splitlines())  # nothing reported that is not on disk
