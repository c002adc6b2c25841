"""Experiments: a config expands into samples; each finished sample appends one record (SPEC 8).

A run directory holds `config.yaml` (resolved), `provenance.json`, `records.jsonl` and the
outputs `report` rebuilds from the records alone. A killed run resumes: samples whose record
says `done` are never run (nor a model called) again; a torn last line is dropped.
"""

from __future__ import annotations

import hashlib
import json
import os
import re
import sys
import time
from collections import Counter
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Annotated, Any, Literal

import yaml
from pydantic import BaseModel, ConfigDict, Field, ValidationError, field_validator

from harvestbench.robot import RobotConfig
from harvestbench.scene import Scene, SceneError, load_scene
from harvestbench.vlm.prompt import DepthMode, Variant, Zone

RECORDS = "records.jsonl"
DEFAULT_TIMEOUT_S = 120.0
EXIT_ERRORS = 3  # `run` and `ask`: some sample got no usable reply (its record says why); rerun to retry
PLANNERS = ("optimal", "traditional", "zone", "greedy", "xzone-bottom-up")
PLANNER_LABELS = {
    "optimal": "Optimal planner",
    "traditional": "Traditional pipeline",
    "zone": "Zone baseline",
    "greedy": "Greedy baseline",
    "xzone-bottom-up": "X-zones bottom-up",
}


DEPENDENCIES = (
    *("numpy", "scipy", "ortools", "pydantic", "openai", "anthropic", "google-genai", "opencv-python-headless"),
    *("scikit-learn", "json-repair", "torch", "transformers", "matplotlib", "pyyaml", "rich", "typer"),
)


SAFE_NAME = re.compile(r"[A-Za-z0-9][A-Za-z0-9._-]{0,99}")
GROUP_FIELDS = ("method", "dataset", "variant", "zone", "depth", "arms", "fruit_group", "scene", "repeat")
# A run directory is bound to the config it was started with: resuming it under a config that
# differs in any field but these is refused. `limit` and `models` choose among the config's own
# samples (a run may grow); the others only decide how calls are made, not what a record holds.
FREE_FIELDS = ("description", "limit", "concurrency", "timeout_s", "retry_base_s", "max_attempts")


class ConfigError(ValueError):
    """A config that cannot be run; the message names the file and field."""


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
    repeats: int = Field(default=1, ge=1)  # N repeats are N model calls (the repeat is in the cache key)
    lift_depth: bool = False
    time_limit_s: float = Field(default=2.0, gt=0)
    seed: int = 0
    group_by: list[str] = Field(default_factory=lambda: ["method", "dataset"])
    figures: list[str] = Field(default_factory=lambda: ["harvested_vs_delta", "errors"])
    concurrency: int | None = Field(default=None, ge=1)  # per provider; default: the registry's
    max_attempts: int = Field(default=5, ge=1)
    retry_base_s: float = Field(default=1.0, gt=0)
    timeout_s: float = Field(default=DEFAULT_TIMEOUT_S, gt=0)  # wall-clock deadline of one model call
    base_url: str | None = None  # for openai-compatible models that have none in the registry

    @field_validator("name")
    @classmethod
    def _safe_name(cls, v: str) -> str:
        if not SAFE_NAME.fullmatch(v):
            raise ValueError(
                f"must be a plain folder name (letters, digits, '.', '_', '-', not starting with '.'), got {v!r}"
            )
        return v

    @field_validator("datasets")
    @classmethod
    def _unique_datasets(cls, v: list[str]) -> list[str]:
        twice = sorted({d for d in v if v.count(d) > 1})
        if twice:
            raise ValueError(f"listed more than once: {', '.join(twice)}")
        return v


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
    from harvestbench.report.figures import FIGURES

    for name, values, allowed in (
        ("planners", cfg.planners, PLANNERS),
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
    saved_path = run_dir / "config.yaml"
    if not (run_dir / RECORDS).is_file() or (run_dir / RECORDS).stat().st_size == 0:
        return []
    if not saved_path.is_file():
        return ["(no config.yaml beside the records)"]
    try:  # through the schema, so fields an older version did not write compare as their defaults
        saved = RunConfig.model_validate(yaml.safe_load(saved_path.read_text(encoding="utf-8"))).model_dump(mode="json")
    except (yaml.YAMLError, ValidationError):
        return [f"(its config.yaml does not load: {saved_path})"]
    now = cfg.model_dump(mode="json")
    return [f for f in now if f not in FREE_FIELDS and saved.get(f) != now[f]]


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


@dataclass(frozen=True)
class Sample:
    dataset: str
    scene_dir: str
    scene: str
    fruit_group: str
    method: str  # planner name or model name
    kind: Literal["planner", "model"]
    variant: str
    zone: str
    depth: str
    arms: int
    repeat: int

    @property
    def key(self) -> str:
        ident = [self.dataset, self.scene, self.method, self.variant, self.zone, self.depth, self.arms, self.repeat]
        return hashlib.sha256(json.dumps(ident).encode()).hexdigest()[:20]

    def to_json(self) -> dict[str, Any]:
        return {k: getattr(self, k) for k in self.__dataclass_fields__ if k != "scene_dir"}


def dataset_scenes(name: str, limit: int | None) -> list[Path]:
    from harvestbench.data.suites import AK_FUJI, SUITES, ensure_ak_fuji, ensure_suite

    if name in SUITES:
        return ensure_suite(name, limit)
    if name == AK_FUJI:
        return ensure_ak_fuji()[:limit]
    folder = Path(name)
    if not folder.is_dir():
        raise ConfigError(f"dataset {name!r} is neither a built-in suite, ak-fuji, nor a folder")
    found = sorted(p.parent for p in folder.glob("*/scene.json"))
    if not found and (folder / "scene.json").is_file():
        found = [folder]
    if not found:
        raise ConfigError(f"dataset {name!r}: no scene folder in {folder} (none has a scene.json)")
    return found[:limit]


UNREADABLE = "unreadable"  # the fruit group of a scene whose scene.json does not load


def expand(cfg: RunConfig, models: list[str]) -> Iterator[Sample]:
    """Every sample of the config, in a fixed order. A scene folder whose scene.json does not
    load still yields its samples (under the folder's name): each becomes an `error` record
    naming the file and field, and the other samples run."""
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
            for arms in cfg.arms:
                for planner in cfg.planners:
                    yield Sample(dataset, str(folder), scene_id, group, planner, "planner", "-", "-", "-", arms, 0)
                for model in models:
                    for variant in cfg.variants:
                        for zone in cfg.zones:
                            for depth in cfg.depth:
                                for r in range(cfg.repeats):
                                    yield Sample(
                                        dataset, str(folder), scene_id, group, model, "model",
                                        variant, zone, depth, arms, r,
                                    )  # fmt: skip


def samples_of(cfg: RunConfig, models: list[str]) -> list[Sample]:
    """The config's samples; unknown scene ids and a config that expands to nothing are errors
    that say why."""
    samples = list(expand(cfg, models))
    if cfg.scenes is not None:
        missing = sorted(set(cfg.scenes) - {s.scene for s in samples})
        if missing and (cfg.planners or models):
            where = f"the first {cfg.limit} scenes of each dataset" if cfg.limit else "the datasets"
            raise ConfigError(f"scenes: {', '.join(missing)} not found in {where} ({', '.join(cfg.datasets)})")
    if not samples:
        if not cfg.planners and not models:
            why = "no planners, and no models (models: keyed found no model that can be called)"
        elif cfg.fruit_groups is not None:
            why = f"no scene of {', '.join(cfg.datasets)} falls in fruit_groups {cfg.fruit_groups}"
        else:
            why = "no scene matches"
        raise ConfigError(f"config {cfg.name!r} expands to 0 samples: {why}")
    keys = [s.key for s in samples]
    if len(set(keys)) != len(keys):  # two folders with one scene id in a dataset
        twice = sorted({s.scene for s in samples if keys.count(s.key) > 1})
        raise ConfigError(f"scene ids occur twice within a dataset: {', '.join(twice)}")
    return samples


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

    reg = load_registry(registry)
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


def _base_url_for(provider: str, cfg: RunConfig, override: str | None) -> str | None:
    """A run-wide base URL (`--base-url`, else the config's `base_url`) applies to OpenAI-compatible
    models only, so a hosted provider's key never goes to another server."""
    return (override or cfg.base_url) if provider == "openai-compatible" else None


def resolve_entries(cfg: RunConfig, names: list[str], registry: Path | None, base_url: str | None = None) -> list[Any]:
    """The registry entries of `names`, base URLs resolved; unknown models, missing keys and
    OpenAI-compatible models without a base URL are one ConfigError before anything runs."""
    from harvestbench.vlm.registry import load_registry, resolve_model

    reg = load_registry(registry)
    out, problems = [], []
    for name in names:
        try:
            entry = resolve_model(name, reg)
        except KeyError as exc:
            problems.append(str(exc).strip("'\""))
            continue
        entry = entry.with_base_url(_base_url_for(entry.provider, cfg, base_url))
        why = entry.unavailable()
        if why is not None:
            problems.append(f"{name}: {why} (or leave the model out with --models)")
        out.append(entry)
    if problems:
        raise ConfigError("\n".join(problems))
    return out


# ---------------------------------------------------------------- records


def read_records(run_dir: Path) -> list[dict[str, Any]]:
    """Every intact record; a torn last line (a killed run) is dropped."""
    path = run_dir / RECORDS
    if not path.is_file():
        return []
    out = []
    with path.open("rb") as fh:
        for line in fh:
            try:
                out.append(json.loads(line))
            except (json.JSONDecodeError, UnicodeDecodeError):
                continue
    return out


def latest_by_key(records: list[dict[str, Any]]) -> dict[str, dict[str, Any]]:
    """The last record of each sample (a failed sample retried on resume has two)."""
    out: dict[str, dict[str, Any]] = {}
    for rec in records:
        out[rec["key"]] = rec
    return out


class RecordWriter:
    """Appends one JSON line per record and flushes it to disk at once."""

    def __init__(self, path: Path) -> None:
        path.parent.mkdir(parents=True, exist_ok=True)
        self._repair(path)
        self.fh = path.open("a", encoding="utf-8")

    @staticmethod
    def _repair(path: Path) -> None:
        """Cut a torn last line so the next record starts on its own line."""
        if not path.is_file() or path.stat().st_size == 0:
            return
        data = path.read_bytes()
        if data.endswith(b"\n"):
            return
        cut = data.rfind(b"\n") + 1
        with path.open("r+b") as fh:
            fh.truncate(cut)

    def write(self, record: dict[str, Any]) -> None:
        self.fh.write(json.dumps(record, sort_keys=True) + "\n")
        self.fh.flush()
        os.fsync(self.fh.fileno())

    def close(self) -> None:
        self.fh.close()


def write_text_atomic(path: Path, text: str) -> None:
    """Write a file whole or not at all (a temporary file beside it, then renamed over it)."""
    tmp = path.with_name(f".{path.name}.tmp")
    tmp.write_text(text, encoding="utf-8")
    os.replace(tmp, path)


def write_run_files(cfg: RunConfig, run_dir: Path, argv: list[str], models: list[str]) -> None:
    """`config.yaml` and `provenance.json` when the folder starts a run (never overwritten once
    records exist), and one line per invocation in `invocations.jsonl`."""
    run_dir.mkdir(parents=True, exist_ok=True)
    fresh = not (run_dir / RECORDS).is_file() or (run_dir / RECORDS).stat().st_size == 0
    prov = provenance(cfg, argv)
    if fresh or not (run_dir / "config.yaml").is_file():
        write_text_atomic(run_dir / "config.yaml", yaml.safe_dump(cfg.model_dump(mode="json"), sort_keys=False))
    if fresh or not (run_dir / "provenance.json").is_file():
        write_text_atomic(run_dir / "provenance.json", json.dumps(prov, indent=1))
    line = {"at": _now(), "command": argv, "models": models, "limit": cfg.limit,
            "package_version": prov["package_version"], "git_revision": prov["git_revision"]}  # fmt: skip
    with (run_dir / "invocations.jsonl").open("a", encoding="utf-8") as fh:
        fh.write(json.dumps(line, sort_keys=True) + "\n")


def provenance(cfg: RunConfig, argv: list[str]) -> dict[str, Any]:
    import platform
    import subprocess
    from importlib import metadata

    from harvestbench.vlm.cache import package_version
    from harvestbench.vlm.prompt import TEMPLATE_VERSION

    deps: dict[str, str | None] = {}
    for dist in DEPENDENCIES:
        try:
            deps[dist] = metadata.version(dist)
        except metadata.PackageNotFoundError:
            deps[dist] = None
    try:
        rev = (
            subprocess.run(
                ["git", "rev-parse", "HEAD"], capture_output=True, text=True, timeout=5, cwd=Path(__file__).parent
            ).stdout.strip()
            or None
        )
    except (OSError, subprocess.SubprocessError):
        rev = None
    from harvestbench.data.suites import AK_FUJI, AK_FUJI_VERSION, SUITES
    from harvestbench.data.synth import GENERATOR_VERSION

    datasets: dict[str, Any] = {}
    for name in cfg.datasets:
        if name in SUITES:
            spec = SUITES[name]
            datasets[name] = {"generator": GENERATOR_VERSION, "seed": spec.seed, "crop": spec.crop, "size": spec.size}
        elif name == AK_FUJI:
            datasets[name] = {"importer": AK_FUJI_VERSION, "source": "ak-fuji-rgbd (GRAP-UdL-AT, MIT)"}
        else:
            datasets[name] = {"folder": str(Path(name).resolve())}
    return {
        "package_version": package_version(),
        "datasets": datasets,
        "git_revision": rev,
        "python": sys.version.split()[0],
        "platform": platform.platform(),
        "dependencies": deps,
        "template_version": TEMPLATE_VERSION,
        "seed": cfg.seed,
        "command": argv,
        "config": cfg.model_dump(mode="json"),
    }


# ---------------------------------------------------------------- running


def _now() -> str:
    return time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime())


def planner_record(sample: Sample, scene: Scene, cfg: RunConfig) -> dict[str, Any]:
    from harvestbench.metrics import score_plan
    from harvestbench.perception.traditional import plan_traditional
    from harvestbench.planners import Instance, run_planner
    from harvestbench.vlm.route import metrics_record

    robot = RobotConfig.uniform(sample.arms)
    started = _now()
    t0 = time.perf_counter()
    extra: dict[str, Any] = {}
    if sample.method == "traditional":
        result, perceived = plan_traditional(scene, robot, cfg.time_limit_s)
        extra["perception"] = {"centers": perceived.centers, "lifting": perceived.stats.to_json()}
    else:
        result = run_planner(sample.method, Instance.from_scene(scene, robot), cfg.time_limit_s)
    score = score_plan(scene, result.plan, robot)
    return {
        "key": sample.key,
        "sample": sample.to_json(),
        "scene_dir": sample.scene_dir,
        "status": "done",
        "plan": result.plan.to_json(),
        "solver": result.report.to_json(),
        "parse_status": score.parse_status,
        "metrics": metrics_record(score),
        "usage": None,
        "latency_s": time.perf_counter() - t0,
        "cost_usd": 0.0,
        "error_kind": None,
        "error": None,
        "started_at": started,
        "finished_at": _now(),
        **extra,
    }


def lifted_metrics(scene: Scene, parsed: Any, robot: RobotConfig) -> dict[str, Any] | None:
    from harvestbench.vlm.route import lifted_score, metrics_record

    score = lifted_score(scene, parsed, robot)
    return None if score is None else metrics_record(score)


def model_record(
    sample: Sample, scene: Scene, entry: Any, outcome: Any, request: Any, lift: bool, started: str | None = None
) -> dict[str, Any]:
    """The run record of one model sample: the `ask` record (scored once) plus the sample."""
    from harvestbench.vlm.route import ask_record

    rec = ask_record(scene, entry, outcome, RobotConfig.uniform(sample.arms), lift_depth=lift)
    return {
        **rec,
        "key": sample.key,
        "sample": sample.to_json(),
        "scene_dir": sample.scene_dir,
        "prompt_sha256": hashlib.sha256(request.text.encode()).hexdigest(),
        "image_sha256": [im.sha256 for im in request.images],
        "started_at": started,
        "finished_at": _now(),
    }


def error_record(sample: Sample, exc: BaseException, started: str | None = None) -> dict[str, Any]:
    """A sample that produced no output (an unreadable scene file, a fault of the harness): status
    `error`, no metrics, the kind and a one-line reason; resuming the run retries it."""
    from harvestbench.scene import SceneError

    kind = "input" if isinstance(exc, SceneError | OSError) else "internal"
    message = (str(exc) or type(exc).__name__).splitlines()[0][:500]
    return {
        "key": sample.key,
        "sample": sample.to_json(),
        "scene_dir": sample.scene_dir,
        "status": "error",
        "error_kind": kind,
        "error": f"{type(exc).__name__}: {message}",
        "plan": None,
        "reply": None,
        "parse_status": None,
        "metrics": None,
        "usage": None,
        "latency_s": 0.0,
        "cost_usd": None,
        "started_at": started or _now(),
        "finished_at": _now(),
    }


def is_error(rec: dict[str, Any]) -> bool:
    """An `error` record (or a `failed` one, as runs before the two statuses wrote them)."""
    return rec.get("status") != "done"


@dataclass
class RunSummary:
    total: int
    skipped: int
    done: int
    errors: Counter[str]
    cached: int

    @property
    def failed(self) -> int:
        return sum(self.errors.values())


def error_summary(records: list[dict[str, Any]]) -> list[str]:
    """One line per (method, error kind) of the latest records that errored, with a sample reason."""
    groups: dict[tuple[str, str], list[str]] = {}
    for rec in records:
        if is_error(rec):
            key = (str(rec["sample"]["method"]), str(rec.get("error_kind") or "unknown"))
            groups.setdefault(key, []).append(str(rec.get("error") or ""))
    return [f"{method}: {len(msgs)} x {kind} (e.g. {msgs[0][:160]})" for (method, kind), msgs in sorted(groups.items())]


def run_experiment(
    cfg: RunConfig,
    run_dir: Path,
    models: list[str],
    registry: Path | None = None,
    use_cache: bool = True,
    argv: list[str] | None = None,
    base_url: str | None = None,
) -> RunSummary:
    """Run every sample not yet done in `run_dir`; append a record as each finishes."""
    import asyncio

    from rich.console import Console
    from rich.progress import (
        BarColumn,
        MofNCompleteColumn,
        Progress,
        TextColumn,
        TimeElapsedColumn,
        TimeRemainingColumn,
    )

    check_resumable(cfg, run_dir)
    entries = resolve_entries(cfg, models, registry, base_url)
    samples = samples_of(cfg, models)
    write_run_files(cfg, run_dir, argv or sys.argv, models)
    finished = {k for k, r in latest_by_key(read_records(run_dir)).items() if not is_error(r)}
    todo = [s for s in samples if s.key not in finished]
    summary = RunSummary(len(samples), len(samples) - len(todo), 0, Counter(), 0)
    writer = RecordWriter(run_dir / RECORDS)
    stats: dict[str, Any] = {"tokens": 0, "tokens_unknown": False, "cost": 0.0, "cost_unknown": False}
    console = Console(stderr=True)
    cols = (
        TextColumn("{task.description}"), BarColumn(), MofNCompleteColumn(),
        TextColumn("done {task.fields[done]} errors {task.fields[errors]} cached {task.fields[cached]} "
                   "tokens {task.fields[tokens]} cost {task.fields[cost]}"),
        TimeElapsedColumn(), TimeRemainingColumn(),
    )  # fmt: skip
    scenes: dict[str, Scene] = {}

    def scene_of(s: Sample) -> Scene:
        if s.scene_dir not in scenes:
            scenes[s.scene_dir] = load_scene(s.scene_dir)
        return scenes[s.scene_dir]

    try:
        with Progress(*cols, console=console, transient=False) as progress:
            task = progress.add_task(cfg.name, total=len(todo), done=0, errors=0, cached=0, tokens=0, cost="$0.00")

            def finish(rec: dict[str, Any]) -> None:
                writer.write(rec)
                if is_error(rec):
                    summary.errors[str(rec.get("error_kind"))] += 1
                else:
                    summary.done += 1
                    _add_usage(stats, rec)
                summary.cached += bool(rec.get("cached"))
                tokens = f"{stats['tokens']}" + ("+unknown" if stats["tokens_unknown"] else "")
                cost = f"${stats['cost']:.2f}" + ("+unknown" if stats["cost_unknown"] else "")
                progress.update(
                    task, advance=1, done=summary.done, errors=summary.failed, cached=summary.cached,
                    tokens=tokens, cost=cost,
                )  # fmt: skip

            for s in (s for s in todo if s.kind == "planner"):
                started = _now()
                try:
                    rec = planner_record(s, scene_of(s), cfg)
                except Exception as exc:  # a broken scene file: an error record, the run goes on
                    rec = error_record(s, exc, started)
                finish(rec)
            model_samples = [s for s in todo if s.kind == "model"]
            if model_samples:
                by_name = {e.name: e for e in entries}
                asyncio.run(_run_models(cfg, model_samples, scene_of, by_name, use_cache, finish))
    finally:
        writer.close()
    return summary


def _add_usage(stats: dict[str, Any], rec: dict[str, Any]) -> None:
    if rec["sample"]["kind"] != "model":
        return
    total = (rec.get("usage") or {}).get("total_tokens")
    if total is None:
        stats["tokens_unknown"] = True
    else:
        stats["tokens"] += int(total)
    if rec.get("cost_usd") is None:
        stats["cost_unknown"] = True
    else:
        stats["cost"] += float(rec["cost_usd"])


async def _run_models(
    cfg: RunConfig,
    samples: list[Sample],
    scene_of: Any,
    entries: dict[str, Any],
    use_cache: bool,
    finish: Any,
) -> None:
    """Every model at once, each with its own connection limit; a request is built only when
    its slot opens (so thousands of encoded images never sit in memory together). No exception
    of one sample reaches another: each ends as a `done` or an `error` record."""
    import asyncio

    from harvestbench.data.suites import cache_root
    from harvestbench.vlm.cache import ResponseCache
    from harvestbench.vlm.query import Querier, RetryPolicy

    cache = ResponseCache(cache_root() / "responses.sqlite") if use_cache else None
    querier = Querier(cache, RetryPolicy(max_attempts=cfg.max_attempts, base_s=cfg.retry_base_s), seed=cfg.seed)
    by_model: dict[str, list[Sample]] = {}
    for s in samples:
        by_model.setdefault(s.method, []).append(s)

    async def one_model(name: str, group: list[Sample]) -> None:
        from harvestbench.vlm.providers import make_provider
        from harvestbench.vlm.route import build_request, prompt_spec

        entry = entries[name]
        try:
            provider = make_provider(entry, timeout_s=cfg.timeout_s)
        except Exception as exc:  # e.g. an SDK that cannot start: every sample of this model errs
            for s in group:
                finish({**error_record(s, exc), "error_kind": "config"})
            return
        slots = asyncio.Semaphore(cfg.concurrency or entry.concurrency)

        async def one(s: Sample) -> None:
            async with slots:
                started = _now()
                try:
                    scene = scene_of(s)
                    spec = prompt_spec(scene, s.arms, s.variant, s.zone, s.depth)
                    request = build_request(scene, entry, spec, provider.limits, cfg.timeout_s, s.repeat)
                    outcome = await querier.ask(provider, request)
                    rec = model_record(s, scene, entry, outcome, request, cfg.lift_depth, started)
                except Exception as exc:  # an unreadable scene file, a harness fault: this sample only
                    rec = error_record(s, exc, started)
            finish(rec)

        try:
            await asyncio.gather(*(one(s) for s in group))
        finally:
            await provider.aclose()

    try:
        await asyncio.gather(*(one_model(n, g) for n, g in by_model.items()))
    finally:
        if cache is not None:
            cache.close()


def rescore_run(run_dir: Path) -> tuple[int, int]:
    """Re-score every saved reply or plan with the current scorer, offline; (records, changed)."""
    from harvestbench.metrics import score_plan
    from harvestbench.plan import parse_reply, plan_from_object
    from harvestbench.vlm.route import metrics_record

    records = read_records(run_dir)
    scenes: dict[str, Scene] = {}
    changed = 0
    out = []
    for rec in records:
        s = rec["sample"]
        folder = rec.get("scene_dir")
        if folder is None or is_error(rec):  # an error record has no output to score
            out.append(rec)
            continue
        scene = scenes.setdefault(folder, load_scene(folder))
        robot = RobotConfig.uniform(int(s["arms"]))
        if rec.get("plan") is not None:
            plan = plan_from_object(rec["plan"], robot.num_arms)
        else:
            plan = parse_reply(rec.get("reply") or "", robot.num_arms)
        new = {**rec, "metrics": metrics_record(score_plan(scene, plan, robot))}
        new["parse_status"] = new["metrics"]["parse_status"]
        if "metrics_depth_lifted" in rec:
            new["metrics_depth_lifted"] = lifted_metrics(scene, plan, robot)
        changed += new != rec
        out.append(new)
    tmp = run_dir / (RECORDS + ".tmp")
    with tmp.open("w", encoding="utf-8") as fh:
        for rec in out:
            fh.write(json.dumps(rec, sort_keys=True) + "\n")
    os.replace(tmp, run_dir / RECORDS)
    return len(out), changed
