"""An in-process model (`provider: transformers`) at batch sizes 1, 4 and 16: samples per second
and generated tokens per second, through the provider's own batch path (`generate_batch`: the
chat template, left padding, `generate`, the token counts), on the requests a run sends (the
synthetic-apple scenes' prompts and PNGs, through `work.model_request`).

Without `--weights` it builds the tiny random-weight LLaVA of the tests (tests/tiny_vlm.py) on
the CPU; with `--weights DIR` it loads that folder (e.g. Qwen2.5-VL-7B on a GPU machine) and,
on CUDA, also reports the peak GPU memory. Greedy decoding; every sample generates exactly
`--new-tokens` tokens unless the model ends sooner (the count is from the ids).

Run: .venv/bin/python benchmarks/bench_local_vlm.py [--weights DIR] [--dtype float32]
     [--attn eager] [--batch-sizes 1 4 16] [--samples 32] [--new-tokens 16] [--rounds 3]
"""

from __future__ import annotations

import argparse
import json
import statistics
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

ROOT = Path(__file__).resolve().parents[1]


def _requests(n: int, entry: Any, provider: Any, root: Path) -> list[Any]:
    from harvestbench.data.samples import samples_of
    from harvestbench.data.suites import write_synthetic_scene
    from harvestbench.data.synth import SynthConfig
    from harvestbench.experiments.config import RunConfig
    from harvestbench.experiments.work import model_request
    from harvestbench.scene import load_scene

    for i in range(n):
        write_synthetic_scene(SynthConfig(crop="apple", fruits=(5, 10)), 7, i, f"s{i}", root / "data" / f"s{i}")
    cfg = RunConfig(name="bench", datasets=[str(root / "data")], models=[entry.name])
    out = []
    for s in samples_of(cfg, [entry.name])[:n]:
        out.append(model_request(s, load_scene(s.scene_dir), entry, provider.limits, cfg, provider.identity))
    return out


def measure(provider: Any, requests: list[Any], batch: int) -> dict[str, Any]:
    import torch

    cuda = torch.cuda.is_available()
    if cuda:
        torch.cuda.reset_peak_memory_stats()
    t0 = time.perf_counter()
    tokens = 0
    for i in range(0, len(requests), batch):
        for reply in provider.generate_batch(requests[i : i + batch]):
            tokens += reply.usage.output_tokens
    wall = time.perf_counter() - t0
    peak = torch.cuda.max_memory_allocated() / 2**30 if cuda else None
    return {"samples_per_s": len(requests) / wall, "tokens_per_s": tokens / wall, "peak_gib": peak}


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--weights", type=Path, default=None)
    ap.add_argument("--dtype", default=None)
    ap.add_argument("--attn", default="eager")
    ap.add_argument("--batch-sizes", type=int, nargs="+", default=[1, 4, 16])
    ap.add_argument("--samples", type=int, default=32)
    ap.add_argument("--new-tokens", type=int, default=16)
    ap.add_argument("--rounds", type=int, default=3)
    args = ap.parse_args()
    import torch

    from harvestbench.vlm.providers.transformers_local import TransformersProvider
    from harvestbench.vlm.registry import ModelEntry

    with tempfile.TemporaryDirectory() as tmp:
        weights, model = args.weights, "the given weights"
        if weights is None:
            sys.path.insert(0, str(ROOT / "tests"))
            from tiny_vlm import build

            weights, model = build("llava", Path(tmp) / "tiny-llava"), "tiny LLaVA (tests/tiny_vlm.py)"
        options: dict[str, Any] = {"attn_implementation": args.attn}
        if args.dtype:
            options["dtype"] = args.dtype
        entry = ModelEntry(name="bench", provider="transformers", model_id="bench", weights=str(weights),
                           options=options, params={"max_output_tokens": args.new_tokens})  # fmt: skip
        provider = TransformersProvider(entry)
        requests = _requests(args.samples, entry, provider, Path(tmp))
        provider.generate_batch(requests[:1])  # warm-up
        device = (
            torch.cuda.get_device_name(0) if torch.cuda.is_available() else f"CPU ({torch.get_num_threads()} threads)"
        )
        rows = []
        for batch in args.batch_sizes:
            runs = [measure(provider, requests, batch) for _ in range(args.rounds)]
            row: dict[str, Any] = {k: statistics.median(r[k] for r in runs) for k in ("samples_per_s", "tokens_per_s")}
            row["peak_gib"] = max((r["peak_gib"] for r in runs if r["peak_gib"] is not None), default=None)
            rows.append({"batch": batch, **row})
    print(f"device: {device}; model: {model}; {args.samples} samples, {args.new_tokens} new tokens at most, "
          f"median of {args.rounds} rounds")  # fmt: skip
    print("| batch size | samples/s | generated tokens/s | peak GPU memory (GiB) |")
    print("|---:|---:|---:|---:|")
    for r in rows:
        peak = "-" if r["peak_gib"] is None else f"{r['peak_gib']:.2f}"
        print(f"| {r['batch']} | {r['samples_per_s']:.2f} | {r['tokens_per_s']:.1f} | {peak} |")
    print(json.dumps({"device": device, "model": model, "rows": rows}))


if __name__ == "__main__":
    main()
