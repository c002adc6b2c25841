"""Shared fixtures: small hand-made scenes, real synthetic scenes rendered once per session, and a
misbehaving model server."""

from __future__ import annotations

from collections.abc import Iterator, Sequence
from pathlib import Path

import pytest

from fault_client import FaultServer, running
from harvestbench.data.suites import write_synthetic_scene
from harvestbench.data.synth import SynthConfig
from harvestbench.scene import Scene

CAMERA = {"fx": 600.0, "fy": 600.0, "cx": 320.0, "cy": 240.0, "width": 640, "height": 480}


def make_scene(
    centers: Sequence[Sequence[float]],
    bboxes: Sequence[Sequence[float] | None] | None = None,
    detach: Sequence[float | None] | None = None,
    scene_id: str = "hand",
) -> Scene:
    """A scene with no files, for metric tests."""
    fruits = []
    for i, c in enumerate(centers):
        f: dict[str, object] = {"id": f"f{i}", "center": list(c), "diameter_m": 0.08}
        if bboxes is not None and bboxes[i] is not None:
            f["bbox"] = list(bboxes[i])  # type: ignore[arg-type]
        if detach is not None and detach[i] is not None:
            f["detach_time_s"] = detach[i]
        fruits.append(f)
    return Scene.model_validate(
        {
            "schema": "harvestbench.scene/1",
            "id": scene_id,
            "crop": "apple",
            "camera": CAMERA,
            "fruits": fruits,
        }
    )


@pytest.fixture(scope="session")
def synth_dir(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """Six real synthetic scenes (both crops, the three fruit-count groups) on disk."""
    root = tmp_path_factory.mktemp("synth")
    for crop in ("apple", "citrus"):
        for i, group in enumerate(((2, 4), (5, 10), (11, 16))):
            cfg = SynthConfig(crop=crop, fruits=group)  # type: ignore[arg-type]
            write_synthetic_scene(cfg, 11, i, f"{crop}-{i}", root / f"{crop}-{i}")
    return root


@pytest.fixture(autouse=True)
def _isolated_cache(tmp_path_factory: pytest.TempPathFactory, monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setenv("HARVESTBENCH_CACHE", str(tmp_path_factory.getbasetemp() / "cache"))


@pytest.fixture()
def fault_server(tmp_path: Path) -> Iterator[FaultServer]:
    """A misbehaving model server (tests/fault_server.py) in its own process."""
    yield from running(tmp_path)
