"""Where model weights come from: a local folder, or the Hugging Face cache (never the network)."""

from __future__ import annotations

from pathlib import Path
from typing import Any


class WeightsError(RuntimeError):
    """Weights (or the packages to run them) are missing; the message is one line."""


# Two steps, as the README says: an unpinned torch (what the extra alone would pull) is a multi-GB CUDA build.
PERCEPTION_INSTALL = "pip install torch==2.13.0 && pip install 'harvestbench[perception]'"


def require_torch() -> None:
    try:
        import torch  # noqa: F401
        import transformers  # noqa: F401
    except ImportError as exc:
        raise WeightsError(
            f"{exc.name} is not installed; install torch's CPU build first, then the perception extra: "
            f"{PERCEPTION_INSTALL}"
        ) from None


def looks_like_path(weights: str) -> bool:
    """A folder path rather than a Hugging Face id (`owner/name`: one slash, no leading dot, tilde or slash)."""
    return (
        weights.startswith(("/", ".", "~"))
        or "\\" in weights
        or weights.count("/") != 1
        or weights.endswith("/")
        or Path(weights).exists()
    )


def cached_model(model_id: str) -> bool:
    """Whether a model id has a config.json in the local Hugging Face cache."""
    try:
        from huggingface_hub import try_to_load_from_cache
    except ImportError:
        return False
    return isinstance(try_to_load_from_cache(model_id, "config.json"), str)


def missing_weights(weights: str, flag: str, what: str) -> str | None:
    """A one-line reason when `weights` is neither an existing folder nor a cached model id, else None."""
    if looks_like_path(weights):
        path = Path(weights).expanduser()
        if not path.is_dir():
            return f"{what} weights folder {weights} not found (check {flag})"
        if not (path / "config.json").is_file():
            return f"{what} weights folder {weights} has no config.json (a folder saved by save_pretrained; {flag})"
        return None
    if not cached_model(weights):
        return (
            f"{what} weights {weights!r}: no such folder, and no such model id in the Hugging Face cache; "
            f"pass {flag} DIR (a folder saved by save_pretrained; write ./{weights} for a relative folder) "
            f"or download the model first (huggingface-cli download {weights})"
        )
    return None


def load_pretrained(cls: Any, weights: str | None, default_id: str, what: str, flag: str = "--weights") -> Any:
    """`cls.from_pretrained` from a folder or a cached model id, offline; one-line error when absent.

    `flag` names the option the user passes these weights with (in error messages).
    """
    source = weights or default_id
    if weights is not None and looks_like_path(weights):
        reason = missing_weights(weights, flag, what)
        if reason is not None:
            raise WeightsError(reason)
        source = str(Path(weights).expanduser())
    try:
        return cls.from_pretrained(source, local_files_only=True)
    except (OSError, ValueError) as exc:
        where = f"folder {source}" if Path(source).exists() else f"model {source!r} in the Hugging Face cache"
        first = str(exc).strip().splitlines()[0] if str(exc).strip() else type(exc).__name__
        raise WeightsError(
            f"{what} weights not found ({where}): pass {flag} DIR or download them first "
            f"(huggingface-cli download {default_id}); {first}"
        ) from None
