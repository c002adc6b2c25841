"""Provider adapters, one file each, imported only when used."""

from __future__ import annotations

import importlib
from typing import TYPE_CHECKING

if TYPE_CHECKING:
    from harvestbench.vlm.providers.base import Provider
    from harvestbench.vlm.registry import ModelEntry

_MODULES = {
    "openai": ("harvestbench.vlm.providers.openai_chat", "OpenAIProvider"),
    "openai-compatible": ("harvestbench.vlm.providers.openai_chat", "OpenAICompatibleProvider"),
    "anthropic": ("harvestbench.vlm.providers.anthropic_messages", "AnthropicProvider"),
    "gemini": ("harvestbench.vlm.providers.gemini", "GeminiProvider"),
    "replay": ("harvestbench.vlm.providers.replay", "ReplayProvider"),
}


def make_provider(entry: ModelEntry, **options: object) -> Provider:
    """The provider for a registry entry (its SDK is imported here, not before)."""
    module, cls = _MODULES[entry.provider]
    provider_cls = getattr(importlib.import_module(module), cls)
    provider: Provider = provider_cls(entry, **options)
    return provider
