"""The gated combination of the shape and colour detectors (`shape+color`, the default since issue #30):
its depth gates, what it returns, and the rule that made it the default on the real ak-fuji scenes."""

from __future__ import annotations

import numpy as np
import pytest

from harvestbench.data.suites import ensure_ak_fuji, ensure_suite
from harvestbench.perception.color import ColorDetector
from harvestbench.perception.combined import GateParams, ShapeColorDetector, blended, readings
from harvestbench.perception.config import PerceptionConfig
from harvestbench.perception.pipeline import (
    DEFAULT_DETECTOR,
    Accuracy,
    RegionPrecision,
    accuracy,
    make_detector,
    make_segmenter,
    perceive,
    region_precision,
)
from harvestbench.perception.shape import ShapeDetector
from harvestbench.perception.types import Detection, iou
from harvestbench.scene import load_scene

FX = 600.0


def _gated() -> ShapeColorDetector:
    return ShapeColorDetector(ShapeDetector(FX), ColorDetector(FX), FX, GateParams())


def _canopy(z: float = 3.0) -> np.ndarray:
    """A depth image with readings everywhere (the canopy at `z` metres)."""
    return np.full((200, 300), z, np.float32)


def test_the_default_is_the_gated_combination_and_the_others_stay_selectable() -> None:
    assert DEFAULT_DETECTOR == "shape+color"
    assert PerceptionConfig().label == "Traditional (shape + depth + colour + box)"
    assert PerceptionConfig(detector="shape").label == "Traditional (shape + depth + box)"
    assert PerceptionConfig(detector="color").label == "Traditional (colour + box)"


def test_depth_gates_keep_a_fruit_sized_liftable_blob_in_the_canopy() -> None:
    det, depth = _gated(), _canopy()
    valid = np.isfinite(depth)
    # 8 cm at 3 m is 16 px: a 16 px box with a full mask passes every gate
    fruit = Detection((100.0, 80.0, 115.0, 95.0), 0.5, mask=np.ones((16, 16), bool))
    assert det.passes(fruit, depth, valid)
    # 1. under 30 % of its mask with readings: not liftable
    holed = depth.copy()
    holed[80:96, 100:112] = np.nan  # 12 of 16 columns without readings
    assert not det.passes(fruit, holed, np.isfinite(holed))
    # 2. too small (3 cm) or too large (16 cm) for a 6-10 cm fruit widened by 1 cm each side
    small = Detection((100.0, 80.0, 105.0, 85.0), 0.5, mask=np.ones((6, 6), bool))
    large = Detection((100.0, 60.0, 131.0, 91.0), 0.5, mask=np.ones((32, 32), bool))
    assert not det.passes(small, depth, valid) and not det.passes(large, depth, valid)
    # the same 16 px blob at 1.5 m is 4 cm: too small; at 6 m 16 cm: too large
    assert not det.passes(fruit, _canopy(1.5), valid) and not det.passes(fruit, _canopy(5.9), valid)
    # 3. against the sky: readings on the blob, none in the ring around it
    sky = np.full_like(depth, np.nan)
    sky[80:96, 100:116] = 3.0
    assert not det.passes(fruit, sky, np.isfinite(sky))
    # readings outside the lifting range (0.25-6 m) count as none
    far = np.full_like(depth, 7.0)
    far[0, 0], far[0, 1], far[0, 2] = 0.1, 0.3, 5.9
    assert np.flatnonzero(readings(far, GateParams())).tolist() == [1, 2]
    assert not det.passes(fruit, far, readings(far, GateParams()))


def test_blend_moves_the_shape_box_halfway_to_the_colour_box_and_takes_its_mask() -> None:
    shape = Detection((10.0, 10.0, 19.0, 19.0), 3.0)
    mask = np.zeros((14, 14), bool)
    mask[2:12, 2:12] = True
    colour = Detection((8.0, 8.0, 21.0, 21.0), 0.5, mask=mask)
    got = blended(shape, colour, 0.5, (100, 100))
    assert got.bbox == (9.0, 9.0, 20.0, 20.0) and got.score == 3.0
    assert got.mask is not None and got.mask.shape == (12, 12)
    # the colour mask in image coordinates: rows / columns 10-19, i.e. 1-10 of the new box
    expected = np.zeros((12, 12), bool)
    expected[1:11, 1:11] = True
    assert np.array_equal(got.mask, expected)
    assert blended(shape, colour, 0.0, (100, 100)).bbox == shape.bbox
    assert blended(shape, colour, 1.0, (100, 100)).bbox == colour.bbox
    # clipped to the image: the part of the colour mask outside it is dropped
    edge = blended(Detection((0.0, 0.0, 5.0, 5.0), 1.0), Detection((0.0, 0.0, 9.0, 9.0), 1.0), 0.5, (6, 6))
    assert edge.mask is not None and edge.mask.shape == (6, 6) and edge.mask.all()


class _Fixed:
    """A stand-in shape detector: always the same detections."""

    name = "fixed"

    def __init__(self, dets: list[Detection]) -> None:
        self.dets = dets

    def detect(self, rgb: np.ndarray, crop: str, depth: np.ndarray | None = None) -> list[Detection]:
        return list(self.dets)


def _red_disc(centre: tuple[int, int], radius: int) -> np.ndarray:
    """A green canopy image with one red disc."""
    rgb = np.zeros((200, 300, 3), np.uint8)
    rgb[...] = (40, 110, 40)
    yy, xx = np.mgrid[:200, :300]
    rgb[(yy - centre[1]) ** 2 + (xx - centre[0]) ** 2 <= radius * radius] = (200, 20, 20)
    return rgb


def test_a_gated_colour_blob_blends_the_one_shape_box_it_overlaps() -> None:
    # an 8 cm apple at 3 m: 16 px; the shape detector found a disc inside it, too small
    rgb, depth = _red_disc((100, 80), 8), _canopy()
    inner = Detection((95.0, 75.0, 105.0, 85.0), 2.0)
    det = ShapeColorDetector(_Fixed([inner]), ColorDetector(FX), FX, GateParams())
    colour = ColorDetector(FX).detect(rgb, "apple")
    assert len(colour) == 1 and iou(colour[0].bbox, inner.bbox) >= 0.3
    got = det.detect(rgb, "apple", depth)
    assert len(got) == 1
    assert got[0].bbox == tuple((a + b) / 2 for a, b in zip(inner.bbox, colour[0].bbox, strict=True))
    # blend 0: the shape box stays; without depth nothing passes the gates: the shape detections
    off = ShapeColorDetector(_Fixed([inner]), ColorDetector(FX), FX, GateParams(blend=0.0))
    assert [d.bbox for d in off.detect(rgb, "apple", depth)] == [inner.bbox]
    assert [d.bbox for d in det.detect(rgb, "apple", None)] == [inner.bbox]
    # a second shape detection on the same blob: it overlaps two, neither moves
    twin = Detection((97.0, 73.0, 107.0, 83.0), 2.0)
    assert [
        d.bbox for d in ShapeColorDetector(_Fixed([inner, twin]), ColorDetector(FX), FX).detect(rgb, "apple", depth)
    ] == [
        inner.bbox,
        twin.bbox,
    ]
    # no shape detection: the gated colour blob is added
    assert [d.bbox for d in ShapeColorDetector(_Fixed([]), ColorDetector(FX), FX).detect(rgb, "apple", depth)] == [
        colour[0].bbox
    ]


def _pale_discs(centres: list[tuple[int, int]], radius: int = 8) -> np.ndarray:
    """A 640 x 480 grey-green image with pale orange discs (after white balance: hue 13, saturation about
    96, under the apple rule's floor of 105 and over 0.76 x it)."""
    rgb = np.zeros((480, 640, 3), np.uint8)
    rgb[...] = (90, 100, 90)
    yy, xx = np.mgrid[:480, :640]
    for cx, cy in centres:
        rgb[(yy - cy) ** 2 + (xx - cx) ** 2 <= radius * radius] = (160, 140, 100)
    return rgb


def test_a_rare_pale_blob_is_added_and_a_common_one_is_not() -> None:
    depth = np.full((480, 640), 3.0, np.float32)
    one = _pale_discs([(100, 80)])  # 201 px: 0.07 % of the image
    assert ColorDetector(FX).detect(one, "apple") == []  # too pale for the colour rule
    got = ShapeColorDetector(_Fixed([]), ColorDetector(FX), FX).detect(one, "apple", depth)
    assert len(got) == 1 and iou(got[0].bbox, (92.0, 72.0, 108.0, 88.0)) >= 0.7
    # without the pale source (pale_saturation 0) or without depth: nothing
    assert (
        ShapeColorDetector(_Fixed([]), ColorDetector(FX), FX, GateParams(pale_saturation=0)).detect(one, "apple", depth)
        == []
    )
    assert ShapeColorDetector(_Fixed([]), ColorDetector(FX), FX).detect(one, "apple", None) == []
    # the same colour over many discs (2.4 % of the image) is no rare colour: none is added
    many = _pale_discs([(20 + 40 * i, 20 + 40 * j) for i in range(12) for j in range(3)])
    assert ShapeColorDetector(_Fixed([]), ColorDetector(FX), FX).detect(many, "apple", depth) == []
    # a shape detection on the pale disc: the pale blob moves its box instead of adding one
    inner = Detection((95.0, 75.0, 105.0, 85.0), 2.0)
    moved = ShapeColorDetector(_Fixed([inner]), ColorDetector(FX), FX).detect(one, "apple", depth)
    assert len(moved) == 1 and moved[0].bbox == tuple((a + b) / 2 for a, b in zip(inner.bbox, got[0].bbox, strict=True))


@pytest.mark.real_data
def test_combination_is_every_shape_detection_plus_gated_colour_ones() -> None:
    scene = load_scene(ensure_ak_fuji()[0])
    rgb, depth = scene.rgb(), scene.depth_m()
    assert depth is not None
    combined = make_detector("shape+color", scene)
    assert isinstance(combined, ShapeColorDetector)
    shape = make_detector("shape", scene).detect(rgb, scene.crop, depth)
    colour = make_detector("color", scene).detect(rgb, scene.crop, depth)
    pale = combined.pale.detect(rgb, scene.crop, depth)
    got = combined.detect(rgb, scene.crop, depth)
    valid = readings(depth, GateParams())
    # kept: every shape detection, then the gated colour ones that overlap none
    free = [d for d in colour if all(iou(d.bbox, e.bbox) < 0.3 for e in shape)]
    base = shape + [d for d in free if combined.passes(d, depth, valid)]
    assert len(base) > len(shape), "no colour detection passed on a real scene"
    assert len(base) < len(shape) + len(free)  # the gates reject some
    # each moved halfway to the first gated colour (then pale) blob that overlaps it and no other kept
    # one (a strict blob moves shape detections only: it overlaps itself when kept)
    moved = 0
    for k, (d, b) in enumerate(zip(got[: len(base)], base, strict=True)):
        single = [
            c
            for c in colour + pale
            if [iou(c.bbox, e.bbox) >= 0.3 for e in base].count(True) == 1
            and iou(c.bbox, b.bbox) >= 0.3
            and c is not b
            and combined.passes(c, depth, valid)
        ]
        assert d.bbox == (blended(b, single[0], 0.5, depth.shape).bbox if single else b.bbox), k
        moved += bool(single)
    assert moved, "no box blended on a real scene"
    # the rest: pale blobs overlapping nothing kept, gated
    for d in got[len(base) :]:
        assert any(d.bbox == q.bbox for q in pale) and combined.passes(d, depth, valid)
        assert all(iou(d.bbox, e.bbox) < 0.3 for e in got[: len(base)])
    # without depth no colour detection can pass the gates: the shape detector's detections
    no_depth = combined.detect(rgb, scene.crop, None)
    assert [d.bbox for d in no_depth] == [d.bbox for d in make_detector("shape", scene).detect(rgb, scene.crop)]


@pytest.mark.real_data
def test_default_rule_on_ak_fuji_higher_recall_at_region_precision_over_0_6() -> None:
    """docs/perception.md: recall 0.817 (85 of 104) at labelled-region precision 0.630 (85 / 135), against
    the shape detector's 0.779 at 0.757; floors just under the measured values."""
    accs, regions = [], []
    for folder in ensure_ak_fuji():
        scene = load_scene(folder)
        result = perceive(scene, make_detector("shape+color", scene), make_segmenter("box"))
        accs.append(accuracy(result, scene))
        regions.append(region_precision(result, scene))
    pooled, region = Accuracy.pooled(accs), RegionPrecision.pooled(regions)
    assert pooled.recall >= 0.81 and region.precision >= 0.62, (pooled.to_json(), region.to_json())
    assert pooled.recall > 0.779 and region.precision >= 0.6  # the rule: above the shape detector's recall
    assert float(np.median(pooled.errors_m)) <= 0.02


def test_combination_on_the_tuning_scenes() -> None:
    """Synthetic scenes 0-19 (where the gates were set; rules 4 and 5 were set on them and on scenes
    60-199): measured apple P 0.780, recall 0.983 / 0.973 at >= 80 % / 50-80 % visible; citrus P 0.910,
    1.000 / 1.000."""
    floors = {"synthetic-apple": (0.97, 0.95, 0.77), "synthetic-citrus": (0.99, 0.99, 0.90)}
    for suite, (r80, r50, precision) in floors.items():
        accs = []
        for folder in ensure_suite(suite, 20):
            scene = load_scene(folder)
            accs.append(accuracy(perceive(scene, make_detector("shape+color", scene), make_segmenter("box")), scene))
        pooled = Accuracy.pooled(accs)
        by = pooled.recall_by_visibility()
        assert by[">=80%"]["recall"] >= r80 and by["50-80%"]["recall"] >= r50, (suite, by)
        assert pooled.precision >= precision, (suite, pooled.to_json())
