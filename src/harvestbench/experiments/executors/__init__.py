"""Sample executors: each takes samples and hands back one record per sample; the driver alone
writes them. `local` runs in this process; `ray` (the `ray` extra) on a Ray cluster."""

from __future__ import annotations

from harvestbench.experiments.executors.base import Emit, Executor, RunContext


def make_executor(kind: str, address: str | None = None, cpus_per_task: int = 1) -> Executor:
    """The executor of a run config's `executor.kind`."""
    if kind == "local":
        from harvestbench.experiments.executors.local import LocalExecutor

        return LocalExecutor()
    raise ValueError(f"unknown executor {kind!r}; choose local")


__all__ = ["Emit", "Executor", "RunContext", "make_executor"]
