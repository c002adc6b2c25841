"""The provider table: every provider by name, with its adapter (one file each, imported only
when used), its key variables, what it needs, and its token-estimate rule. The registry, the
dry run and `make_provider` read it; adding a provider is one adapter file and one entry here."""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

from harvestbench.vlm import estimate


@dataclass(frozen=True)
class ProviderSpec:
    module: str
    cls: str
    key_envs: tuple[str, ...]  # read in this order; a key is only sent to this provider's endpoint
    needs_key: bool
    needs_base_url: bool
    image_tokens: Callable[[int, int], int]  # estimated prompt tokens of one image (dry runs)


PROVIDERS: dict[str, ProviderSpec] = {
    "openai": ProviderSpec(
        "harvestbench.vlm.providers.openai_chat", "OpenAIProvider", ("OPENAI_API_KEY",), True, False,
        estimate.openai_image_tokens,
    ),
    # Never OPENAI_API_KEY: a local server needs no key, and a hosted one has its own.
    "openai-compatible": ProviderSpec(
        "harvestbench.vlm.providers.openai_chat", "OpenAICompatibleProvider", ("HARVESTBENCH_OPENAI_COMPATIBLE_KEY",),
        False, True, estimate.patch_image_tokens,
    ),
    "anthropic": ProviderSpec(
        "harvestbench.vlm.providers.anthropic_messages", "AnthropicProvider", ("ANTHROPIC_API_KEY",), True, False,
        estimate.anthropic_image_tokens,
    ),
    "gemini": ProviderSpec(
        "harvestbench.vlm.providers.gemini", "GeminiProvider", ("GEMINI_API_KEY", "GOOGLE_API_KEY"), True, False,
        estimate.gemini_image_tokens,
    ),
    "replay": ProviderSpec(
        "harvestbench.vlm.providers.replay", "ReplayProvider", (), False, False, estimate.no_image_tokens,
    ),
}  # fmt: skip


def provider_spec(name: str) -> ProviderSpec:
    try:
        return PROVIDERS[name]
    except KeyError:
        raise ValueError(f"unknown provider {name!r}; providers: {', '.join(PROVIDERS)}") from None
