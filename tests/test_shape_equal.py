"""The faster shape detector gives the same detections as the one before it (issue #30).

The fixture (`tests/data/shape_detections.json`) holds the detections of the detector at commit
080cf01 on the first 20 scenes of each synthetic suite and on the four ak-fuji scenes; see
`tests/shape_fixture.py` for how it was written.
"""

from __future__ import annotations

import json
from typing import Any

import pytest

from shape_fixture import FIXTURE, scene_records


def _load() -> dict[str, list[dict[str, Any]]]:
    data: dict[str, list[dict[str, Any]]] = json.loads(FIXTURE.read_text(encoding="utf-8"))["suites"]
    return data


@pytest.mark.parametrize("suite", ["synthetic-apple", "synthetic-citrus", "ak-fuji"])
def test_shape_detections_equal_the_fixture(suite: str) -> None:
    want = _load()[suite]
    got = scene_records(suite)
    assert [s["scene"] for s in got] == [s["scene"] for s in want]
    for g, w in zip(got, want, strict=True):
        assert g["images_sha1"] == w["images_sha1"], f"{g['scene']}: the scene's images changed, not the detector"
        assert len(g["detections"]) == len(w["detections"]), (g["scene"], g["detections"], w["detections"])
        for k, (dg, dw) in enumerate(zip(g["detections"], w["detections"], strict=True)):
            where = f"{g['scene']} detection {k}"
            assert dg["bbox"] == pytest.approx(dw["bbox"], rel=0, abs=1e-9), where
            assert dg["score"] == pytest.approx(dw["score"], rel=1e-5), where
            assert (dg["mask_shape"], dg["mask_sha1"]) == (dw["mask_shape"], dw["mask_sha1"]), where


def test_the_fixture_holds_every_scene() -> None:
    data = _load()
    assert [len(data[s]) for s in ("synthetic-apple", "synthetic-citrus", "ak-fuji")] == [20, 20, 4]
    assert sum(len(s["detections"]) for s in data["synthetic-apple"]) == 114  # docs/perception.md
    assert sum(len(s["detections"]) for s in data["synthetic-citrus"]) == 122
    assert sum(len(s["detections"]) for s in data["ak-fuji"]) == 131
