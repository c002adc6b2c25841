"""Rough prompt-token estimates for --dry-run (what a run would send, before sending it).

Text: about 4 characters a token. Images, by each provider's published rule of thumb (the
provider table, `vlm/providers/table.py`, says which rule a provider uses): OpenAI high
detail (85 + 170 per 512 px tile after fitting 2048 and a 768 px short side), Anthropic
(width x height / 750 after fitting 1568 px), Gemini (258 per 768 px tile), OpenAI-compatible
servers as Qwen2.5-VL (one token per 28 x 28 px patch). These are estimates, labelled as such;
the run records the tokens the provider reports. The rules import nothing of the package: the
table imports them, and a caller passes the rule of its provider (`ProviderSpec.image_tokens`).
"""

from __future__ import annotations

import math
from collections.abc import Callable


def openai_image_tokens(width: int, height: int) -> int:
    s = min(1.0, 2048 / max(width, height))
    w, h = width * s, height * s
    s = min(1.0, 768 / min(w, h))
    w, h = w * s, h * s
    return 85 + 170 * math.ceil(w / 512) * math.ceil(h / 512)


def anthropic_image_tokens(width: int, height: int) -> int:
    s = min(1.0, 1568 / max(width, height))
    return math.ceil(width * s * height * s / 750)


def gemini_image_tokens(width: int, height: int) -> int:
    if max(width, height) <= 384:
        return 258
    return 258 * math.ceil(width / 768) * math.ceil(height / 768)


def patch_image_tokens(width: int, height: int) -> int:
    return math.ceil(width / 28) * math.ceil(height / 28)


def no_image_tokens(width: int, height: int) -> int:
    return 0


def prompt_tokens(image_tokens: Callable[[int, int], int], text: str, images: list[tuple[int, int]]) -> int:
    """Text at 4 characters a token plus each (width, height) image by the provider's rule."""
    return math.ceil(len(text) / 4) + sum(image_tokens(w, h) for w, h in images)
