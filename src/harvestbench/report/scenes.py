"""The scenes a report shows images of (the scene browser's thumbnails, the qualitative figure),
each folder loaded at most once per report. Nothing else in a report reads a scene folder: the
tables and the failure analysis come from the records alone (docs/architecture.md), so a run
folder copied without its scenes reports everything but the images."""

from __future__ import annotations

from collections.abc import Iterator
from contextlib import contextmanager

from harvestbench.scene import Scene, SceneError

_OPEN: list[dict[str, Scene | None]] = []  # the scenes of the report being built (innermost last)


@contextmanager
def one_load_each() -> Iterator[None]:
    """While the block runs, `shown_scene` loads each folder once (the report's build)."""
    _OPEN.append({})
    try:
        yield
    finally:
        _OPEN.pop()


def shown_scene(folder: str | None) -> Scene | None:
    """The scene of `folder` for the images a report shows; None where there is no folder or it
    cannot be read (the report then shows no image of it)."""
    from harvestbench import scene as scene_module

    if folder is None:
        return None
    cache = _OPEN[-1] if _OPEN else {}
    if folder not in cache:
        try:
            cache[folder] = scene_module.load_scene(folder)
        except SceneError:
            cache[folder] = None
    return cache[folder]
