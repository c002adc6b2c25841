"""The model registry (`configs/models.yaml`): providers, ids, parameters and prices."""

from __future__ import annotations

import os
from pathlib import Path
from typing import Any, Literal

import yaml
from pydantic import BaseModel, ConfigDict, Field, ValidationError, field_validator

from harvestbench.vlm.types import GenerationParams, MissingKeyError

DEFAULT_REGISTRY = Path(__file__).resolve().parents[1] / "configs" / "models.yaml"  # package data


class Price(BaseModel):
    model_config = ConfigDict(extra="forbid")
    input: float | None = None
    output: float | None = None
    source: str | None = None
    date: str | None = None

    def cost(self, input_tokens: int, output_tokens: int) -> float | None:
        """USD, or None when the price is unknown (never 0 for unknown)."""
        if self.input is None or self.output is None:
            return None
        return (input_tokens * self.input + output_tokens * self.output) / 1e6


class BatchDiscount(BaseModel):
    """The provider's batch discount off the list price (0.5: half price), with its source and date;
    `fraction` null when not known: a batch sample's cost is then unknown, never the list price."""

    model_config = ConfigDict(extra="forbid")
    fraction: float | None = Field(default=None, ge=0.0, le=1.0)
    source: str | None = None
    date: str | None = None

    def applied(self, price: Price) -> Price:
        """The price of a batch request (unknown where the price or the discount is)."""
        if self.fraction is None or price.input is None or price.output is None:
            return price.model_copy(update={"input": None, "output": None})
        k = 1.0 - self.fraction
        return price.model_copy(update={"input": price.input * k, "output": price.output * k})


class ModelEntry(BaseModel):
    model_config = ConfigDict(extra="forbid")
    name: str = ""
    provider: str  # a name of the provider table (vlm/providers/__init__.py)
    model_id: str
    base_url: str | None = None
    base_url_env: str | None = None  # an environment variable holding the base URL (a local server)
    api_key_env: str | None = None
    key_required: bool | None = None  # default: hosted providers need a key, openai-compatible does not
    params: dict[str, Any] = Field(default_factory=dict)
    price_per_mtok: Price = Field(default_factory=Price)
    concurrency: int = Field(default=8, ge=1, le=1024)
    response_format: Literal["free", "json_schema"] = "free"  # structured outputs (`vlm.plan_schema`)
    batch_discount: BatchDiscount = Field(default_factory=BatchDiscount)  # off the list price, batch requests
    # in-process models (`provider: transformers`): the weights folder, or the variable naming it;
    # samples per batch (default 1); the provider's options (vlm/providers/weights.py, LocalOptions)
    weights: str | None = None
    weights_env: str | None = None
    batch_size: int | None = Field(default=None, ge=1, le=4096)
    options: dict[str, Any] = Field(default_factory=dict)

    def generation(self) -> GenerationParams:
        p = dict(self.params)
        max_out = int(p.pop("max_output_tokens", 4096))
        temperature = p.pop("temperature", 0.0)
        return GenerationParams(max_out, None if temperature is None else float(temperature), p)

    @field_validator("provider")
    @classmethod
    def _known_provider(cls, v: str) -> str:
        from harvestbench.vlm.providers.table import PROVIDERS

        return PROVIDERS.known(v)

    def key_envs(self) -> tuple[str, ...]:
        from harvestbench.vlm.providers.table import provider_spec

        return (self.api_key_env,) if self.api_key_env else provider_spec(self.provider).key_envs

    @property
    def needs_key(self) -> bool:
        from harvestbench.vlm.providers.table import provider_spec

        return self.key_required if self.key_required is not None else provider_spec(self.provider).needs_key

    @property
    def needs_base_url(self) -> bool:
        from harvestbench.vlm.providers.table import provider_spec

        return provider_spec(self.provider).needs_base_url

    @property
    def needs_weights(self) -> bool:
        from harvestbench.vlm.providers.table import provider_spec

        return provider_spec(self.provider).local_weights

    def weights_dir(self) -> str | None:
        """The weights folder: `weights`, else the variable named by `weights_env` (unset: none)."""
        return self.weights or (os.environ.get(self.weights_env) if self.weights_env else None)

    def api_key(self, required: bool | None = None) -> str | None:
        """The key from the environment; a missing required key names its variable."""
        for var in self.key_envs():
            value = os.environ.get(var)
            if value:
                return value
        if self.needs_key if required is None else required:
            raise MissingKeyError(f"{self.name}: set {' or '.join(self.key_envs())} to call {self.provider}")
        return None

    def has_key(self) -> bool:
        return any(os.environ.get(v) for v in self.key_envs())

    def with_base_url(self, override: str | None = None) -> ModelEntry:
        """This entry with its base URL resolved: `override` (a flag or the run config), else the
        registry's `base_url`, else the variable named by `base_url_env` (unset: none)."""
        url = override or self.base_url or (os.environ.get(self.base_url_env) if self.base_url_env else None)
        return self if url == self.base_url else self.model_copy(update={"base_url": url or None})

    def unavailable(self) -> str | None:
        """Why this (resolved) entry cannot be called now, or None when it can."""
        if self.needs_key and not self.has_key():
            return f"no key ({' or '.join(self.key_envs())} unset)"
        if self.needs_base_url and not self.base_url:
            hint = f"{self.base_url_env} unset" if self.base_url_env else "no base_url in the registry"
            return f"no base URL ({hint}; give --base-url or base_url in the run config)"
        if self.needs_weights:
            from harvestbench.vlm.providers.weights import folder_problem, local_options

            try:
                local_options(self.options, self.name)  # options that cannot load (a device map without accelerate)
            except ValueError as exc:
                return str(exc).removeprefix(f"{self.name}: ")
            return folder_problem(self.weights_dir(), self.weights_env)
        return None


REGISTRY_ENV = "HARVESTBENCH_REGISTRY"  # a user's registry file, merged over the shipped one


def read_registry(path: Path) -> dict[str, ModelEntry]:
    """The entries of one registry file."""
    try:
        data = yaml.safe_load(path.read_text(encoding="utf-8")) or {}
    except (OSError, yaml.YAMLError) as exc:
        raise ValueError(f"{path}: cannot read the model registry ({exc})") from exc
    if not isinstance(data, dict):
        raise ValueError(f"{path}: a model registry is a mapping with `models:`")
    out = {}
    for name, entry in (data.get("models") or {}).items():
        try:
            out[name] = ModelEntry.model_validate({**entry, "name": name})
        except ValidationError as exc:
            raise ValueError(f"{path}: models.{name}: {exc.errors()[0]['loc']}: {exc.errors()[0]['msg']}") from None
    return out


def registry_files(*paths: Path | str | None) -> list[Path]:
    """The user's registry files, in the order they are merged: `$HARVESTBENCH_REGISTRY`, then
    `paths` (a run config's `registry:`, then `--registry`); the shipped file itself is left out."""
    env = os.environ.get(REGISTRY_ENV)
    given = [Path(p) for p in ([env] if env else []) + [p for p in paths if p]]
    return [p for p in given if p.resolve() != DEFAULT_REGISTRY]


def merged_registry(*paths: Path | str | None) -> tuple[dict[str, ModelEntry], list[tuple[str, Path]]]:
    """The shipped registry with the user's files (`registry_files`) merged over it, and the
    entries a user's file replaced (name, file): of one name, the last file's entry wins."""
    out = read_registry(DEFAULT_REGISTRY)
    replaced = []
    for path in registry_files(*paths):
        for name, entry in read_registry(path).items():
            if name in out:
                replaced.append((name, path))
            out[name] = entry
    return out, replaced


def load_registry(*paths: Path | str | None) -> dict[str, ModelEntry]:
    """The models a command sees: the shipped registry, with `$HARVESTBENCH_REGISTRY` and `paths`
    merged over it (`merged_registry`)."""
    return merged_registry(*paths)[0]


def resolve_model(name: str, registry: dict[str, ModelEntry] | None = None, base_url: str | None = None) -> ModelEntry:
    """A registry name, or `openai-compatible:<model-id>`, with its base URL resolved
    (`base_url` overrides the registry's; see `ModelEntry.with_base_url`)."""
    if name.startswith("openai-compatible:"):
        model_id = name.split(":", 1)[1]
        if not model_id:
            raise KeyError(f"{name!r}: give the server's model id after 'openai-compatible:'")
        entry = ModelEntry(name=name, provider="openai-compatible", model_id=model_id)
    else:
        reg = registry if registry is not None else load_registry()
        if name not in reg:
            raise KeyError(f"unknown model {name!r}; registry models: {', '.join(reg)} (or openai-compatible:<id>)")
        entry = reg[name]
    return entry.with_base_url(base_url)
