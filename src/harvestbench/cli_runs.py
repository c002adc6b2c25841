"""The experiment commands: `run`, `report`, `rescore`, `demo` (registered by `cli.py`)."""

from __future__ import annotations

import sys
from pathlib import Path
from typing import TYPE_CHECKING, Annotated

import typer

from harvestbench.cli_common import EXIT_FAULT, echo_safe, fail, fault_line, summary_line
from harvestbench.scene import SceneError

if TYPE_CHECKING:
    from harvestbench.experiments.config import RunConfig
    from harvestbench.experiments.run import RunSummary
    from harvestbench.report.rows import Group


def run_cmd(
    config: Annotated[Path, typer.Argument(help="Experiment config (configs/*.yaml).")],
    out: Annotated[Path | None, typer.Option(help="Run directory (default runs/<config name>).")] = None,
    models: Annotated[
        str | None, typer.Option(help="Comma-separated models, overriding the config ('' for none).")
    ] = None,
    limit: Annotated[int | None, typer.Option(min=1, help="Scenes per dataset, overriding the config.")] = None,
    dry_run: Annotated[bool, typer.Option("--dry-run", help="Check and list the samples; call nothing.")] = False,
    no_cache: Annotated[bool, typer.Option("--no-cache", help="Always call the models.")] = False,
    registry: Annotated[Path | None, typer.Option(help="Model registry YAML, merged over the shipped one.")] = None,
    base_url: Annotated[
        str | None, typer.Option("--base-url", help="Base URL for OpenAI-compatible models (overrides the config).")
    ] = None,
    timeout: Annotated[
        float | None, typer.Option("--timeout", min=0.1, help="Wall-clock deadline per model call, s (config).")
    ] = None,
    report: Annotated[bool, typer.Option(help="Build the report when the run ends.")] = True,
    new: Annotated[
        bool, typer.Option("--new", help="Start a fresh folder beside an existing run (<dir>-2, ...).")
    ] = False,
    executor: Annotated[
        str | None, typer.Option("--executor", help="Where samples run: local or ray (overrides the config).")
    ] = None,
    address: Annotated[
        str | None, typer.Option("--address", help="Ray cluster address, or 'auto' (overrides the config).")
    ] = None,
    wait: Annotated[bool, typer.Option("--wait", help="Wait for another run that holds the folder.")] = False,
    batch: Annotated[bool, typer.Option("--batch", help="Use provider batch APIs (config: batch).")] = False,
    no_lock: Annotated[
        bool, typer.Option("--no-lock", help="Run without the folder lock (a file system that cannot lock).")
    ] = False,
) -> None:
    """Run an experiment; resumes a run directory where it stopped (error samples are retried).

    Exit status: 0 every sample done; 2 a usage or config error (nothing run); 3 some samples got
    no usable reply (their records say why; rerun to retry them) or wait in provider batches
    still in flight (rerun to collect them); 4 a fault of the machine (no
    space, no permission, not a directory, a name the file system cannot encode, the folder held
    by another run) or a report that cannot be built: nothing finished is lost, the same command
    resumes once the cause is gone; 130 interrupted."""
    from harvestbench.experiments import config as xcfg
    from harvestbench.experiments import models as xmodels
    from harvestbench.experiments.folder_lock import holding, holding_fresh
    from harvestbench.experiments.run import check_run, run_experiment
    from harvestbench.records import RECORDS

    run_dir = out or Path("runs") / config.stem
    try:
        cfg = _run_config(config, limit, timeout, executor, address, batch)
        override = None if models is None else [m.strip() for m in models.split(",") if m.strip()]
        choice = xmodels.select_models(cfg, override, registry, base_url)
        if skipped := xmodels.skipped_line(choice.skipped):
            typer.echo(skipped, err=True)
        run_dir = out or Path("runs") / cfg.name
        if dry_run:
            return _print_dry_run(cfg, choice.names, registry, xcfg.fresh_dir(run_dir) if new else run_dir, base_url)
        samples = check_run(cfg, None if new else run_dir, choice.names, registry, base_url)  # nothing written yet
        held = holding_fresh(run_dir, lock=not no_lock) if new else holding(run_dir, wait, lock=not no_lock)
        with held as run_dir:
            if new:
                typer.echo(echo_safe(f"run folder: {run_dir}"), err=True)
            summary = run_experiment(cfg, run_dir, choice.names, registry, use_cache=not no_cache, argv=sys.argv,
                                     base_url=base_url, skipped=choice.skipped, samples=samples)  # fmt: skip
            _after_run(run_dir, cfg.name, summary, report)
    except KeyboardInterrupt:
        typer.echo(
            echo_safe(f"interrupted: finished samples are kept in {run_dir / RECORDS}; rerun to resume"), err=True
        )
        raise typer.Exit(130) from None
    except (OSError, UnicodeError) as exc:  # before ValueError: a UnicodeError is one
        raise fail(fault_line(exc, run_dir), EXIT_FAULT) from None
    except (ValueError, SceneError, KeyError) as exc:  # ConfigError is a ValueError
        raise fail(str(exc).strip("'\"")) from None


def _print_dry_run(
    cfg: RunConfig, models: list[str], registry: Path | None, run_dir: Path, base_url: str | None
) -> None:
    """`run --dry-run`: what the user's registry replaces, then the samples, estimates and batches."""
    from harvestbench.experiments import models as xmodels
    from harvestbench.experiments.dryrun import dry_run, dry_run_lines

    for line in [
        *xmodels.registry_notes(cfg, registry),
        *dry_run_lines(dry_run(cfg, models, registry, run_dir, base_url)),
    ]:
        typer.echo(line)


def _run_config(
    config: Path, limit: int | None, timeout: float | None, executor: str | None, address: str | None,
    batch: bool = False,
) -> RunConfig:  # fmt: skip
    """The config file with the command line's overrides."""
    from harvestbench.experiments import config as xcfg

    cfg = xcfg.load_config(xcfg.shipped_config(config))
    update: dict[str, object] = {}
    if limit is not None:
        update["limit"] = limit
    if timeout is not None:
        update["timeout_s"] = timeout
    if batch and cfg.batch is False:
        update["batch"] = True
    if executor is not None or address is not None:
        where = {"kind": executor or cfg.executor.kind, "address": address or cfg.executor.address}
        update["executor"] = xcfg.ExecutorConfig.model_validate({**cfg.executor.model_dump(), **where})
    return cfg.model_copy(update=update)


def _after_run(run_dir: Path, title: str, summary: RunSummary, report: bool) -> None:
    """The run's summary line, its report and table, and the error summary with exit status 3
    (4 when the report cannot be built: the reason is said, the old report is left whole)."""
    from harvestbench.experiments.config import EXIT_ERRORS
    from harvestbench.records import error_summary, latest_by_key, read_records

    typer.echo(echo_safe(summary_line(summary, run_dir)))
    report_failed = report and not _report_after_run(run_dir, title)
    if summary.failed:
        latest = list(latest_by_key(read_records(run_dir)).values())
        typer.echo(f"{summary.failed} samples got no usable reply (not scored, in no metric):", err=True)
        for line in error_summary(latest):
            typer.echo(f"  {line}", err=True)
        typer.echo("rerun the same command to retry exactly these samples", err=True)
    if report_failed:
        raise typer.Exit(EXIT_FAULT)
    if summary.failed or summary.in_flight:  # in flight: collected by the next run of the same command
        raise typer.Exit(EXIT_ERRORS)


UP_TO_DATE = "report up to date (records unchanged since it was built): {}"


def _report_after_run(run_dir: Path, title: str) -> bool:
    """Build the run's report unless it is up to date (its stamp matches: a rerun that ran
    nothing: then only a line says so), else print the run's table and where the report is;
    False when it cannot be built."""
    from harvestbench.report.build import build_report_shown, report_is_current

    try:
        if report_is_current(run_dir):
            typer.echo(echo_safe(UP_TO_DATE.format(run_dir / "report.html")))
            return True
        built = build_report_shown(run_dir)
    except (OSError, UnicodeError) as exc:
        typer.echo(echo_safe(f"error: the report could not be built: {fault_line(exc, run_dir)}"), err=True)
        return False
    except (ValueError, SceneError) as exc:
        typer.echo(echo_safe(f"error: the report could not be built: {exc}"), err=True)
        return False
    _print_table(built.console_groups(run_dir), title)
    typer.echo(echo_safe(f"tables: {run_dir / 'tables'} (Markdown, LaTeX, CSV)   report: {built.path}"))
    return True


def _print_table(groups: list[Group], title: str) -> None:
    """The run's main table (the report's rows), fitted to a terminal, whole in a log."""
    from harvestbench.console import console
    from harvestbench.report.tables import show_table

    show_table(console(), groups, title)


def report_cmd(
    run_dir: Annotated[Path, typer.Argument(help="A run directory.")],
    if_stale: Annotated[
        bool, typer.Option("--if-stale", help="Leave an up-to-date report as it is (its stamp matches the records).")
    ] = False,
) -> None:
    """Rebuild every table, figure and report.html from the run's records alone (always, unless
    --if-stale)."""
    from harvestbench.report.build import build_report_shown, report_is_current

    if not (run_dir / "records.jsonl").is_file():
        raise fail(f"{run_dir}: not a run folder (no records.jsonl)")
    try:
        if if_stale and report_is_current(run_dir):
            typer.echo(echo_safe(UP_TO_DATE.format(run_dir / "report.html")))
            return
        path = build_report_shown(run_dir).path
    except (OSError, UnicodeError) as exc:
        raise fail(fault_line(exc, run_dir), EXIT_FAULT) from None
    except (ValueError, SceneError) as exc:
        raise fail(str(exc)) from None
    typer.echo(echo_safe(f"report: {path}"))
    from harvestbench.vlm.batches.ledger import in_flight_line

    if (flying := in_flight_line(run_dir)) is not None:
        typer.echo(flying)


def rescore_cmd(
    run_dir: Annotated[Path, typer.Argument(help="A run directory.")],
    wait: Annotated[bool, typer.Option("--wait", help="Wait for a run that holds the folder.")] = False,
    no_lock: Annotated[bool, typer.Option("--no-lock", help="Rescore without the folder lock.")] = False,
) -> None:
    """Re-score saved replies and plans with the current scorer, offline (no model call); refused
    (exit 4) while a run holds the folder, unless --wait."""
    from harvestbench.experiments.folder_lock import holding
    from harvestbench.experiments.rescore import rescore_run
    from harvestbench.records import RECORDS

    if not (run_dir / RECORDS).is_file():
        raise fail(f"{run_dir}: not a run folder (no {RECORDS})")
    try:
        with holding(run_dir, wait, lock=not no_lock):
            n, changed = rescore_run(run_dir)
    except (OSError, UnicodeError) as exc:
        raise fail(fault_line(exc, run_dir), EXIT_FAULT) from None
    except (SceneError, ValueError) as exc:
        raise fail(str(exc)) from None
    if n == 0:
        raise fail(f"{run_dir / RECORDS}: no records to rescore")
    typer.echo(f"rescored {n} records; {changed} changed")


def demo(
    scenes: Annotated[int | None, typer.Option(min=1, max=60, help="Scenes per dataset (default: demo.yaml).")] = None,
    arms: Annotated[int | None, typer.Option("--arms", min=1, max=64, help="Number of arms (default 3).")] = None,
    out: Annotated[Path, typer.Option(help="Run directory.")] = Path("runs/demo"),
    dry_run: Annotated[bool, typer.Option("--dry-run", help="List what would be sent to models; call none.")] = False,
    registry: Annotated[Path | None, typer.Option(help="Model registry YAML, merged over the shipped one.")] = None,
    new: Annotated[
        bool, typer.Option("--new", help="Start a fresh folder beside an existing demo run (<out>-2, ...).")
    ] = False,
) -> None:
    """configs/demo.yaml: the rows that need no key, plus every registry model whose key is set.

    Running it again continues the same folder (nothing finished is run again); a demo with other
    options (--arms) into a folder that holds another run is refused unless --new or --out."""
    from harvestbench.demo import dry_run as list_requests
    from harvestbench.demo import run_demo

    if dry_run:
        try:
            list_requests(scenes, arms, out, registry)
        except (ValueError, SceneError) as exc:
            raise fail(str(exc)) from None
        return
    from harvestbench.experiments.config import EXIT_ERRORS

    try:
        _, errors = run_demo(scenes, arms, out, registry=registry, new=new)
    except (OSError, UnicodeError) as exc:
        raise fail(fault_line(exc, out), EXIT_FAULT) from None
    except (ValueError, SceneError) as exc:
        raise fail(str(exc)) from None
    if errors:
        raise typer.Exit(EXIT_ERRORS)


def env_cmd(
    as_json: Annotated[bool, typer.Option("--json", help="Print the facts as JSON.")] = False,
) -> None:
    """What this installation runs on, for a bug report: Python, platform, git revision, the lock
    and whether the installed set matches it, and every installed distribution."""
    import json

    from harvestbench.environment import environment, format_environment

    env = environment()
    typer.echo(json.dumps(env, indent=1) if as_json else format_environment(env))
