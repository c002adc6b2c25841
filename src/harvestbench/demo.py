"""What `make demo` runs: `configs/demo.yaml` (every row that needs no key, on subsets of both
synthetic suites and the real ak-fuji scenes, plus every registry model whose key is set),
through the experiment runner, ending with the master table and the path of report.html."""

from __future__ import annotations

import shutil
import sys
from pathlib import Path

from rich.console import Console
from rich.table import Table

from harvestbench.data.suites import SUITES, ensure_suite
from harvestbench.report.tables import Row, rich_table
from harvestbench.runner import RunConfig, load_config, resolve_models, run_experiment
from harvestbench.scene import load_scene
from harvestbench.vlm.estimate import prompt_tokens
from harvestbench.vlm.prompt import PromptSpec, render_text
from harvestbench.vlm.registry import ModelEntry, load_registry

CONFIG_DIR = Path(__file__).resolve().parents[2] / "configs"
DEMO_CONFIG = CONFIG_DIR / "demo.yaml"


def keyed_models(registry: Path | None = None) -> list[ModelEntry]:
    """Registry models whose API key is set in the environment."""
    return [e for e in load_registry(registry).values() if e.has_key()]


def demo_config(n_scenes: int | None, arms: int | None) -> RunConfig:
    cfg = load_config(DEMO_CONFIG)
    update: dict[str, object] = {}
    if n_scenes is not None:
        update["limit"] = n_scenes
    if arms is not None:
        update["arms"] = [arms]
    return cfg.model_copy(update=update)


def dry_run(n_scenes: int, arms: int, registry: Path | None = None, variants: tuple[str, ...] = ("V1",)) -> None:
    """List what a run would send: scenes x models x variants, token estimates and cost."""
    console = Console()
    console.width = max(console.width, 150)
    entries = list(load_registry(registry).values())
    paths = {name: ensure_suite(name, n_scenes) for name in SUITES}
    scenes = [load_scene(p) for ps in paths.values() for p in ps]
    table = Table(title=f"dry run: {len(scenes)} scenes x {len(variants)} variant(s), {arms} arms (nothing is sent)")
    for col in (
        "model",
        "provider",
        "key set",
        "requests",
        "est. input tokens / request",
        "max output tokens",
        "est. cost USD (upper bound)",
    ):
        table.add_column(col, justify="left" if col in ("model", "provider") else "right")
    for entry in entries:
        n_req = len(scenes) * len(variants)
        est = []
        for scene in scenes[: min(4, len(scenes))]:
            text = render_text(PromptSpec(scene.crop, arms))
            est.append(prompt_tokens(entry.provider, text, [(scene.camera.width, scene.camera.height)]))
        per = round(sum(est) / len(est))
        max_out = entry.generation().max_output_tokens
        cost = entry.price_per_mtok.cost(per * n_req, max_out * n_req)
        table.add_row(
            entry.name,
            entry.provider,
            "yes" if entry.has_key() else "no",
            str(n_req),
            f"~{per}",
            str(max_out),
            "unknown" if cost is None else f"{cost:.2f}",
        )
    console.print(table)
    console.print("Token counts are estimates; runs record what each provider reports.")


def run_demo(
    n_scenes: int | None, arms: int | None, out: Path, registry: Path | None = None, resume: bool = False
) -> Path:
    """Run the demo config into `out` (the previous demo run is kept as `<out>.prev` unless resuming)."""
    from harvestbench.report.build import build_report, group_records, load_run

    console = Console()
    console.width = max(console.width, 172)
    cfg = demo_config(n_scenes, arms)
    models = resolve_models(cfg, None, registry)
    if models:
        console.print(f"models with a key set: {', '.join(models)}")
    if out.exists() and not resume:
        prev = out.with_name(out.name + ".prev")
        shutil.rmtree(prev, ignore_errors=True)
        out.rename(prev)
    run_experiment(cfg, out, models, registry, argv=sys.argv)
    report = build_report(out)
    rows = [Row(g.get("method"), g.get("dataset"), g.agg) for g in group_records(load_run(out), ["method", "dataset"])]
    console.print(
        rich_table(rows, title=f"HarvestBench demo: {cfg.arms[0]} arms, up to {cfg.limit} scenes per dataset")
    )
    console.print(f"records: {out / 'records.jsonl'}   tables: {out / 'tables'}   report: {report}")
    return report
