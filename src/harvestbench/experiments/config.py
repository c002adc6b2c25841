"""Run configs (YAML, strict) and the rule that binds a run folder to the config it started with."""

from __future__ import annotations

import re
from pathlib import Path
from typing import Annotated, Literal

import yaml
from pydantic import BaseModel, ConfigDict, Field, ValidationError, field_validator, model_validator

from harvestbench.perception.config import PerceptionConfig
from harvestbench.records import RECORDS, RobotParams
from harvestbench.robot import Partition
from harvestbench.vlm.plan_schema import ResponseFormat
from harvestbench.vlm.prompt import DepthMode, Variant, Zone

DEFAULT_TIMEOUT_S = 120.0
EXIT_ERRORS = 3  # `run`, `ask`, `demo`: some sample got no usable reply (its record says why); rerun to retry

SAFE_NAME = re.compile(r"[A-Za-z0-9][A-Za-z0-9._-]{0,99}")

GROUP_FIELDS = (
    "method", "dataset", "variant", "zone", "depth", "arms", "fruit_group", "scene", "repeat", "rows", "partition",
    "layout", "response_format",
)  # fmt: skip

# A run directory is bound to the config it was started with: resuming it under a config that
# differs in any field but these is refused. `limit` and `models` choose among the config's own
# samples (a run may grow); the others only decide how calls are made, not what a record holds.
# `wall_limit_s`, like `timeout_s`, is a wall-clock safety stop: a record it cut short says so.
FREE_FIELDS = (
    "description", "limit", "concurrency", "timeout_s", "retry_base_s", "max_attempts", "executor", "wall_limit_s",
    "batch",
)  # fmt: skip


class ConfigError(ValueError):
    """A config that cannot be run; the message names the file and field."""


class ExecutorConfig(BaseModel):
    """Where samples run: `local` (this process, the default) or `ray` (a Ray cluster: `address`
    of a running one, `auto` for the one `ray start` made here, or none for a fresh local
    instance). On Ray, each planning task asks for `cpus_per_task` CPUs (default: the run's
    `threads`); CP-SAT runs with the run's `threads` workers whatever the request (the worker
    count is part of the deterministic budget); `perception_actors` is the number of perception
    actors of the Traditional pipeline (default: one per GPU, else one); `model_actors` the number
    of actors, each holding one copy, of each in-process model (`provider: transformers`; default:
    one per `num_gpus` share of the GPUs, else one)."""

    model_config = ConfigDict(extra="forbid")
    kind: str = "local"  # a name of the executor table (`executors.table.EXECUTORS`)
    address: str | None = None
    cpus_per_task: int | None = Field(default=None, ge=1)
    perception_actors: int | None = Field(default=None, ge=1)
    model_actors: int | None = Field(default=None, ge=1)  # per in-process model (default: per GPU share, else 1)
    max_retries: int = Field(default=3, ge=0)  # per Ray task, for a worker or node that dies

    @field_validator("kind")
    @classmethod
    def _known_kind(cls, v: str) -> str:
        from harvestbench.experiments.executors.table import EXECUTORS

        return EXECUTORS.known(v)


class BatchConfig(BaseModel):
    """Provider batch APIs (`experiments/batch_run.py`): at most `size` requests per batch, the
    state polled every `poll_s` seconds, and a run that waits at most `max_wait_h` hours for its
    batches (those still in flight are collected by the next run of the same command)."""

    model_config = ConfigDict(extra="forbid")
    size: int = Field(default=1000, ge=1, le=50000)
    poll_s: float = Field(default=30.0, gt=0)
    max_wait_h: float = Field(default=24.0, gt=0)


class RunConfig(BaseModel):
    model_config = ConfigDict(extra="forbid")

    name: str  # the run folder's name under runs/: letters, digits, '.', '_', '-'
    description: str = ""
    datasets: list[str] = Field(min_length=1)  # built-in suite names, "ak-fuji", or scene-folder paths
    limit: int | None = Field(default=None, ge=1)  # scenes per dataset
    fruit_groups: list[Literal["<5", "5-10", ">10"]] | None = None
    scenes: list[str] | None = None  # scene ids to keep
    planners: list[str] = Field(default_factory=list)
    models: list[str] | Literal["keyed"] = "keyed"
    variants: list[Variant] = Field(default_factory=lambda: list[Variant](["V1"]))
    zones: list[Zone] = Field(default_factory=lambda: list[Zone](["none"]))
    depth: list[DepthMode] = Field(default_factory=lambda: list[DepthMode](["none"]))
    arms: list[Annotated[int, Field(ge=1, le=64)]] = Field(default_factory=lambda: [3], min_length=1)
    # arm arrays (docs/spec.md section 3.1): [[rows, arms per row], ...] in place of `arms`
    # (`arms: [A]` is `layouts: [[1, A]]`), and the partitions of their bands (one or a list)
    layouts: list[tuple[Annotated[int, Field(ge=1, le=8)], Annotated[int, Field(ge=1, le=64)]]] | None = Field(
        default=None, min_length=1
    )
    partition: list[Partition] = Field(default_factory=lambda: list[Partition](["equal_load"]), min_length=1)
    # structured outputs (`vlm.plan_schema`): a study axis (`response_formats`) beats the run-wide
    # `response_format`, which beats each model entry's own (the default: `free`)
    response_format: ResponseFormat | None = None
    response_formats: list[ResponseFormat] | None = Field(default=None, min_length=1)
    repeats: int = Field(default=1, ge=1)  # N repeats are N model calls (the repeat is in the cache key)
    lift_depth: bool = False
    # the planners' deterministic work budget per sample, in units of about a second of one core
    # (`harvestbench.planners.budget`): the same budget gives the same plans on any machine
    time_limit_s: float = Field(default=2.0, gt=0)
    # the wall-clock safety stop of a planning call, s (None: 10 times the budget); a call it
    # stops says `stopped_by: wall_limit` in its record and is not reproducible
    wall_limit_s: float | None = Field(default=None, gt=0)
    seed: int = 0
    group_by: list[str] = Field(default_factory=lambda: ["method", "dataset"])
    figures: list[str] = Field(default_factory=lambda: ["harvested_vs_delta", "errors"])
    concurrency: int | None = Field(default=None, ge=1)  # per provider; default: the registry's
    max_attempts: int = Field(default=5, ge=1)
    retry_base_s: float = Field(default=1.0, gt=0)
    timeout_s: float = Field(default=DEFAULT_TIMEOUT_S, gt=0)  # wall-clock deadline of one model call
    base_url: str | None = None  # for openai-compatible models that have none in the registry
    # a model registry file merged over the shipped one (a relative path is the config file's)
    registry: str | None = None
    robot: RobotParams = Field(default_factory=RobotParams)  # docs/spec.md section 3 numbers; recorded in every record
    # The Traditional pipeline's parts; a list gives one Traditional row per pipeline.
    perception: list[PerceptionConfig] = Field(default_factory=lambda: [PerceptionConfig()], min_length=1)
    # CP-SAT workers of each planning sample (part of the budget: 1, or interleaved search for more)
    threads: int = Field(default=1, ge=1, le=64)
    executor: ExecutorConfig = Field(default_factory=ExecutorConfig)
    # model samples of providers with a batch API sent through it (true: the defaults of BatchConfig)
    batch: bool | BatchConfig = False

    @field_validator("name")
    @classmethod
    def _safe_name(cls, v: str) -> str:
        if not SAFE_NAME.fullmatch(v):
            raise ValueError(
                f"must be a plain folder name (letters, digits, '.', '_', '-', not starting with '.'), got {v!r}"
            )
        return v

    @field_validator("perception", mode="before")
    @classmethod
    def _one_or_many(cls, v: object) -> object:
        return [v] if isinstance(v, dict) else v

    @field_validator("partition", mode="before")
    @classmethod
    def _one_partition_or_many(cls, v: object) -> object:
        return [v] if isinstance(v, str) else v

    @model_validator(mode="after")
    def _arms_or_layouts(self) -> RunConfig:
        if self.layouts is not None and "arms" in self.model_fields_set:
            raise ValueError("give arms or layouts, not both (arms: [A] is layouts: [[1, A]])")
        if self.layouts is not None and any(r * c > 64 for r, c in self.layouts):
            raise ValueError("layouts: at most 64 arms in all")
        return self

    def layout_list(self) -> list[tuple[int, int]]:
        """(rows, arms per row) of every robot of the run: `layouts`, else one row of each `arms`."""
        return list(self.layouts) if self.layouts is not None else [(1, a) for a in self.arms]

    @field_validator("perception")
    @classmethod
    def _distinct_pipelines(cls, v: list[PerceptionConfig]) -> list[PerceptionConfig]:
        keys = [p.key for p in v]
        twice = sorted({k for k in keys if keys.count(k) > 1})
        if twice:
            raise ValueError(f"two pipelines of the same parts ({', '.join(twice)}): one row each needs other parts")
        return v

    def pipeline(self, method: str) -> PerceptionConfig:
        """The perception config of a Traditional sample's method (`traditional` or `traditional:<key>`)."""
        _, _, key = method.partition(":")
        return next((p for p in self.perception if p.key == key), self.perception[0])

    def check_pipelines(self) -> None:
        """Missing weights of a perception pipeline: a ConfigError before any sample runs (where a
        planner of the run has a perceive stage)."""
        from harvestbench.methods import PLANNERS

        if not any((spec := PLANNERS.get(p)) is not None and spec.perceive is not None for p in self.planners):
            return
        for p in self.perception:
            try:
                p.check()
            except ValueError as exc:  # one line that names the pipeline (`PerceptionConfig.check`)
                raise ConfigError(str(exc)) from None

    @field_validator("datasets", "response_formats")
    @classmethod
    def _unique_datasets(cls, v: list[str] | None) -> list[str] | None:
        if v is None:
            return v
        twice = sorted({d for d in v if v.count(d) > 1})
        if twice:
            raise ValueError(f"listed more than once: {', '.join(twice)}")
        return v


SHIPPED = Path(__file__).resolve().parents[1] / "configs"  # the study configs, package data


def shipped_config(path: Path) -> Path:
    """`path` itself when it exists, else the shipped config of that name (`master`, `ablation.yaml`),
    so `harvestbench run master` works from any folder."""
    if path.exists() or path.parent != Path("."):
        return path
    shipped = SHIPPED / (path.name if path.suffix == ".yaml" else f"{path.name}.yaml")
    return shipped if shipped.is_file() and shipped.stem != "models" else path


def load_config(path: Path) -> RunConfig:
    try:
        data = yaml.safe_load(path.read_text(encoding="utf-8"))
    except FileNotFoundError:
        raise ConfigError(f"{path}: file not found") from None
    except yaml.YAMLError as exc:
        raise ConfigError(f"{path}: not valid YAML ({exc})") from None
    try:
        cfg = RunConfig.model_validate(data)
    except ValidationError as exc:
        msgs = [f"{path}: {'.'.join(str(p) for p in e['loc'])}: {e['msg']}" for e in exc.errors()]
        raise ConfigError("\n".join(msgs)) from None
    if cfg.registry is not None and not Path(cfg.registry).expanduser().is_absolute():
        cfg = cfg.model_copy(update={"registry": str((path.parent / cfg.registry).resolve())})
    from harvestbench.methods import PLANNERS
    from harvestbench.report.figures import FIGURES

    for name, values, allowed in (
        ("planners", cfg.planners, tuple(PLANNERS)),
        ("group_by", cfg.group_by, GROUP_FIELDS),
        ("figures", cfg.figures, FIGURES),
    ):
        bad = [v for v in values if v not in allowed]
        if bad:
            raise ConfigError(f"{path}: {name}: unknown {bad}; choose from {', '.join(allowed)}")
    return cfg


def config_diff(cfg: RunConfig, run_dir: Path) -> list[str]:
    """The fields in which `cfg` differs from the config `run_dir` was started with ([] when the
    folder holds no records yet, or the same config)."""
    from harvestbench.run_folder import CONFIG, RunDir

    folder = RunDir(run_dir)
    if not folder.has_records():
        return []
    try:  # through the schema, so fields an older version did not write compare as their defaults
        raw = folder.config()
        if raw is None:
            return [f"(no {CONFIG} beside the records)"]
        saved = RunConfig.model_validate(raw).model_dump(mode="json")
    except (ValueError, ValidationError):  # a ValidationError is a ValueError
        return [f"(its config.yaml does not load: {folder.file(CONFIG)})"]
    now = cfg.model_dump(mode="json")
    diff = [f for f in now if f not in FREE_FIELDS and saved.get(f) != now[f]]
    if isinstance(raw, dict) and "wall_limit_s" not in raw and "time_limit_s" not in diff:
        # written before the planners' budgets were deterministic: its time_limit_s was wall seconds
        diff.append("time_limit_s (wall seconds then, deterministic work units now)")
    return diff


def check_resumable(cfg: RunConfig, run_dir: Path) -> None:
    """Refuse to resume a run directory under a config that differs from its own (FREE_FIELDS aside)."""
    diff = config_diff(cfg, run_dir)
    if diff:
        raise ConfigError(
            f"{run_dir} holds a run of another config (it differs in {', '.join(diff)}); resume it with the "
            "same config, or give --new to start a fresh folder beside it, or choose another --out"
        )


def fresh_dir(run_dir: Path) -> Path:
    """`run_dir` itself when it holds no run yet, else the first free `<name>-2`, `<name>-3`, ..."""
    if not (run_dir / RECORDS).exists():
        return run_dir
    n = 2
    while (run_dir.with_name(f"{run_dir.name}-{n}") / RECORDS).exists():
        n += 1
    return run_dir.with_name(f"{run_dir.name}-{n}")
