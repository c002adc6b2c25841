"""A run folder's files beside its records (`records.jsonl`, read and written by `records.py`), read
and written in one place: `config.yaml` (the resolved run config), `provenance.json` (what the run
ran on) and `invocations.jsonl` (one line per command that ran in the folder). `RunDir` is what `run`,
`rescore`, `report` and the demo use; nothing else opens these files. Older folders that lack a
file or a field read as unknown (None), never as a guess."""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path

from pydantic import BaseModel, ConfigDict, Field, JsonValue, ValidationError

from harvestbench.records import RECORDS

CONFIG = "config.yaml"
PROVENANCE = "provenance.json"
INVOCATIONS = "invocations.jsonl"


class _Open(BaseModel):
    model_config = ConfigDict(extra="allow")
    __pydantic_extra__: dict[str, JsonValue] = Field(init=False)


class Provenance(_Open):
    """`provenance.json` (`experiments.provenance.provenance` writes it)."""

    package_version: str | None = None
    datasets: dict[str, dict[str, JsonValue]] = Field(default_factory=dict)
    git_revision: str | None = None
    git_dirty: bool | None = None
    python: str | None = None
    python_build: str | None = None
    platform: str | None = None
    machine: str | None = None
    lock: dict[str, JsonValue] | None = None
    dependencies: dict[str, str | None] = Field(default_factory=dict)
    template_version: str | None = None
    seed: int | None = None
    command: list[str] = Field(default_factory=list)
    config: dict[str, JsonValue] = Field(default_factory=dict)


class Invocation(_Open):
    """One line of `invocations.jsonl`: a command that ran in the folder, and on what."""

    at: str | None = None
    command: list[str] = Field(default_factory=list)
    models: list[str] = Field(default_factory=list)
    skipped: list[tuple[str, str]] = Field(default_factory=list)  # (model, why) not run
    limit: int | None = None
    package_version: str | None = None
    git_revision: str | None = None
    git_dirty: bool | None = None
    python: str | None = None
    lock_sha256: str | None = None
    lock_matches: bool | None = None


@dataclass(frozen=True)
class RunDir:
    path: Path

    def file(self, name: str) -> Path:
        return self.path / name

    def has_records(self) -> bool:
        """Whether the folder holds a run (a non-empty records file)."""
        p = self.file(RECORDS)
        return p.is_file() and p.stat().st_size > 0

    def config(self) -> dict[str, JsonValue] | None:
        """The saved config as written (None: no `config.yaml`); ValueError when it does not parse."""
        import yaml

        p = self.file(CONFIG)
        if not p.is_file():
            return None
        try:
            raw = yaml.safe_load(p.read_text(encoding="utf-8"))
        except yaml.YAMLError as exc:
            raise ValueError(f"{p}: not YAML ({exc})") from None
        if raw is None:
            return {}
        if not isinstance(raw, dict):
            raise ValueError(f"{p}: not a mapping")
        return raw

    def provenance(self) -> Provenance | None:
        """`provenance.json` (None: absent or unreadable)."""
        p = self.file(PROVENANCE)
        if not p.is_file():
            return None
        try:
            return Provenance.model_validate_json(p.read_bytes())
        except ValidationError:
            return None

    def invocations(self) -> list[Invocation]:
        """Every readable line of `invocations.jsonl`, in order (a line that is not one is skipped)."""
        p = self.file(INVOCATIONS)
        if not p.is_file():
            return []
        out = []
        for line in p.read_bytes().splitlines():
            try:
                out.append(Invocation.model_validate_json(line))
            except ValidationError:
                continue
        return out

    def write_config(self, config: dict[str, JsonValue]) -> None:
        import yaml

        from harvestbench.atomic import write_text_atomic

        write_text_atomic(self.file(CONFIG), yaml.safe_dump(config, sort_keys=False))

    def write_provenance(self, prov: Provenance) -> None:
        from harvestbench.atomic import write_text_atomic

        write_text_atomic(self.file(PROVENANCE), json.dumps(prov.model_dump(mode="json"), indent=1))

    def append_invocation(self, inv: Invocation) -> None:
        from harvestbench.atomic import append_line

        append_line(self.file(INVOCATIONS), json.dumps(inv.model_dump(mode="json"), sort_keys=True))
