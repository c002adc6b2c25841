"""The crop table: one profile per crop, read by every consumer (the prompt's size prior, the
open-vocabulary detector's query, the colour detector's rule, perception's size priors, and the
synthetic renderer's appearance). An unknown crop is an error naming the known ones; adding a
crop is one `register_crop` call (docs/extending.md)."""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from typing import Literal

import numpy as np

from harvestbench.table import Table

Colors = tuple[np.ndarray, np.ndarray, float, float, float]  # ground colour, blush, blush amount, stripes, gloss


@dataclass(frozen=True)
class ColorRule:
    """Fruit colour in OpenCV HSV (hue 0-179): hue ranges with a minimum saturation, and hue
    ranges where sunlit skin keeps its hue at lower saturation (highlights)."""

    hues: tuple[tuple[int, int], ...]
    s_min: float
    highlight_hues: tuple[tuple[int, int], ...] = ()


@dataclass(frozen=True)
class CropProfile:
    name: str
    # of a ripe fruit: the prompt's size prior (docs/spec.md section 7), perception's
    diameter_range_m: tuple[float, float]
    query: str  # the open-vocabulary detector's text query
    color: ColorRule
    colors: Callable[[np.random.Generator], Colors]  # synthetic appearance of one fruit
    pale_blush: tuple[float, float, float]  # the faint side colour of pale (night-flash) fruit
    texture: Literal["lenticels", "dimples"]  # lenticels and a stem cavity, or a dimpled peel
    grain: float  # peel texture strength


def _apple_colors(rng: np.random.Generator) -> Colors:
    base = np.array([0.72, 0.74, 0.28]) * rng.uniform(0.85, 1.05)  # yellow-green ground colour
    blush = np.array([0.62, 0.07, 0.07]) * rng.uniform(0.75, 1.1)
    return base, blush, float(rng.uniform(0.05, 1.0)), float(rng.uniform(0.0, 0.6)), 0.9


def _citrus_colors(rng: np.random.Generator) -> Colors:
    ripeness = rng.uniform(0.0, 1.0)  # 0 green-orange, 1 orange
    base = np.array([0.55, 0.55, 0.10]) * (1 - ripeness) + np.array([0.95, 0.52, 0.06]) * ripeness
    blush = np.array([0.98, 0.45, 0.04])
    return base * rng.uniform(0.9, 1.05), blush, float(ripeness * 0.3), 0.0, 0.45


CROPS: Table[CropProfile] = Table("crop")


def register_crop(profile: CropProfile, *, replace: bool = False) -> CropProfile:
    """Add a crop under its profile's name: scenes with `"crop": "<name>"` then work in every
    command. A name taken is an error unless `replace`."""
    return CROPS.register(profile.name, profile, replace=replace)


# The paper's prompt prior ("6-10 cm") for both crops it studies.
register_crop(CropProfile(
    "apple", (0.06, 0.10), "ripe apple.", ColorRule(((0, 30), (165, 179)), 105.0, ((0, 10), (168, 179))),
    _apple_colors, (0.88, 0.66, 0.62), "lenticels", 0.02,
))  # fmt: skip
register_crop(CropProfile(
    "citrus", (0.06, 0.10), "ripe citrus fruit.", ColorRule(((5, 32),), 150.0),
    _citrus_colors, (0.92, 0.86, 0.52), "dimples", 0.035,
))  # fmt: skip


def crop_profile(name: str) -> CropProfile:
    """The profile of a crop; an unknown crop is an error (a ValueError) naming the known ones."""
    return CROPS[name]
