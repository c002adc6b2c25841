"""The model route under load: 1,000 requests at concurrency 64 against a loopback server.

The server (a minimal asyncio HTTP/1.1 endpoint in its own process, answering in the OpenAI
chat-completions shape) answers every request after 0.5 s; the ideal wall time is
1000 x 0.5 / 64 = 7.8 s. Each sample takes the path `run` takes (the local executor's model path): the request is
built (rendered prompt and a 640x480 PNG), sent through the official `openai` SDK, and the reply
parsed and scored into a record. Reports wall time as a
ratio to the ideal (target: within 1.3x), the harness overhead per sample, and the process's
resident memory as the run progresses (target: flat).

Run: .venv/bin/python benchmarks/bench_query.py
"""

from __future__ import annotations

import asyncio
import json
import multiprocessing
import time

from harvestbench.data.suites import ensure_suite
from harvestbench.vlm.registry import ModelEntry

N, CONCURRENCY, DELAY = 1000, 64, 0.5


def rss_mb() -> float:
    with open("/proc/self/statm") as fh:
        return int(fh.read().split()[1]) * 4096 / 2**20


_REPLY = json.dumps(
    {
        "id": "chatcmpl-load",
        "object": "chat.completion",
        "created": 0,
        "model": "fake",
        "choices": [
            {
                "index": 0,
                "message": {"role": "assistant", "content": '{"trajectory_steps_meters": {}}'},
                "finish_reason": "stop",
            }
        ],
        "usage": {"prompt_tokens": 1000, "completion_tokens": 10, "total_tokens": 1010},
    }
).encode()


async def _handle(reader: asyncio.StreamReader, writer: asyncio.StreamWriter) -> None:
    """A minimal keep-alive HTTP/1.1 endpoint: read a request, wait DELAY, answer (asyncio, so that
    the load generator measures the harness, not a thread-per-connection server)."""
    try:
        while True:
            head = await reader.readuntil(b"\r\n\r\n")
            length = 0
            for line in head.split(b"\r\n"):
                if line.lower().startswith(b"content-length:"):
                    length = int(line.split(b":", 1)[1])
            await reader.readexactly(length)
            await asyncio.sleep(DELAY)
            writer.write(
                b"HTTP/1.1 200 OK\r\nContent-Type: application/json\r\nContent-Length: "
                + str(len(_REPLY)).encode()
                + b"\r\n\r\n"
                + _REPLY
            )
            await writer.drain()
    except (asyncio.IncompleteReadError, ConnectionError):
        writer.close()


def _serve(port_q: multiprocessing.Queue, stop: multiprocessing.Event) -> None:  # type: ignore[type-arg]
    async def run() -> None:
        server = await asyncio.start_server(_handle, "127.0.0.1", 0)
        port_q.put(f"http://127.0.0.1:{server.sockets[0].getsockname()[1]}")
        while not stop.is_set():
            await asyncio.sleep(0.1)
        server.close()

    asyncio.run(run())


def main() -> float:
    """One run of N samples through the local executor's model path, the one `run` takes."""
    from harvestbench.data.samples import Sample
    from harvestbench.experiments.config import RunConfig
    from harvestbench.experiments.executors import RunContext
    from harvestbench.experiments.executors.local import SceneCache, model_samples
    from harvestbench.records import Record

    folders = ensure_suite("synthetic-apple", 10)
    scenes = SceneCache()
    # the server runs in its own process, so that it does not share the client's interpreter
    port_q: multiprocessing.Queue = multiprocessing.Queue()  # type: ignore[type-arg]
    stop = multiprocessing.Event()
    proc = multiprocessing.Process(target=_serve, args=(port_q, stop), daemon=True)
    proc.start()
    url = port_q.get(timeout=30)
    try:
        entry = ModelEntry(name="load", provider="openai-compatible", model_id="fake", base_url=url + "/v1")
        samples = []
        for i in range(N):
            f = folders[i % len(folders)]
            samples.append(Sample.of("bench", str(f), f.name, "5-10", "load", "model", "V1", "none", "none", 3, i))
        cfg = RunConfig(name="bench", datasets=["synthetic-apple"], concurrency=CONCURRENCY, timeout_s=60)
        ctx = RunContext(cfg, {"load": entry}, use_cache=False)
        memory: list[tuple[int, float]] = [(0, rss_mb())]
        out: list[Record] = []

        def emit(rec: Record) -> None:
            out.append(rec)
            if len(out) % 250 == 0:
                memory.append((len(out), rss_mb()))

        t = time.perf_counter()
        asyncio.run(model_samples(samples, ctx, emit, scenes))
        wall = time.perf_counter() - t
        assert len(out) == N and all(r.status == "done" for r in out), [r.error for r in out if r.error][:3]
    finally:
        stop.set()
        proc.join(timeout=10)
    ideal = N * DELAY / CONCURRENCY
    print(f"{N} samples (640x480 PNG + prompt, scored), concurrency {CONCURRENCY}, server delay {DELAY} s")
    print(f"  wall {wall:.2f} s, ideal {ideal:.2f} s")
    print(f"  ratio to ideal: {wall / ideal:.3f} (target <= 1.3)")
    print(f"  harness overhead per sample: {(wall - ideal) / N * 1000:.2f} ms (wall minus ideal, per sample)")
    print("  resident memory (MB) after n samples: " + ", ".join(f"{n}: {m:.0f}" for n, m in memory))
    return wall / ideal


if __name__ == "__main__":
    main()
