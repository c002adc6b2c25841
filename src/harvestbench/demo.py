"""What `make demo` runs: `configs/demo.yaml` (every row that needs no key, on subsets of both
synthetic suites and the real ak-fuji scenes, plus every registry model whose key is set),
through the experiment runner, ending with the master table and the path of report.html."""

from __future__ import annotations

import sys
from pathlib import Path

from harvestbench.cli_common import summary_line
from harvestbench.console import console as make_console
from harvestbench.experiments.config import RunConfig, load_config
from harvestbench.experiments.folder_lock import holding, holding_fresh
from harvestbench.experiments.models import registry_notes, select_models, skipped_line
from harvestbench.experiments.run import run_experiment
from harvestbench.records import error_summary
from harvestbench.report.tables import show_table

CONFIG_DIR = Path(__file__).resolve().parent / "configs"  # package data
DEMO_CONFIG = CONFIG_DIR / "demo.yaml"


def demo_config(n_scenes: int | None, arms: int | None) -> RunConfig:
    from harvestbench.data.suites import AK_FUJI, ak_fuji_available, ak_fuji_source

    cfg = load_config(DEMO_CONFIG)
    update: dict[str, object] = {}
    if AK_FUJI in cfg.datasets and not ak_fuji_available():
        make_console(stderr=True).print(
            f"ak-fuji-rgbd not found at {ak_fuji_source()} (HARVESTBENCH_AK_FUJI, when set, must name the "
            "dataset folder; unset, the copy packaged with harvestbench is used): the demo runs without the "
            "real scenes",
            highlight=False,
        )
        update["datasets"] = [d for d in cfg.datasets if d != AK_FUJI]
    if n_scenes is not None:
        update["limit"] = n_scenes
    if arms is not None:
        update["arms"] = [arms]
    return cfg.model_copy(update=update)


def dry_run(n_scenes: int | None, arms: int | None, out: Path, registry: Path | None = None) -> None:
    """What the demo would run, through the same checks and counts as `run --dry-run`: every
    dataset of the demo config (the real ak-fuji scenes too), token estimates and cost."""
    from harvestbench.experiments.dryrun import dry_run as plan_dry
    from harvestbench.experiments.dryrun import dry_run_lines

    console = make_console()
    cfg = demo_config(n_scenes, arms)
    choice = select_models(cfg, None, registry)
    if skipped := skipped_line(choice.skipped):
        console.print(skipped, highlight=False)
    for line in [*registry_notes(cfg, registry), *dry_run_lines(plan_dry(cfg, choice.names, registry, out))]:
        console.print(line, highlight=False, soft_wrap=True)


def run_demo(
    n_scenes: int | None, arms: int | None, out: Path, registry: Path | None = None, new: bool = False
) -> tuple[Path, int]:
    """Run the demo config into `out`, continuing the demo run already there (nothing is deleted
    or renamed; a folder holding another config's run is refused). `new`: into the first of
    `out`, `<out>-2`, ... that holds no run and no other process holds."""
    from harvestbench.report.build import CONSOLE_BY, build_report_shown, report_is_current
    from harvestbench.report.compact import load_rows
    from harvestbench.report.rows import group_records

    console = make_console()
    cfg = demo_config(n_scenes, arms)
    choice = select_models(cfg, None, registry)
    models = choice.names
    if models:
        console.print(f"models with a key set: {', '.join(models)}")
    if skipped := skipped_line(choice.skipped):
        console.print(skipped, highlight=False)
    with holding_fresh(out) if new else holding(out) as out:  # the run and its report, one writer
        if new:
            console.print(f"run folder: {out}", highlight=False, soft_wrap=True)
        summary = run_experiment(cfg, out, models, registry, argv=sys.argv, skipped=choice.skipped)
        current = report_is_current(out)
        built = None if current else build_report_shown(out)
    report = out / "report.html"
    latest = load_rows(out)
    console.print(summary_line(summary, out), highlight=False)
    if current:
        console.print(f"report up to date (records unchanged since it was built): {report}", highlight=False)
    groups = built.console_groups(out) if built is not None else group_records(latest, CONSOLE_BY)
    title = f"HarvestBench demo: {cfg.arms[0]} arms, up to {cfg.limit} scenes per dataset"
    show_table(console, groups, title)
    console.print(f"records: {out / 'records.jsonl'}   tables: {out / 'tables'}   report: {report}", highlight=False)
    if summary.failed:
        console.print(f"{summary.failed} samples got no usable reply (in no metric); rerun to retry them:")
        for line in error_summary(latest):
            console.print(f"  {line}", highlight=False)
    return report, summary.failed
