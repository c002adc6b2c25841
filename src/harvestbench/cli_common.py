"""What the `harvestbench` commands share: the one-line error, the robot options, the summary line."""

from __future__ import annotations

import errno
from typing import TYPE_CHECKING, Annotated

import typer

if TYPE_CHECKING:
    from pathlib import Path

    from harvestbench.experiments.run import RunSummary


EXIT_FAULT = 4  # a fault of the machine (no space, no permission, not a directory, a name the file
# system cannot encode, the folder held by another run) or a report that cannot be built;
# nothing finished is lost, and the same command resumes once the cause is gone

_HINTS = {
    errno.ENOSPC: "free some space, then rerun the same command to resume",
    errno.EDQUOT: "free some space, then rerun the same command to resume",
    errno.EACCES: "the folder or a file in it cannot be written (permissions, or chattr +i)",
    errno.EPERM: "the folder or a file in it cannot be written (permissions, or chattr +i)",
    errno.EROFS: "the file system is read-only",
}


def fail(message: str, code: int = 2) -> typer.Exit:
    typer.echo(echo_safe(f"error: {message}"), err=True)
    return typer.Exit(code)


def fault_line(exc: OSError | UnicodeError, where: object = None) -> str:
    """One line for a fault of the machine: the path and the cause."""
    if isinstance(exc, UnicodeError):
        return f"{where}: the file system cannot encode this name ({exc})"
    path = exc.filename if exc.filename is not None else where
    cause = exc.strerror or str(exc)
    hint = _HINTS.get(exc.errno or 0)
    return f"{path}: {cause}" + (f" ({hint})" if hint else "")


def echo_safe(text: str) -> str:
    """`text` with a path name that is not UTF-8 escaped, so printing it never fails."""
    return text.encode("utf-8", "backslashreplace").decode("utf-8")


ArmsOpt = Annotated[int, typer.Option("--arms", min=1, max=64, help="Number of arms M (in all, with --rows).")]
RowsOpt = Annotated[
    int,
    typer.Option("--rows", min=1, max=8, help="Rows of arms at several heights (docs/spec.md 3.1); divides --arms."),
]
PartitionOpt = Annotated[
    str, typer.Option("--partition", help="How the rows' Z bands split the workspace: equal_load or equal_height.")
]


def check_layout(arms: int, rows: int, partition: str) -> None:
    """--arms, --rows and --partition that make no robot: exit 2 with the reason."""
    from harvestbench.robot import PARTITIONS

    if partition not in PARTITIONS:
        raise typer.BadParameter(f"expected one of {', '.join(PARTITIONS)}", param_hint="--partition")
    if arms % rows:
        raise typer.BadParameter(
            f"{arms} arms do not make {rows} equal rows (--arms is the total)", param_hint="--rows"
        )


SpeedOpt = Annotated[float, typer.Option(min=1e-6, help="Per-axis speed, m/s.")]
AccelOpt = Annotated[float, typer.Option(min=1e-6, help="Per-axis acceleration, m/s^2.")]
DetachOpt = Annotated[float, typer.Option("--detach-time", min=0.0, help="Default detach time, s.")]
GapOpt = Annotated[float, typer.Option("--min-gap", min=0.0, help="Minimum carriage gap Delta, m.")]
PadOpt = Annotated[float, typer.Option("--padding", min=0.0, help="Workspace padding gamma, m.")]


def summary_line(summary: RunSummary, run_dir: Path) -> str:
    """What a run (or a resumed demo) did, in one line: every sample counted, the finished ones too."""
    return (f"{summary.total} samples: {summary.skipped} already done, {summary.done} done now, "
            f"{summary.failed} errors, {summary.cached} from cache -> {run_dir / 'records.jsonl'}"
            + (f"; {summary.in_flight} provider batches still in flight: rerun the same command to collect them"
               if summary.in_flight else ""))  # fmt: skip
