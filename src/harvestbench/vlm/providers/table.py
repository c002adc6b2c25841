"""The provider table: every provider by name, with its adapter (one file each, imported only
when used), its key variables, what it needs, and its token-estimate rule. The registry, the
dry run and `make_provider` read it; adding a provider is one adapter file and one
`register_provider` call (here for the built-in ones)."""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

from harvestbench.table import Table
from harvestbench.vlm import estimate


@dataclass(frozen=True)
class ProviderSpec:
    module: str
    cls: str
    key_envs: tuple[str, ...]  # read in this order; a key is only sent to this provider's endpoint
    needs_key: bool
    needs_base_url: bool
    image_tokens: Callable[[int, int], int]  # estimated prompt tokens of one image (dry runs)
    local_weights: bool = False  # an in-process model: needs a weights folder (`weights` / `weights_env`)


PROVIDERS: Table[ProviderSpec] = Table("provider")


def register_provider(name: str, spec: ProviderSpec, *, replace: bool = False) -> ProviderSpec:
    """Add a provider: `provider: <name>` in `configs/models.yaml` then builds the adapter
    `spec.module:spec.cls`. A name taken is an error unless `replace`."""
    return PROVIDERS.register(name, spec, replace=replace)


for _name, _spec in (
    ("openai", ProviderSpec(
        "harvestbench.vlm.providers.openai_chat", "OpenAIProvider", ("OPENAI_API_KEY",), True, False,
        estimate.openai_image_tokens,
    )),
    # Never OPENAI_API_KEY: a local server needs no key, and a hosted one has its own.
    ("openai-compatible", ProviderSpec(
        "harvestbench.vlm.providers.openai_chat", "OpenAICompatibleProvider", ("HARVESTBENCH_OPENAI_COMPATIBLE_KEY",),
        False, True, estimate.patch_image_tokens,
    )),
    ("anthropic", ProviderSpec(
        "harvestbench.vlm.providers.anthropic_messages", "AnthropicProvider", ("ANTHROPIC_API_KEY",), True, False,
        estimate.anthropic_image_tokens,
    )),
    ("gemini", ProviderSpec(
        "harvestbench.vlm.providers.gemini", "GeminiProvider", ("GEMINI_API_KEY", "GOOGLE_API_KEY"), True, False,
        estimate.gemini_image_tokens,
    )),
    ("replay", ProviderSpec(
        "harvestbench.vlm.providers.replay", "ReplayProvider", (), False, False, estimate.no_image_tokens,
    )),
    # open weights in this process (or in Ray actors): a local folder, never a download
    ("transformers", ProviderSpec(
        "harvestbench.vlm.providers.transformers_local", "TransformersProvider", (), False, False,
        estimate.patch_image_tokens, local_weights=True,
    )),
):  # fmt: skip
    register_provider(_name, _spec)


def provider_spec(name: str) -> ProviderSpec:
    """A provider's entry; an unknown name is an error (a ValueError) listing the known ones."""
    return PROVIDERS[name]
