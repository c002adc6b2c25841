"""The console every command prints through: on a terminal, rich at the terminal's width; elsewhere
(a log file, CI), lines whole, never wrapped at 80 columns or cut with an ellipsis."""

from __future__ import annotations

from rich.console import Console

LOG_WIDTH = 100_000  # not on a terminal: no line is wrapped or cut


def console(stderr: bool = False) -> Console:
    out = Console(stderr=stderr)
    return out if out.is_terminal else Console(stderr=stderr, width=LOG_WIDTH, soft_wrap=True)
