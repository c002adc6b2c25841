"""Sample executors: each takes samples and hands back one record per sample; the driver alone
writes them. `local` runs in this process; `ray` (the `ray` extra) on a Ray cluster."""

from __future__ import annotations

from harvestbench.experiments.executors.base import Emit, Executor, RunContext


def make_executor(kind: str, address: str | None = None, cpus_per_task: int | None = None) -> Executor:
    """The executor of a run config's `executor.kind` (the executor table, `executors.table`)."""
    from harvestbench.experiments.executors.table import EXECUTORS

    return EXECUTORS[kind](address, cpus_per_task)


__all__ = ["Emit", "Executor", "RunContext", "make_executor"]
