"""Sample executors: each takes samples and hands back one record per sample; the driver alone
writes them. `local` runs in this process; `ray` (the `ray` extra) on a Ray cluster."""

from __future__ import annotations

from harvestbench.experiments.executors.base import Emit, Executor, RunContext


def make_executor(kind: str, address: str | None = None, cpus_per_task: int | None = None) -> Executor:
    """The executor of a run config's `executor.kind`; Ray is imported only for `ray`."""
    if kind == "local":
        from harvestbench.experiments.executors.local import LocalExecutor

        return LocalExecutor()
    if kind == "ray":
        try:
            from harvestbench.experiments.executors.ray_executor import RayExecutor
        except ImportError as exc:
            raise ValueError(f"executor ray needs Ray: pip install 'harvestbench[ray]' ({exc})") from None
        return RayExecutor(address, cpus_per_task)
    raise ValueError(f"unknown executor {kind!r}; choose local or ray")


__all__ = ["Emit", "Executor", "RunContext", "make_executor"]
