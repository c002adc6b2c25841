"""Provider batch APIs (OpenAI Files + Batches, Anthropic Message Batches, Gemini batch jobs with
inline requests): one backend file per provider on its official SDK, imported only when used.
An OpenAI-compatible server gets OpenAI's Files + Batches where it offers them, which a probe
asks once per base URL and key (`probe.py`; vLLM's server has no `/v1/batches`); other providers run
per call. The run's side of a batch (the ledger in the run folder, adoption, polling, records)
is `experiments/batch_run.py`."""

from __future__ import annotations

import importlib
from collections.abc import Iterable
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
    "openai-compatible": ("harvestbench.vlm.batches.openai_batch", "OpenAICompatibleBatches"),
}
PROBED = frozenset({"openai-compatible"})  # a batch API only where the server answers the probe


def has_batches(provider: str) -> bool:
    """Whether a provider's samples may go through a batch backend (for those in `PROBED`: where
    the probe finds the server's batch API)."""
    return provider in BATCH_BACKENDS


def per_call_reasons(entries: Iterable[ModelEntry], probe: bool = True) -> dict[str, str]:
    """With batches on: the models that run per call, each with why (no batch API for its
    provider; its OpenAI-compatible server does not answer the batch list, probed once per base
    URL). `probe` False: a probed provider's models are taken as having batches, unasked."""
    entries = list(entries)
    out = {e.name: f"no batch API for provider {e.provider} here: per-call requests"
           for e in entries if not has_batches(e.provider)}  # fmt: skip
    probed = [e for e in entries if e.provider in PROBED]
    if probe and probed:
        from harvestbench.vlm.batches.probe import probe_servers

        for name, why in probe_servers(probed).items():
            if why is not None:
                out[name] = f"{why}: per-call requests"
    return out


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
