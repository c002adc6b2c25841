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


def test_box_sums_equal_the_box_filter() -> None:
    """The integral-image box means the faster score reads at chosen pixels are OpenCV's, bit for bit:
    Lab planes (integers; multiples of 2^-26), their squares (int64 sums), depth in metres with holes."""
    import numpy as np

    from harvestbench.perception.shape_score import BoxSums, box_mean

    rng = np.random.default_rng(3)
    l8 = rng.integers(0, 256, (120, 160)).astype(np.float32)
    lum = l8 * np.float32(100.0 / 255.0)
    depth = np.where(rng.random((120, 160)) < 0.3, 0, rng.uniform(0.25, 6.0, (120, 160))).astype(np.float32)
    ys, xs = np.divmod(rng.choice(120 * 160, 500, replace=False), 160)
    for img in (l8 - 128, lum, lum * lum, depth, (depth > 0).astype(np.float32)):
        sums = BoxSums(img, 20)
        assert sums.sums is not None
        for half in (1, 4, 11, 20):
            got = sums.mean(half, ys, xs)
            assert got.dtype == np.float32 and np.array_equal(got, box_mean(img, half)[ys, xs]), half
    assert BoxSums(lum * lum, 20).sums.dtype == np.int64  # type: ignore[union-attr]
