"""What `make demo` runs: every planner that needs no key, on subsets of the synthetic suites and the
real ak-fuji scenes."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any, TextIO

from rich.console import Console
from rich.progress import BarColumn, MofNCompleteColumn, Progress, TaskID, TextColumn, TimeElapsedColumn
from rich.table import Table

from harvestbench.data.suites import AK_FUJI, SUITES, ensure_ak_fuji, ensure_suite, shared_ak_fuji
from harvestbench.metrics import aggregate, score_plan, score_reply
from harvestbench.perception.traditional import plan_traditional
from harvestbench.planners import Instance, run_planner
from harvestbench.report.tables import Row, markdown_table, rich_table
from harvestbench.robot import RobotConfig
from harvestbench.scene import load_scene
from harvestbench.vlm.estimate import prompt_tokens
from harvestbench.vlm.prompt import PromptSpec, render_text
from harvestbench.vlm.registry import ModelEntry, load_registry

# (row label, planner name); the optimal planner plans on ground-truth positions.
DEMO_PLANNERS = (
    ("Optimal planner (GT)", "optimal"),
    ("Greedy baseline (GT)", "greedy"),
    ("Zone baseline (GT)", "zone"),
    ("X-zones bottom-up (GT)", "xzone-bottom-up"),
    ("Traditional pipeline (colour + lifting + optimal)", "traditional"),
)


def keyed_models(registry: Path | None = None) -> list[ModelEntry]:
    """Registry models whose API key is set in the environment."""
    return [e for e in load_registry(registry).values() if e.has_key()]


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


def _model_rows(
    entries: list[ModelEntry], paths: dict[str, list[Path]], robot: RobotConfig, fh: TextIO, console: Console
) -> list[Row]:
    import asyncio

    from harvestbench.data.suites import cache_root
    from harvestbench.vlm.cache import ResponseCache
    from harvestbench.vlm.providers import make_provider
    from harvestbench.vlm.query import Querier
    from harvestbench.vlm.route import ask_record, build_request

    rows: list[Row] = []
    cache = ResponseCache(cache_root() / "responses.sqlite")
    scenes = {name: [load_scene(f) for f in folders] for name, folders in paths.items()}

    async def query(entry: ModelEntry) -> dict[str, list[Any]]:
        provider = make_provider(entry)
        try:
            out = {}
            for name, group in scenes.items():
                reqs = [build_request(sc, entry, PromptSpec(sc.crop, robot.num_arms), provider.limits) for sc in group]
                out[name] = await Querier(cache).ask_many([(provider, r) for r in reqs], entry.concurrency)
            return out
        finally:
            await provider.aclose()

    for entry in entries:
        outcomes = asyncio.run(query(entry))
        for name, group in scenes.items():
            scores = []
            for sc, outcome in zip(group, outcomes[name], strict=True):
                rec = ask_record(sc, entry, outcome, robot)
                scores.append(score_reply(sc, rec["reply"], robot))
                fh.write(json.dumps({"method": entry.name, "dataset": name, **rec}) + "\n")
            rows.append(Row(entry.name, name, aggregate(scores)))
    cache.close()
    return rows


def run_demo(n_scenes: int, arms: int, out: Path, time_limit_s: float = 2.0, registry: Path | None = None) -> list[Row]:
    console = Console()
    console.width = max(console.width, 172)
    robot = RobotConfig.uniform(arms)
    out.mkdir(parents=True, exist_ok=True)
    rows: list[Row] = []
    columns = (TextColumn("{task.description}"), BarColumn(), MofNCompleteColumn(), TimeElapsedColumn())
    with Progress(*columns, console=console, transient=True) as progress:
        paths = {}
        for name in SUITES:
            task = progress.add_task(f"scenes of {name}", total=n_scenes)

            def advance(done: int, total: int, t: TaskID = task) -> None:
                progress.update(t, completed=done)

            paths[name] = ensure_suite(name, n_scenes, advance)
        real = shared_ak_fuji()
        if real is not None:
            paths[AK_FUJI] = ensure_ak_fuji(real)
        total = len(DEMO_PLANNERS) * sum(len(v) for v in paths.values())
        task = progress.add_task("planning and scoring", total=total)
        with (out / "scores.jsonl").open("w", encoding="utf-8") as fh:
            for label, planner in DEMO_PLANNERS:
                for name, folders in paths.items():
                    scores = []
                    for folder in folders:
                        scene = load_scene(folder)
                        if planner == "traditional":
                            result, _ = plan_traditional(scene, robot, time_limit_s)
                        else:
                            result = run_planner(planner, Instance.from_scene(scene, robot), time_limit_s)
                        s = score_plan(scene, result.plan, robot)
                        scores.append(s)
                        record = {
                            "method": label,
                            "planner": planner,
                            "dataset": name,
                            "scene": scene.id,
                            "arms": arms,
                            "plan": result.plan.to_json(),
                            "solver": result.report.to_json(),
                            "metrics": s.to_record(),
                        }
                        fh.write(json.dumps(record) + "\n")
                        progress.advance(task)
                    rows.append(Row(label, name, aggregate(scores)))
            models = keyed_models(registry)
            if models:
                console.print(f"models with a key set: {', '.join(m.name for m in models)}")
                rows += _model_rows(models, paths, robot, fh, console)
    console.print(rich_table(rows, title=f"HarvestBench demo: {arms} arms, {n_scenes} scenes per suite"))
    (out / "table.md").write_text(markdown_table(rows), encoding="utf-8")
    console.print(f"scores: {out / 'scores.jsonl'}   table: {out / 'table.md'}")
    return rows
