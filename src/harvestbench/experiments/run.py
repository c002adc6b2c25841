"""The driver of a run: resume rules, the executor, progress, and the only writer of records.

A run directory holds `config.yaml` (resolved), `provenance.json`, `invocations.jsonl`,
`records.jsonl` and the outputs `report` rebuilds from the records alone. A killed run resumes:
samples whose latest record is `done` are never run (nor a model called) again; `error` ones
are retried; a torn last line is dropped.
"""

from __future__ import annotations

import sys
from collections import Counter
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from harvestbench.data.samples import Sample, samples_of
from harvestbench.experiments.batch_run import BatchRun, split_batched
from harvestbench.experiments.config import RunConfig, check_resumable
from harvestbench.experiments.executors import Executor, RunContext, make_executor
from harvestbench.experiments.folder_lock import holding
from harvestbench.experiments.models import entry_formats, resolve_entries
from harvestbench.experiments.provenance import write_run_files
from harvestbench.records import RECORDS, Record, RecordWriter, finished_keys


@dataclass
class RunSummary:
    total: int
    skipped: int
    done: int
    errors: Counter[str]
    cached: int
    in_flight: int = 0  # provider batches still in flight when the run stopped waiting (batch_run.py)

    @property
    def failed(self) -> int:
        return sum(self.errors.values())


class _Tally:
    """Running totals for the progress line."""

    def __init__(self) -> None:
        self.tokens = 0
        self.tokens_unknown = False
        self.cost = 0.0
        self.cost_unknown = False

    def add(self, rec: Record) -> None:
        if rec.sample.kind != "model" or rec.status != "done":
            return
        total = rec.usage.total_tokens if rec.usage else None
        if total is None:
            self.tokens_unknown = True
        else:
            self.tokens += int(total)
        if rec.cost_usd is None:
            self.cost_unknown = True
        else:
            self.cost += rec.cost_usd

    def text(self) -> tuple[str, str]:
        return (
            f"{self.tokens}" + ("+unknown" if self.tokens_unknown else ""),
            f"${self.cost:.2f}" + ("+unknown" if self.cost_unknown else ""),
        )


def run_experiment(
    cfg: RunConfig,
    run_dir: Path,
    models: list[str],
    registry: Path | None = None,
    use_cache: bool = True,
    argv: list[str] | None = None,
    base_url: str | None = None,
    executor: Executor | None = None,
    skipped: list[tuple[str, str]] | None = None,
    samples: list[Sample] | None = None,
) -> RunSummary:
    """Run every sample not yet done in `run_dir`; append a record as each finishes. `skipped`
    (models `keyed` left out, with the reason) is written to the run's invocation log. The folder
    is held (`folder_lock`) for the run, unless the caller holds it already. `samples`: what
    `check_run` returned for these arguments, when the caller has checked them already."""
    if samples is None:
        samples = check_run(cfg, run_dir, models, registry, base_url)  # a config error creates nothing
    with holding(run_dir):
        return _run_held(cfg, run_dir, models, registry, use_cache, argv, base_url, executor, skipped, samples)


def check_run(
    cfg: RunConfig, run_dir: Path | None, models: list[str], registry: Path | None, base_url: str | None
) -> list[Sample]:
    """The config errors `run_experiment` would raise, raised before anything is written
    (`run_dir` None: a fresh folder, nothing to resume); the run's samples."""
    if run_dir is not None:
        check_resumable(cfg, run_dir)
    cfg.check_pipelines()
    entries = resolve_entries(cfg, models, registry, base_url)
    return samples_of(cfg, models, entry_formats(entries))


def _run_held(
    cfg: RunConfig,
    run_dir: Path,
    models: list[str],
    registry: Path | None,
    use_cache: bool,
    argv: list[str] | None,
    base_url: str | None,
    executor: Executor | None,
    skipped: list[tuple[str, str]] | None,
    samples: list[Sample],
) -> RunSummary:
    check_resumable(cfg, run_dir)  # again: the folder may have changed before it was held
    entries = resolve_entries(cfg, models, registry, base_url)
    write_run_files(cfg, run_dir, argv or sys.argv, models, skipped)
    done = finished_keys(run_dir)
    todo = [s for s in samples if s.key not in done]
    summary = RunSummary(len(samples), len(samples) - len(todo), 0, Counter(), 0)
    executor = executor or make_executor(cfg.executor.kind, cfg.executor.address, cfg.executor.cpus_per_task)
    ctx = RunContext(cfg, {e.name: e for e in entries}, use_cache)
    tally = _Tally()
    writer = RecordWriter(run_dir / RECORDS)
    batched, todo, per_call = split_batched(todo, cfg, ctx.entries, run_dir)
    _notices([f"{name}: {why}" for name, why in sorted(per_call.items())])
    progress = _progress(cfg.name, executor, len(todo) + len(batched))
    batch_line = [""]
    try:
        with progress as update:

            def counted(rec: Record, status: str) -> None:  # once the record is on disk (the writer's thread)
                if rec.status == "error":
                    summary.errors[rec.error_kind or "unknown"] += 1
                else:
                    summary.done += 1
                summary.cached += rec.cached
                tally.add(rec)
                tokens, cost = tally.text()
                update(done=summary.done, errors=summary.failed, cached=summary.cached, tokens=tokens, cost=cost,
                       status=" ".join(t for t in (status, batch_line[0]) if t))  # fmt: skip

            def batch_status(line: str) -> None:  # the batches' progress (the status field; a log line off a terminal)
                if line != batch_line[0]:
                    batch_line[0] = line
                    progress.log(line)

            def emit(rec: Record) -> None:
                rec, line = _strict(rec)
                status = executor.status()  # read on the executor's thread
                writer.write(line, lambda: counted(rec, status))

            try:
                batches = BatchRun(batched, ctx, emit, run_dir, batch_status, list(per_call)) if batched else None
                if batches is not None:
                    todo += batches.submit()  # adopting what a killed run left first; then the per-call samples run
                executor.run(todo, ctx, emit)
                if batches is not None:
                    summary.in_flight = batches.collect()
            finally:
                writer.close()  # every queued record on disk and counted before the summary
    finally:
        writer.close()
    return summary


def _strict(rec: Record) -> tuple[Record, str]:
    """The record and its line, or, if it cannot be strict JSON (a non-finite number), an error
    record that says so: a run never stops on one sample's record."""
    try:
        return rec, rec.to_line()
    except ValueError as exc:
        reason = f"record is not strict JSON: {exc}"
        update = {"status": "error", "error_kind": "internal", "error": reason, "metrics": None}
        err = rec.model_copy(update={**update, "metrics_depth_lifted": None})
        return err, err.to_line()


def _notices(lines: list[str]) -> None:
    """One line each on stderr before the progress starts (the models that run per call with batches on)."""
    from harvestbench.console import console

    out = console(stderr=True)
    for line in lines:
        out.print(line, soft_wrap=True, markup=False, highlight=False)


class _progress:
    """A rich progress bar on stderr: samples done, errors, cache hits, tokens, cost, and the
    executor's own status (Ray: running tasks and per-node counts)."""

    def __init__(self, name: str, executor: Executor, total: int) -> None:
        from rich.progress import (
            BarColumn,
            MofNCompleteColumn,
            Progress,
            TextColumn,
            TimeElapsedColumn,
            TimeRemainingColumn,
        )

        from harvestbench.console import console

        cols = (
            TextColumn("{task.description}"), BarColumn(), MofNCompleteColumn(),
            TextColumn("done {task.fields[done]} errors {task.fields[errors]} cached {task.fields[cached]} "
                       "tokens {task.fields[tokens]} cost {task.fields[cost]} {task.fields[status]}"),
            TimeElapsedColumn(), TimeRemainingColumn(),
        )  # fmt: skip
        # not on a terminal (a log, CI): the final state, one whole line, never cut to 80 columns
        self.progress = Progress(*cols, console=console(stderr=True), transient=False)
        self.description = f"{name} [{executor.describe()}]"
        self.total = total

    def __enter__(self) -> Any:
        self.progress.__enter__()
        task = self.progress.add_task(
            self.description, total=self.total, done=0, errors=0, cached=0, tokens=0, cost="$0.00", status=""
        )

        def update(**fields: Any) -> None:
            self.progress.update(task, advance=1, **fields)

        self.task = task
        return update

    def log(self, line: str) -> None:
        """A status line: in the bar's status field on a terminal, else one log line on stderr."""
        if self.progress.console.is_terminal:
            self.progress.update(self.task, status=line)
        elif line:
            self.progress.console.print(line, soft_wrap=True)

    def __exit__(self, *exc: object) -> None:
        self.progress.__exit__(*exc)  # type: ignore[arg-type]
