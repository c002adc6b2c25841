"""Provider adapters, one file each, imported only when used; the table of them is `table.py`."""

from __future__ import annotations

import importlib
from typing import TYPE_CHECKING

from harvestbench.vlm.providers.table import PROVIDERS, ProviderSpec, provider_spec, register_provider

if TYPE_CHECKING:
    from harvestbench.vlm.providers.base import Provider
    from harvestbench.vlm.registry import ModelEntry


def make_provider(entry: ModelEntry, **options: object) -> Provider:
    """The provider for a registry entry (its SDK is imported here, not before)."""
    spec = provider_spec(entry.provider)
    provider_cls = getattr(importlib.import_module(spec.module), spec.cls)
    provider: Provider = provider_cls(entry, **options)
    return provider


__all__ = ["PROVIDERS", "ProviderSpec", "make_provider", "provider_spec", "register_provider"]
