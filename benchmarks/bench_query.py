"""The model route under load: HarvestBench's `run` against a bare asyncio + openai SDK loop.

A loopback server (a minimal asyncio HTTP/1.1 endpoint in its own process, answering in the
OpenAI chat-completions shape) answers every request after 0.5 s. Two contenders, each in a
fresh process of its own, alternated round by round (the medians are reported):

- harness: `run_experiment` (what `run` does: the local executor, the response cache off, one
  record per call written by the driver) over the synthetic-apple suite, one openai-compatible
  model, concurrency 256, the repeats making up the calls; each call sends the scene's PNG;
- bare: `asyncio.gather` over the same number of `AsyncOpenAI.chat.completions.create` calls
  under a semaphore of 256, with the prompt text of the harness's first sample and its PNG
  base64-encoded once.

Reports the wall time of each, their ratio (target: harness within 1.15x of the bare loop at
10,000 calls) and each process's resident memory at the start, after 1,000 calls, half-way and
at the end (target: the harness's RSS at the end within 5 % of its RSS after 1,000 calls).

Run: .venv/bin/python benchmarks/bench_query.py [--calls 2000 10000] [--rounds 3]
"""

from __future__ import annotations

import argparse
import asyncio
import json
import multiprocessing
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

CONCURRENCY, DELAY, SCENES = 256, 0.5, 10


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
    """A minimal keep-alive HTTP/1.1 endpoint: read a request, wait DELAY, answer."""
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
        server = await asyncio.start_server(_handle, "127.0.0.1", 0, backlog=1024)
        port_q.put(f"http://127.0.0.1:{server.sockets[0].getsockname()[1]}")
        while not stop.is_set():
            await asyncio.sleep(0.1)
        server.close()

    asyncio.run(run())


class _Meter:
    """RSS at the start, after 1,000 calls, half-way and at the end."""

    def __init__(self, n: int) -> None:
        self.n, self.count = n, 0
        self.marks = {1000, n // 2, n}
        self.rss: dict[str, float] = {"0": rss_mb()}

    def tick(self) -> None:
        self.count += 1
        if self.count in self.marks:
            self.rss[str(self.count)] = rss_mb()


def _first_request(url: str) -> tuple[Any, Any, Any]:
    """The harness's config and registry entry, and its first sample's request."""
    from harvestbench.data.samples import samples_of
    from harvestbench.experiments.config import RunConfig
    from harvestbench.experiments.work import model_request
    from harvestbench.scene import load_scene
    from harvestbench.vlm.images import ImageLimits
    from harvestbench.vlm.registry import ModelEntry

    entry = ModelEntry(name="load", provider="openai-compatible", model_id="fake", base_url=url + "/v1")
    cfg = RunConfig(name="bench", datasets=["synthetic-apple"], limit=SCENES, repeats=1, concurrency=CONCURRENCY,
                    timeout_s=60, models=["load"])  # fmt: skip
    first = samples_of(cfg, ["load"])[0]
    return cfg, entry, model_request(first, load_scene(first.scene_dir), entry, ImageLimits(2048, 20 * 2**20), cfg)


def harness(n: int, url: str) -> dict[str, Any]:
    from harvestbench.data.suites import ensure_suite
    from harvestbench.experiments.executors.local import LocalExecutor
    from harvestbench.experiments.run import run_experiment

    ensure_suite("synthetic-apple", SCENES)
    cfg, _, request = _first_request(url)
    cfg = cfg.model_copy(update={"repeats": n // SCENES})
    meter = _Meter(n)

    class Metered(LocalExecutor):
        def run(self, samples: Any, ctx: Any, emit: Any) -> None:
            def counted(rec: Any) -> None:
                emit(rec)
                meter.tick()

            super().run(samples, ctx, counted)

    with tempfile.TemporaryDirectory() as tmp:
        reg = Path(tmp) / "models.yaml"
        reg.write_text(
            f"models:\n  load:\n    provider: openai-compatible\n    model_id: fake\n    base_url: {url}/v1\n"
        )
        meter.rss["0"] = rss_mb()
        t = time.perf_counter()
        summary = run_experiment(cfg, Path(tmp) / "run", ["load"], reg, use_cache=False, argv=["bench"],
                                 executor=Metered())  # fmt: skip
        wall = time.perf_counter() - t
    assert summary.done == n, summary
    return {"wall": wall, "rss": meter.rss, "image_bytes": len(request.images[0].data)}


def bare(n: int, url: str) -> dict[str, Any]:
    import openai

    _, _, request = _first_request(url)
    text, image = request.text, request.images[0]
    data_url = f"data:{image.mime};base64," + __import__("base64").b64encode(image.data).decode()
    meter = _Meter(n)

    async def main() -> None:
        client = openai.AsyncOpenAI(api_key="x", base_url=url + "/v1", max_retries=0, timeout=60)
        slots = asyncio.Semaphore(CONCURRENCY)

        async def one() -> None:
            async with slots:
                content = [{"type": "image_url", "image_url": {"url": data_url}}, {"type": "text", "text": text}]
                reply = await client.chat.completions.create(
                    model="fake", messages=[{"role": "user", "content": content}],  # type: ignore[misc,list-item]
                    max_tokens=4096, temperature=0.0,
                )  # fmt: skip
                assert reply.choices[0].message.content
            meter.tick()

        await asyncio.gather(*(one() for _ in range(n)))
        await client.close()

    meter.rss["0"] = rss_mb()
    t = time.perf_counter()
    asyncio.run(main())
    return {"wall": time.perf_counter() - t, "rss": meter.rss}


def _child(kind: str, n: int, url: str) -> dict[str, Any]:
    out = subprocess.run([sys.executable, __file__, "--child", kind, "--url", url, "--calls", str(n)],
                         capture_output=True, text=True, check=True)  # fmt: skip
    result: dict[str, Any] = json.loads(out.stdout.strip().splitlines()[-1])
    return result


def compare(calls: list[int], rounds: int) -> None:
    port_q: multiprocessing.Queue = multiprocessing.Queue()  # type: ignore[type-arg]
    stop = multiprocessing.Event()
    proc = multiprocessing.Process(target=_serve, args=(port_q, stop), daemon=True)
    proc.start()
    url = port_q.get(timeout=30)
    try:
        for n in calls:
            runs: dict[str, list[dict[str, Any]]] = {"harness": [], "bare": []}
            for r in range(rounds):
                for kind in ("harness", "bare") if r % 2 == 0 else ("bare", "harness"):
                    runs[kind].append(_child(kind, n, url))
                    print(f"  {n} calls, round {r + 1}, {kind}: {runs[kind][-1]}", flush=True)
            _print(n, runs)
    finally:
        stop.set()
        proc.join(timeout=10)


def _print(n: int, runs: dict[str, list[dict[str, Any]]]) -> None:
    ratios = [h["wall"] / b["wall"] for h, b in zip(runs["harness"], runs["bare"], strict=True)]
    print(f"{n} calls, concurrency {CONCURRENCY}, server delay {DELAY} s, ideal {n * DELAY / CONCURRENCY:.1f} s, "
          f"image {runs['harness'][0]['image_bytes'] / 1000:.0f} KB PNG, {len(ratios)} rounds")  # fmt: skip
    for kind, rs in runs.items():
        walls = [r["wall"] for r in rs]
        rss = {k: statistics.median(r["rss"][k] for r in rs) for k in rs[0]["rss"]}
        print(f"  {kind:8s} wall median {statistics.median(walls):.1f} s (runs {', '.join(f'{w:.1f}' for w in walls)})"
              "; RSS MB " + ", ".join(f"{k}: {v:.0f}" for k, v in rss.items()))  # fmt: skip
    each = ", ".join(f"{x:.3f}" for x in ratios)
    print(f"  ratio harness/bare: median {statistics.median(ratios):.3f} (runs {each})")


def main(small_images: bool = False) -> None:
    """What `run_all` runs: 2,000 calls, one round (`small_images` is no mode of this benchmark:
    every call sends its scene's PNG)."""
    compare([2000], 1)


if __name__ == "__main__":
    p = argparse.ArgumentParser()
    p.add_argument("--calls", type=int, nargs="+", default=[2000, 10000])
    p.add_argument("--rounds", type=int, default=3)
    p.add_argument("--child", choices=["harness", "bare"])
    p.add_argument("--url")
    a = p.parse_args()
    if a.child:
        import resource

        result = (harness if a.child == "harness" else bare)(a.calls[0], a.url)
        use = resource.getrusage(resource.RUSAGE_SELF)
        print(json.dumps({**result, "cpu": round(use.ru_utime + use.ru_stime, 1)}))
    else:
        compare(a.calls, a.rounds)
