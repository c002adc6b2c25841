"""Samples: a config's datasets resolved to scene folders and expanded into one sample per
(scene, planner or model, variant, zone, depth, arms, repeat, and for arm arrays rows and
partition), each with a stable key."""

from __future__ import annotations

import hashlib
import json
from collections.abc import Iterator, Mapping
from pathlib import Path
from typing import Any, Literal, Protocol

from pydantic import BaseModel, ConfigDict, Field, SerializerFunctionWrapHandler, model_serializer

from harvestbench.scene import SceneError, load_scene


class SampleSpec(Protocol):
    """What expansion reads of a run config (`experiments.config.RunConfig` is one)."""

    name: str
    datasets: list[str]
    limit: int | None
    fruit_groups: Any
    scenes: list[str] | None
    planners: list[str]
    variants: Any
    zones: Any
    depth: Any
    arms: list[int]
    repeats: int
    perception: Any  # the Traditional pipelines (one sample each)
    partition: Any  # the arm arrays' band partitions (rows > 1)

    def layout_list(self) -> list[tuple[int, int]]: ...  # (rows, arms per row)


class DatasetError(ValueError):
    """A dataset or scene selection that cannot be expanded; the message says why."""


class Sample(BaseModel):
    """One sample: what identifies it (its key is a hash of these fields but the fruit group; a
    record's `sample`) and the scene folder it reads (`scene_dir`: not part of its identity, and
    not written in the record's `sample`, which keeps it beside)."""

    model_config = ConfigDict(extra="forbid", frozen=True)
    dataset: str
    scene: str
    fruit_group: str
    method: str  # planner name or model name
    kind: Literal["planner", "model"]
    variant: str
    zone: str
    depth: str
    arms: int  # in all (rows x arms per row)
    repeat: int
    # structured outputs (`vlm.plan_schema`): `free` or `json_schema` for a model, `-` for a planner;
    # in the key only when it is `json_schema`, so keys written before the field existed stay valid
    response_format: str = "free"
    scene_dir: str = Field(default="", exclude=True)  # "": not known (a sample read from a record)
    # Arm arrays (docs/spec.md section 3.1): written, and part of the key, only when rows > 1
    rows: int = Field(default=1, ge=1)
    partition: Literal["equal_load", "equal_height"] = "equal_load"

    @model_serializer(mode="wrap")
    def _one_row_as_before(self, handler: SerializerFunctionWrapHandler) -> dict[str, Any]:
        out: dict[str, Any] = handler(self)
        if self.rows == 1:  # a one-row sample is written as before arm arrays existed
            out.pop("rows", None)
            out.pop("partition", None)
        return out

    @classmethod
    def of(
        cls, dataset: str, scene_dir: str, scene: str, fruit_group: str, method: str,
        kind: Literal["planner", "model"], variant: str, zone: str, depth: str, arms: int, repeat: int,
        rows: int = 1, partition: Literal["equal_load", "equal_height"] = "equal_load",
        response_format: str = "free",
    ) -> Sample:  # fmt: skip
        """A sample from its fields in this order."""
        return cls(dataset=dataset, scene_dir=scene_dir, scene=scene, fruit_group=fruit_group, method=method,
                   kind=kind, variant=variant, zone=zone, depth=depth, arms=arms, repeat=repeat,
                   rows=rows, partition=partition, response_format=response_format)  # fmt: skip

    @property
    def key(self) -> str:
        ident: list[Any] = [self.dataset, self.scene, self.method, self.variant, self.zone, self.depth, self.arms,
                            self.repeat]  # fmt: skip
        if self.rows != 1:
            ident.append({"rows": self.rows, "partition": self.partition})
        if self.response_format not in ("free", "-"):
            ident.append({"response_format": self.response_format})
        return hashlib.sha256(json.dumps(ident).encode()).hexdigest()[:20]

    def to_json(self) -> dict[str, Any]:
        return self.model_dump(mode="json")


def dataset_scenes(name: str, limit: int | None) -> list[Path]:
    from harvestbench.data.suites import AK_FUJI, SUITES, console_progress, ensure_ak_fuji, ensure_suite

    if name in SUITES:
        return ensure_suite(name, limit, console_progress(f"generating {name} (once, into the cache)"))
    if name == AK_FUJI:
        return ensure_ak_fuji()[:limit]
    folder = Path(name)
    if not folder.is_dir():
        raise DatasetError(f"dataset {name!r} is neither a built-in suite, ak-fuji, nor a folder")
    found = sorted(p.parent for p in folder.glob("*/scene.json"))
    strays = sorted(p.name for p in folder.iterdir() if p.is_dir() and not p.name.startswith(".") and p not in found)
    if strays and found:
        import sys

        print(f"warning: dataset {name!r}: not scene folders (no scene.json): {', '.join(strays)}", file=sys.stderr)
    if not found and (folder / "scene.json").is_file():
        found = [folder]
    if not found:
        raise DatasetError(f"dataset {name!r}: no scene folder in {folder} (none has a scene.json)")
    return found[:limit]


UNREADABLE = "unreadable"  # the fruit group of a scene whose scene.json does not load


def response_formats(cfg: SampleSpec, model: str, entry_formats: Mapping[str, str] | None) -> list[str]:
    """A model's response formats (read with getattr: a spec may lack the fields): the config's
    study axis (`response_formats`), else the config's `response_format`, else the model's registry
    entry (`entry_formats`), else `free`."""
    axis = getattr(cfg, "response_formats", None)
    if axis:
        return list(axis)
    one = getattr(cfg, "response_format", None)
    return [one or (entry_formats or {}).get(model) or "free"]


def expand(cfg: SampleSpec, models: list[str], entry_formats: Mapping[str, str] | None = None) -> Iterator[Sample]:
    """Every sample of the config, in a fixed order. A scene folder whose scene.json does not
    load still yields its samples (under the folder's name): each becomes an `error` record
    naming the file and field, and the other samples run. `entry_formats`: each model's response
    format in its registry entry (`response_formats`)."""
    from harvestbench.data.suites import fruit_group

    for dataset in cfg.datasets:
        for folder in dataset_scenes(dataset, cfg.limit):
            try:
                scene = load_scene(folder)
                scene_id, group = scene.id, fruit_group(len(scene.fruits))
            except SceneError:
                scene_id, group = folder.name, UNREADABLE
            if cfg.fruit_groups is not None and group not in (*cfg.fruit_groups, UNREADABLE):
                continue
            if cfg.scenes is not None and scene_id not in cfg.scenes:
                continue
            for rows, arms, part in _arrays(cfg):
                for planner in _planner_methods(cfg):
                    yield Sample.of(dataset, str(folder), scene_id, group, planner, "planner", "-", "-", "-", arms, 0,
                                    rows, part, "-")  # fmt: skip
                for model in models:
                    formats = response_formats(cfg, model, entry_formats)
                    for variant in cfg.variants:
                        for form in formats:
                            for zone in cfg.zones:
                                for depth in cfg.depth:
                                    for r in range(cfg.repeats):
                                        yield Sample.of(
                                            dataset, str(folder), scene_id, group, model, "model",
                                            variant, zone, depth, arms, r, rows, part, form,
                                        )  # fmt: skip


def _arrays(cfg: SampleSpec) -> list[tuple[int, int, Any]]:
    """(rows, arms in all, partition) of every layout of the config: one-row layouts once (their
    partition is moot), the others once per partition."""
    out: list[tuple[int, int, Any]] = []
    for rows, cols in cfg.layout_list():
        out += [(1, cols, "equal_load")] if rows == 1 else [(rows, rows * cols, p) for p in cfg.partition]
    return out


def _planner_methods(cfg: SampleSpec) -> list[str]:
    """The planner methods: a planner with a perceive stage (the Traditional row) once per
    perception pipeline (`<name>:<key>`) when the config has several."""
    from harvestbench.methods import PLANNERS

    out = []
    for planner in cfg.planners:
        spec = PLANNERS.get(planner)
        if spec is not None and spec.perceive is not None and len(cfg.perception) > 1:
            out += [f"{planner}:{p.key}" for p in cfg.perception]
        else:
            out.append(planner)
    return out


def samples_of(cfg: SampleSpec, models: list[str], entry_formats: Mapping[str, str] | None = None) -> list[Sample]:
    """The config's samples; unknown scene ids and a config that expands to nothing are errors
    that say why."""
    samples = list(expand(cfg, models, entry_formats))
    if cfg.scenes is not None:
        missing = sorted(set(cfg.scenes) - {s.scene for s in samples})
        if missing and (cfg.planners or models):
            where = f"the first {cfg.limit} scenes of each dataset" if cfg.limit else "the datasets"
            raise DatasetError(f"scenes: {', '.join(missing)} not found in {where} ({', '.join(cfg.datasets)})")
    if not samples:
        if not cfg.planners and not models:
            why = "no planners, and no models (models: keyed found no model that can be called)"
        elif cfg.fruit_groups is not None:
            why = f"no scene of {', '.join(cfg.datasets)} falls in fruit_groups {cfg.fruit_groups}"
        else:
            why = "no scene matches"
        raise DatasetError(f"config {cfg.name!r} expands to 0 samples: {why}")
    keys = [s.key for s in samples]
    if len(set(keys)) != len(keys):  # two folders with one scene id in a dataset
        twice = sorted({s.scene for s in samples if keys.count(s.key) > 1})
        raise DatasetError(f"scene ids occur twice within a dataset: {', '.join(twice)}")
    return samples
