"""The crops the benchmark knows, one profile each: the table every consumer reads."""

from __future__ import annotations

from dataclasses import dataclass


@dataclass(frozen=True)
class CropProfile:
    name: str
    diameter_range_m: tuple[float, float]  # of a ripe fruit: the prompt's size prior (SPEC 7)


CROPS: dict[str, CropProfile] = {
    # The paper's prompt prior ("6-10 cm") for both crops it studies.
    "apple": CropProfile("apple", (0.06, 0.10)),
    "citrus": CropProfile("citrus", (0.06, 0.10)),
}


def crop_profile(name: str) -> CropProfile:
    """The profile of a crop; an unknown crop is an error naming the known ones."""
    try:
        return CROPS[name]
    except KeyError:
        raise ValueError(f"unknown crop {name!r}; known crops: {', '.join(CROPS)}") from None
