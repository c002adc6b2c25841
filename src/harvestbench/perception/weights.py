"""Where model weights come from: a local folder, or the Hugging Face cache (never the network)."""

from __future__ import annotations

from pathlib import Path
from typing import Any


class WeightsError(RuntimeError):
    """Weights (or the packages to run them) are missing; the message is one line."""


def require_torch() -> None:
    try:
        import torch  # noqa: F401
        import transformers  # noqa: F401
    except ImportError as exc:
        raise WeightsError(
            f"{exc.name} is not installed; install the perception extra: pip install 'harvestbench[perception]'"
        ) from None


def load_pretrained(cls: Any, weights: str | None, default_id: str, what: str) -> Any:
    """`cls.from_pretrained` from a folder or a cached model id, offline; one-line error when absent."""
    source = weights or default_id
    if weights is not None and not Path(weights).exists() and "/" not in weights:
        raise WeightsError(f"{what} weights: {weights} is neither a folder nor a model id")
    try:
        return cls.from_pretrained(source, local_files_only=True)
    except (OSError, ValueError) as exc:
        where = f"folder {source}" if Path(source).exists() else f"model {source!r} in the Hugging Face cache"
        first = str(exc).strip().splitlines()[0] if str(exc).strip() else type(exc).__name__
        raise WeightsError(
            f"{what} weights not found ({where}): pass --weights DIR or download them first "
            f"(huggingface-cli download {default_id}); {first}"
        ) from None
