"""Provider batch APIs (OpenAI Files + Batches, Anthropic Message Batches, Gemini batch jobs with
inline requests): one backend file per provider on its official SDK, imported only when used;
OpenAI-compatible servers (vLLM's has no `/v1/batches`) and other providers run per call. The
run's side of a batch (the ledger in the run folder, adoption, polling, records) is
`experiments/batch_run.py`."""

from __future__ import annotations

import importlib
from typing import TYPE_CHECKING

if TYPE_CHECKING:
    from harvestbench.vlm.batches.base import BatchBackend
    from harvestbench.vlm.images import ImageLimits
    from harvestbench.vlm.registry import ModelEntry

# provider name -> (module, class) of its batch backend; a provider not here runs per call
BATCH_BACKENDS: dict[str, tuple[str, str]] = {
    "openai": ("harvestbench.vlm.batches.openai_batch", "OpenAIBatches"),
    "gemini": ("harvestbench.vlm.batches.gemini_batch", "GeminiBatches"),
    "anthropic": ("harvestbench.vlm.batches.anthropic_batch", "AnthropicBatches"),
}


def has_batches(provider: str) -> bool:
    return provider in BATCH_BACKENDS


def make_batch_backend(entry: ModelEntry, **options: object) -> BatchBackend:
    """The batch backend of a registry entry whose provider has one (`has_batches`)."""
    module, cls = BATCH_BACKENDS[entry.provider]
    backend: BatchBackend = getattr(importlib.import_module(module), cls)(entry, **options)
    return backend


def batch_limits(provider: str) -> ImageLimits:
    """The image limits of a provider's batch requests (those of its backend)."""
    module, cls = BATCH_BACKENDS[provider]
    limits: ImageLimits = getattr(importlib.import_module(module), cls).limits
    return limits
