"""Which models a run calls: registry entries with keys and base URLs resolved."""

from __future__ import annotations

from collections.abc import Iterable
from dataclasses import dataclass
from pathlib import Path

from harvestbench.experiments.config import ConfigError, RunConfig
from harvestbench.vlm.registry import ModelEntry


@dataclass(frozen=True)
class ModelChoice:
    """The models a run calls, and the ones `models: keyed` left out with the reason."""

    names: list[str]
    skipped: list[tuple[str, str]]


def select_models(
    cfg: RunConfig, override: list[str] | None, registry: Path | None, base_url: str | None = None
) -> ModelChoice:
    """The run's models: the config's list (or `override`), or with `keyed` every registry model
    that can be called now (its key set; for an OpenAI-compatible model, a base URL given)."""
    from harvestbench.vlm.registry import load_registry

    reg = load_registry(cfg.registry, registry)
    names = override if override is not None else cfg.models
    if names != "keyed":
        return ModelChoice(list(names), [])
    chosen, skipped = [], []
    for entry in reg.values():
        why = entry.with_base_url(_base_url_for(entry.provider, cfg, base_url)).unavailable()
        if why is None:
            chosen.append(entry.name)
        else:
            skipped.append((entry.name, why))
    return ModelChoice(chosen, skipped)


def skipped_line(skipped: list[tuple[str, str]]) -> str | None:
    """One line naming the models `keyed` left out and why (None when none was)."""
    if not skipped:
        return None
    return "models skipped: " + "; ".join(f"{name} ({why})" for name, why in skipped)


def registry_notes(cfg: RunConfig, registry: Path | None) -> list[str]:
    """A line for each shipped entry that a user's registry file replaces (the dry run says so)."""
    from harvestbench.vlm.registry import merged_registry

    _, replaced = merged_registry(cfg.registry, registry)
    return [f"registry: {name}: the entry in {path} replaces the shipped one" for name, path in replaced]


def _base_url_for(provider: str, cfg: RunConfig, override: str | None) -> str | None:
    """A run-wide base URL (`--base-url`, else the config's `base_url`) applies to OpenAI-compatible
    models only, so a hosted provider's key never goes to another server."""
    return (override or cfg.base_url) if provider == "openai-compatible" else None


def resolve_entries(
    cfg: RunConfig,
    names: list[str],
    registry: Path | None,
    base_url: str | None = None,
    unavailable: dict[str, str] | None = None,
) -> list[ModelEntry]:
    """The registry entries of `names`, base URLs resolved; unknown models, missing keys and
    OpenAI-compatible models without a base URL are one ConfigError before anything runs. Given
    `unavailable` (a dry run, which prices a study before its keys exist), a model that cannot be
    called now is kept, with the reason put there instead."""
    from harvestbench.vlm.registry import load_registry, resolve_model

    reg = load_registry(cfg.registry, registry)
    out, problems = [], []
    for name in names:
        try:
            entry = resolve_model(name, reg)
        except KeyError as exc:
            problems.append(str(exc).strip("'\""))
            continue
        entry = entry.with_base_url(_base_url_for(entry.provider, cfg, base_url))
        why = entry.unavailable()
        if why is not None and unavailable is not None:
            unavailable[name] = why
        elif why is not None:
            problems.append(f"{name}: {why} (or leave the model out with --models)")
        out.append(entry)
    if problems:
        raise ConfigError("\n".join(problems))
    return out


def entry_formats(entries: Iterable[ModelEntry]) -> dict[str, str]:
    """Each model's response format as its registry entry sets it (a run config's own beats it)."""
    return {e.name: e.response_format for e in entries}
