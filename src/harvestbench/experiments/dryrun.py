"""What a run would do, checked as the run checks it, with nothing called (`run --dry-run`)."""

from __future__ import annotations

from collections import Counter
from dataclasses import dataclass
from pathlib import Path

from harvestbench.data.samples import Sample, samples_of
from harvestbench.experiments.config import RunConfig
from harvestbench.experiments.models import entry_formats, resolve_entries
from harvestbench.records import finished_keys
from harvestbench.scene import Scene, SceneError, load_scene
from harvestbench.vlm.estimate import prompt_tokens
from harvestbench.vlm.prompt import render_text
from harvestbench.vlm.providers.table import provider_spec
from harvestbench.vlm.registry import ModelEntry, Price


@dataclass(frozen=True)
class DryRow:
    kind: str  # planner or model
    method: str
    provider: str
    samples: int
    to_run: int  # not yet done in the run folder
    input_tokens: int | None  # estimated, over the samples to run (models)
    max_output_tokens: int | None
    cost_usd: float | None  # upper bound: estimated input + the full output budget; None = unknown price
    unavailable: str | None = None  # why a real run would refuse this model now (e.g. its key is not set)
    batches: int | None = None  # provider batches of a model run through a batch API (None: per call)
    per_call_note: str | None = None  # with batches on: why this model runs per call instead
    probed: bool = False  # its server's batch API was asked for (OpenAI-compatible, batches on)


def dry_run(
    cfg: RunConfig, names: list[str], registry: Path | None, run_dir: Path | None, base_url: str | None = None
) -> list[DryRow]:
    """Validate everything `run` would reject (unknown models, missing keys or base URLs, bad
    scenes), then count samples per row with token and cost estimates for the model rows."""
    cfg.check_pipelines()
    unavailable: dict[str, str] = {}
    entries = {e.name: e for e in resolve_entries(cfg, names, registry, base_url, unavailable)}
    samples = samples_of(cfg, names, entry_formats(entries.values()))
    done = finished_keys(run_dir) if run_dir is not None else set()
    by_method: dict[tuple[str, str], list[Sample]] = {}
    for s in samples:
        by_method.setdefault((s.kind, s.method), []).append(s)
    scenes: dict[str, Scene] = {}
    per_call = _per_call(cfg, [entries[m] for k, m in by_method if k == "model"])
    rows = []
    for (kind, method), group in by_method.items():
        todo = [s for s in group if s.key not in done]
        if kind == "planner":
            rows.append(DryRow(kind, method, "-", len(group), len(todo), None, None, 0.0))
            continue
        entry = entries[method]
        tokens = sum(_estimate(entry, s, scenes) or 0 for s in todo)
        max_out = entry.generation().max_output_tokens * len(todo)
        batches, price = _batching(cfg, entry, len(todo), per_call)
        cost = price.cost(tokens, max_out)
        rows.append(DryRow(kind, method, entry.provider, len(group), len(todo), tokens, max_out, cost,
                           unavailable.get(method), batches, per_call.get(method), _probed(cfg, entry)))  # fmt: skip
    return rows


def _per_call(cfg: RunConfig, entries: list[ModelEntry]) -> dict[str, str]:
    """With batches on, the models that would run per call, with why; an OpenAI-compatible
    server is probed now (one read-only GET of its batch list per base URL and key, as the run does)."""
    from harvestbench.experiments.batch_run import batch_config
    from harvestbench.vlm.batches import per_call_reasons

    return per_call_reasons(entries) if batch_config(cfg) is not None else {}


def _probed(cfg: RunConfig, entry: ModelEntry) -> bool:
    from harvestbench.experiments.batch_run import batch_config
    from harvestbench.vlm.batches import PROBED

    return batch_config(cfg) is not None and entry.provider in PROBED


def _batching(cfg: RunConfig, entry: ModelEntry, to_run: int, per_call: dict[str, str]) -> tuple[int | None, Price]:
    """(batches, the price that applies) of a model row: with batches on and a batch API,
    ceil(to_run / size) batches at the registry's batch discount (unknown where that is)."""
    from harvestbench.experiments.batch_run import batch_config

    opts = batch_config(cfg)
    if opts is None or entry.name in per_call:
        return None, entry.price_per_mtok
    return -(-to_run // opts.size), entry.batch_discount.applied(entry.price_per_mtok)


def _estimate(entry: ModelEntry, s: Sample, scenes: dict[str, Scene]) -> int | None:
    """Estimated input tokens of one sample; None for a scene that does not load (the run
    records it as an error)."""
    from harvestbench.vlm.route import prompt_spec

    if s.scene_dir not in scenes:
        try:
            scenes[s.scene_dir] = load_scene(s.scene_dir)
        except SceneError:
            return None
    scene = scenes[s.scene_dir]
    spec = prompt_spec(scene, s.arms, s.variant, s.zone, s.depth, s.rows, s.partition)
    size = (scene.camera.width, scene.camera.height)
    images = [size, size] if s.depth == "image" else [size]
    return prompt_tokens(provider_spec(entry.provider).image_tokens, render_text(spec), images)


def dry_run_lines(rows: list[DryRow]) -> list[str]:
    """The dry run as text: one line per row, then the totals."""
    out = [f"{'kind':8s} {'method':32s} {'provider':18s} {'samples':>8s} {'to run':>7s} "
           f"{'est. input tok':>15s} {'max output tok':>15s} {'cost USD (upper)':>17s}"]  # fmt: skip
    for r in rows:
        tok = "-" if r.input_tokens is None else f"~{r.input_tokens}"
        out_tok = "-" if r.max_output_tokens is None else str(r.max_output_tokens)
        cost = "unknown" if r.cost_usd is None else f"{r.cost_usd:.2f}"
        out.append(f"{r.kind:8s} {r.method:32s} {r.provider:18s} {r.samples:8d} {r.to_run:7d} {tok:>15s} "
                   f"{out_tok:>15s} {cost:>17s}")  # fmt: skip
    for r in rows:
        probed = " (probed now; the run probes again when it starts)" if r.probed else ""
        if r.batches is not None:
            found = "; its server answers the batch list" if r.probed else ""
            out.append(f"{r.method}: {r.batches} provider batches; cost bound at the registry's batch discount"
                       f"{found}{probed}")  # fmt: skip
        if r.per_call_note is not None:
            out.append(f"{r.method}: {r.per_call_note}{probed}")
    for r in rows:
        if r.unavailable is not None:
            out.append(f"{r.method}: {r.unavailable}: priced above; a real run refuses it until that is fixed")
    calls = Counter({r.method: r.to_run for r in rows if r.kind == "model"})
    total = sum(r.samples for r in rows)
    costs = [r.cost_usd for r in rows if r.kind == "model"]
    cost_text = "unknown" if any(c is None for c in costs) else f"{sum(c or 0.0 for c in costs):.2f}"
    called = (
        "No model was called; the batch list of each OpenAI-compatible server was read (GET <base_url>/batches)."
        if any(r.probed for r in rows) else "Nothing was called."
    )  # fmt: skip
    out.append(
        f"{total} samples, {sum(r.to_run for r in rows)} to run, {sum(calls.values())} model calls at most "
        f"(cache hits make fewer); cost upper bound {cost_text} USD. Token counts are estimates; "
        f"runs record what each provider reports. {called}"
    )
    return out
