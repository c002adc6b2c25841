"""The model route under load: 1,000 requests at concurrency 64 against a loopback server.

The server (a minimal asyncio HTTP/1.1 endpoint in its own process, answering in the OpenAI
chat-completions shape) answers every request after 0.5 s; the ideal wall time is
1000 x 0.5 / 64 = 7.8 s. Each request is a real one: the rendered prompt and a 640x480 PNG
(and, in a second run, a 64x48 thumbnail), through the official `openai` SDK. Reports wall time as a
ratio to the ideal (target: within 1.3x), the harness overhead per sample, and the process's
resident memory as the run progresses (target: flat).

Run: .venv/bin/python benchmarks/bench_query.py
"""

from __future__ import annotations

import asyncio
import json
import multiprocessing
import time

from harvestbench.data.suites import load_suite
from harvestbench.vlm.images import ImageLimits
from harvestbench.vlm.prompt import PromptSpec
from harvestbench.vlm.providers import make_provider
from harvestbench.vlm.query import Querier
from harvestbench.vlm.registry import ModelEntry
from harvestbench.vlm.route import build_request
from harvestbench.vlm.types import ModelRequest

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


def main(small_images: bool = False) -> float:
    """One run; with `small_images` the requests carry a 64x48 thumbnail instead of the scene."""
    scenes = load_suite("synthetic-apple", 10)
    # the server runs in its own process, so that it does not share the client's interpreter
    port_q: multiprocessing.Queue = multiprocessing.Queue()  # type: ignore[type-arg]
    stop = multiprocessing.Event()
    proc = multiprocessing.Process(target=_serve, args=(port_q, stop), daemon=True)
    proc.start()
    url = port_q.get(timeout=30)
    try:
        entry = ModelEntry(name="load", provider="openai-compatible", model_id="fake", base_url=url + "/v1")
        provider = make_provider(entry, api_key="x", timeout_s=60)
        limits = ImageLimits(max_long_edge=64) if small_images else provider.limits
        base = [build_request(sc, entry, PromptSpec("apple", 3), limits) for sc in scenes]
        reqs = [
            ModelRequest(b.model_id, b.text, b.images, b.params, b.base_url, b.timeout_s, f"{b.tag}-{i}", None)
            for i, b in enumerate(base[i % len(base)] for i in range(N))
        ]
        memory: list[tuple[int, float]] = [(0, rss_mb())]
        done = [0]

        def on_done(i: int, _: object) -> None:
            done[0] += 1
            if done[0] % 250 == 0:
                memory.append((done[0], rss_mb()))

        async def go() -> float:
            t = time.perf_counter()
            out = await Querier(None).ask_many([(provider, r) for r in reqs], CONCURRENCY, on_done)
            elapsed = time.perf_counter() - t
            await provider.aclose()
            assert all(o.ok for o in out), [o.error for o in out if not o.ok][:3]
            return elapsed

        wall = asyncio.run(go())
    finally:
        stop.set()
        proc.join(timeout=10)
    ideal = N * DELAY / CONCURRENCY
    img = base[0].images[0]
    size = f"{img.width}x{img.height} {img.mime}, {len(img.data) // 1024} KiB"
    print(f"{N} requests ({size}), concurrency {CONCURRENCY}, server delay {DELAY} s")
    print(f"  wall {wall:.2f} s, ideal {ideal:.2f} s")
    print(f"  ratio to ideal: {wall / ideal:.3f} (target <= 1.3)")
    print(f"  harness overhead per sample: {(wall - ideal) / N * 1000:.2f} ms (wall minus ideal, per request)")
    print("  resident memory (MB) after n samples: " + ", ".join(f"{n}: {m:.0f}" for n, m in memory))
    return wall / ideal


if __name__ == "__main__":
    main(small_images=False)
    print()
    main(small_images=True)
