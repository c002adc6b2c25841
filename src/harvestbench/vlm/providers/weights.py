"""A local weights folder for the in-process provider (`transformers_local.py`), without torch:
its options and their defaults, the check that it can be loaded (run before any sample), and
the fingerprint that goes in the response cache key (other weights never hit it)."""

from __future__ import annotations

import hashlib
import json
import os
from pathlib import Path
from typing import Any, Literal

from pydantic import BaseModel, ConfigDict, Field, ValidationError

WEIGHT_SUFFIXES = (".safetensors", ".bin", ".pt", ".pth", ".gguf")
WHOLE_BYTES = 64 * 2**20  # a weight file up to this size is hashed whole; a larger one by its header and size
TEMPLATE_FILES = ("chat_template.jinja", "chat_template.json")
TEMPLATE_CONFIGS = ("processor_config.json", "tokenizer_config.json", "preprocessor_config.json")


class LocalOptions(BaseModel):
    """A `provider: transformers` entry's `options` (docs/spec.md section 8.3), each with its default."""

    model_config = ConfigDict(extra="forbid")
    # None: bfloat16 on GPU, float32 on CPU
    dtype: Literal["auto", "bfloat16", "float16", "float32", "float64"] | None = None
    # None: the first GPU, else the CPU; "auto" shards one copy over all GPUs (needs `accelerate`)
    device_map: str | dict[str, Any] | None = None
    attn_implementation: Literal["sdpa", "eager", "flash_attention_2"] = "sdpa"
    min_pixels: int | None = Field(default=None, ge=1)  # image size bounds, where the processor takes them
    max_pixels: int | None = Field(default=None, ge=1)
    seed: int = 0  # for sampling (temperature > 0); greedy decoding needs none
    num_gpus: float = Field(default=1.0, ge=0)  # per Ray actor, on a cluster with GPUs
    num_cpus: float = Field(default=1.0, gt=0)  # per Ray actor, on a cluster without GPUs

    def identity(self) -> dict[str, Any]:
        """What of the options decides a reply (the cache key's share): not where it runs."""
        return self.model_dump(mode="json", exclude={"device_map", "num_gpus", "num_cpus"})


def local_options(raw: dict[str, Any], name: str) -> LocalOptions:
    """The entry's options, checked; a `device_map` without the `accelerate` package that
    `transformers` shards with is an error here, before any sample runs (the lock leaves it out)."""
    import importlib.util

    try:
        options = LocalOptions.model_validate(raw)
    except ValidationError as exc:
        e = exc.errors()[0]
        raise ValueError(f"{name}: options.{'.'.join(str(p) for p in e['loc'])}: {e['msg']}") from None
    if options.device_map is not None and importlib.util.find_spec("accelerate") is None:
        raise ValueError(
            f"{name}: options.device_map {options.device_map!r} needs the accelerate package, which is not "
            "installed (pip install accelerate), or leave device_map out to load one copy on one device"
        )
    return options


def weight_files(folder: Path) -> list[Path]:
    return sorted(p for p in folder.iterdir() if p.is_file() and p.name.endswith(WEIGHT_SUFFIXES))


def has_chat_template(folder: Path) -> bool:
    """Whether the folder's processor or tokenizer carries a chat template (a file of its own, or
    `chat_template` in its processor or tokenizer config)."""
    if any((folder / name).is_file() for name in TEMPLATE_FILES):
        return True
    for name in TEMPLATE_CONFIGS:
        path = folder / name
        if path.is_file():
            try:
                if json.loads(path.read_text(encoding="utf-8")).get("chat_template"):
                    return True
            except (ValueError, AttributeError):
                continue
    return False


def folder_problem(folder: str | None, env: str | None = None) -> str | None:
    """Why a weights folder cannot be loaded (one line), or None when it can: not given, not a
    directory, unreadable, no `config.json` with a `model_type`, no weight file, no chat template."""
    if not folder:
        return f"no weights folder ({env} unset)" if env else "no weights folder (give weights: or weights_env:)"
    path = Path(folder).expanduser()
    if not path.is_dir():
        return f"weights folder {path} is not a directory"
    try:
        config = json.loads((path / "config.json").read_text(encoding="utf-8"))
        files = weight_files(path)
    except FileNotFoundError:
        return f"weights folder {path} has no config.json"
    except (OSError, ValueError) as exc:
        return f"weights folder {path} cannot be read ({type(exc).__name__}: {exc})"
    if not isinstance(config, dict) or not config.get("model_type"):
        return f"weights folder {path}: config.json names no model_type"
    if not files:
        return f"weights folder {path} has no weight file ({', '.join(WEIGHT_SUFFIXES)})"
    unreadable = [p.name for p in files if not os.access(p, os.R_OK)]
    if unreadable:
        return f"weights folder {path}: cannot read {', '.join(unreadable)}"
    if not has_chat_template(path):
        return (
            f"weights folder {path}: its processor has no chat template "
            "(chat_template.jinja, or chat_template in its processor or tokenizer config)"
        )
    return None


def _weight_digest(path: Path, h: Any) -> None:
    """A weight file into the hash: whole when small, else its size and its safetensors header."""
    size = path.stat().st_size
    h.update(f"{path.name}:{size}\n".encode())
    with path.open("rb") as f:
        if size <= WHOLE_BYTES:
            for block in iter(lambda: f.read(2**20), b""):
                h.update(block)
        elif path.suffix == ".safetensors":
            n = int.from_bytes(f.read(8), "little")
            h.update(f.read(min(n, WHOLE_BYTES)))


def fingerprint(folder: str, options: LocalOptions) -> str:
    """A hash of what decides a reply besides the request: the folder's config, generation config,
    weight index and processor files (tokenizer, chat template, image processor), each weight
    file's size and header (small ones whole), and the options that change the arithmetic."""
    path = Path(folder).expanduser()
    h = hashlib.sha256()
    for p in sorted(path.iterdir()):
        if p.is_file() and not p.name.endswith(WEIGHT_SUFFIXES) and p.suffix in (".json", ".jinja", ".txt", ".model"):
            h.update(f"{p.name}\n".encode())
            h.update(p.read_bytes())
    for p in weight_files(path):
        _weight_digest(p, h)
    h.update(json.dumps(options.identity(), sort_keys=True).encode())
    return h.hexdigest()[:32]
