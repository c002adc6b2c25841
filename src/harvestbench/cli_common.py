"""What the `harvestbench` commands share: the one-line error and the robot options."""

from __future__ import annotations

from typing import Annotated

import typer


def _fail(message: str, code: int = 2) -> typer.Exit:
    typer.echo(f"error: {message}", err=True)
    return typer.Exit(code)


ArmsOpt = Annotated[int, typer.Option("--arms", min=1, max=64, help="Number of arms M.")]
SpeedOpt = Annotated[float, typer.Option(min=1e-6, help="Per-axis speed, m/s.")]
AccelOpt = Annotated[float, typer.Option(min=1e-6, help="Per-axis acceleration, m/s^2.")]
DetachOpt = Annotated[float, typer.Option("--detach-time", min=0.0, help="Default detach time, s.")]
GapOpt = Annotated[float, typer.Option("--min-gap", min=0.0, help="Minimum carriage gap Delta, m.")]
PadOpt = Annotated[float, typer.Option("--padding", min=0.0, help="Workspace padding gamma, m.")]
