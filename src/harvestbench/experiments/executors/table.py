"""The executor table: every executor kind by name (a run config's `executor.kind`), with how to
build it from `executor.address` and `cpus_per_task`. Ray is imported only when a run uses it."""

from __future__ import annotations

from collections.abc import Callable

from harvestbench.experiments.executors.base import Executor
from harvestbench.table import Table

MakeExecutor = Callable[[str | None, int | None], Executor]  # (address, cpus_per_task) -> executor


def _local(address: str | None, cpus_per_task: int | None) -> Executor:
    from harvestbench.experiments.executors.local import LocalExecutor

    return LocalExecutor()


def _ray(address: str | None, cpus_per_task: int | None) -> Executor:
    try:
        from harvestbench.experiments.executors.ray_executor import RayExecutor
    except ImportError as exc:
        raise ValueError(f"executor ray needs Ray: pip install 'harvestbench[ray]' ({exc})") from None
    return RayExecutor(address, cpus_per_task)


EXECUTORS: Table[MakeExecutor] = Table("executor")


def register_executor(kind: str, make: MakeExecutor, *, replace: bool = False) -> MakeExecutor:
    """Add an executor kind (`executor: {kind: <kind>}` in a run config, `--executor <kind>`);
    `make(address, cpus_per_task)` builds it. A name taken is an error unless `replace`."""
    return EXECUTORS.register(kind, make, replace=replace)


register_executor("local", _local)
register_executor("ray", _ray)
