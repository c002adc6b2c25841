"""The executor interface."""

from __future__ import annotations

from abc import ABC, abstractmethod
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING

from harvestbench.data.samples import Sample
from harvestbench.records import Record

if TYPE_CHECKING:
    from harvestbench.experiments.config import RunConfig
    from harvestbench.vlm.registry import ModelEntry

Emit = Callable[[Record], None]


@dataclass
class RunContext:
    """What every sample of a run needs besides itself."""

    cfg: RunConfig
    entries: dict[str, ModelEntry] = field(default_factory=dict)  # model name -> resolved entry
    use_cache: bool = True
    cache_path: Path | None = None  # the response cache; default: $HARVESTBENCH_CACHE/responses.sqlite


class Executor(ABC):
    """Runs samples and hands each one's record to `emit`, in the caller's thread, once per
    sample and never raising for a sample's fault (that is an `error` record)."""

    name: str = "base"

    @abstractmethod
    def run(self, samples: Sequence[Sample], ctx: RunContext, emit: Emit) -> None: ...

    def describe(self) -> str:
        """A line for the console: where the samples run."""
        return self.name

    def status(self) -> str:
        """What the progress bar shows beside the totals while samples run (e.g. per node)."""
        return ""
