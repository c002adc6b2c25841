"""The oracle route's perception: detect -> segment -> lift, and its accuracy against ground truth."""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any

import numpy as np

from harvestbench.crops import crop_profile
from harvestbench.perception.lift import LiftParams, LiftStats, lift_masks, warm_up
from harvestbench.perception.types import Detection, Detector, Segmenter, box_slices, iou
from harvestbench.robot import Point
from harvestbench.scene import Scene, SceneError
from harvestbench.table import Table

if TYPE_CHECKING:
    from harvestbench.perception.color import ColorDetector

# The open-vocabulary detectors (transformers checkpoints): they take `weights` and the thresholds.
OPEN_VOCAB_DETECTORS = ("grounding-dino", "owlv2", "owlvit", "open-vocab")
# Chosen on the real ak-fuji scenes (docs/perception.md): the higher recall at labelled-tree precision >= 0.6
# (the gated shape + colour combination 0.817 at 0.630, shape 0.779 at 0.757, colour 0.462 at 0.298);
# `shape` and `color` stay selectable.
DEFAULT_DETECTOR = "shape+color"


@dataclass(frozen=True)
class DetectorSpec:
    """A detector: its label in the Traditional row name, and how to build it for a scene from a
    weights folder and options (the open-vocabulary detectors' `weights` and thresholds; None and
    {} for every other detector, which builds itself from the scene)."""

    label: str
    make: Callable[[Scene, str | None, dict[str, Any]], Detector]
    weights: bool = False  # built from a weights folder (`perception.weights`, the thresholds), once per process


@dataclass(frozen=True)
class SegmenterSpec:
    """A segmenter: its label in the Traditional row name, and how to build it from a weights
    folder (SAM2's `sam2_weights`; None for every other segmenter)."""

    label: str
    make: Callable[[str | None], Segmenter]
    weights: bool = False  # built from a weights folder (`perception.sam2_weights`), once per process


def _color(scene: Scene, weights: str | None, options: dict[str, Any]) -> ColorDetector:
    from harvestbench.perception.color import ColorDetector, ColorParams

    return ColorDetector(scene.camera.fx, ColorParams(depth_prior_m=scene.depth_prior()))


def _shape(scene: Scene, weights: str | None, options: dict[str, Any]) -> Detector:
    from harvestbench.perception.shape import ShapeDetector, ShapeParams

    return ShapeDetector(scene.camera.fx, ShapeParams.for_crop(scene.crop, depth_prior_m=scene.depth_prior()))


def _shape_color(scene: Scene, weights: str | None, options: dict[str, Any]) -> Detector:
    from harvestbench.perception.combined import GateParams, ShapeColorDetector

    gates = GateParams(diameter_range_m=crop_profile(scene.crop).diameter_range_m)
    return ShapeColorDetector(_shape(scene, None, {}), _color(scene, None, {}), scene.camera.fx, gates)


def _open_vocab(name: str) -> Callable[[Scene, str | None, dict[str, Any]], Detector]:
    def make(scene: Scene, weights: str | None, options: dict[str, Any]) -> Detector:
        from harvestbench.perception.open_vocab import OpenVocabDetector

        return OpenVocabDetector.load(weights, name=name, **options)

    return make


def _box(weights: str | None) -> Segmenter:
    from harvestbench.perception.box import BoxSegmenter

    return BoxSegmenter()


def _sam2(weights: str | None) -> Segmenter:
    from harvestbench.perception.sam2 import Sam2Segmenter

    return Sam2Segmenter.load(weights)


DETECTORS: Table[DetectorSpec] = Table("detector")
SEGMENTERS: Table[SegmenterSpec] = Table("segmenter")


def register_detector(name: str, spec: DetectorSpec, *, replace: bool = False) -> DetectorSpec:
    """Add a detector: a run config's `perception: {detector: name}` and `harvestbench perceive
    --detector name` then use it. A name taken is an error unless `replace`."""
    return DETECTORS.register(name, spec, replace=replace)


def register_segmenter(name: str, spec: SegmenterSpec, *, replace: bool = False) -> SegmenterSpec:
    """Add a segmenter (`perception: {segmenter: name}`). A name taken is an error unless `replace`."""
    return SEGMENTERS.register(name, spec, replace=replace)


register_detector("shape", DetectorSpec("shape + depth", _shape))
register_detector("color", DetectorSpec("colour", _color))
register_detector("shape+color", DetectorSpec("shape + depth + colour", _shape_color))
for _name, _label in (("grounding-dino", "GroundingDINO"), ("owlv2", "OWLv2"), ("owlvit", "OWL-ViT"),
                      ("open-vocab", "open-vocabulary")):  # fmt: skip
    register_detector(_name, DetectorSpec(_label, _open_vocab(_name), weights=True))
register_segmenter("box", SegmenterSpec("box", _box))
register_segmenter("sam2", SegmenterSpec("SAM2", _sam2, weights=True))


@dataclass
class PerceptionResult:
    scene_id: str
    detections: list[Detection]
    stats: LiftStats
    seconds: dict[str, float] = field(default_factory=dict)

    @property
    def centers(self) -> list[Point]:
        return [d.center for d in self.detections if d.center is not None]

    def to_json(self) -> dict[str, Any]:
        return {
            "scene": self.scene_id,
            "detections": [d.to_json() for d in self.detections],
            "lifting": self.stats.to_json(),
            "seconds": {k: round(v, 4) for k, v in self.seconds.items()},
        }


def make_detector(name: str, scene: Scene, weights: str | None = None, **options: Any) -> Detector:
    """A detector by name; `weights` and `options` (box_threshold, text_threshold, nms_iou) apply to the
    open-vocabulary detectors."""
    return DETECTORS[name].make(scene, weights, options)


def make_segmenter(name: str, weights: str | None = None) -> Segmenter:
    return SEGMENTERS[name].make(weights)


def lift_detections(
    detections: list[Detection], depth: np.ndarray, scene: Scene, params: LiftParams | None = None
) -> tuple[list[Detection], LiftStats]:
    params = params or LiftParams.for_crop(scene.crop)
    stats = LiftStats()
    masks = []
    for det in detections:
        rows, cols = box_slices(det.bbox, depth.shape)
        mask = det.mask
        if mask is None or mask.shape != (rows.stop - rows.start, cols.stop - cols.start):
            mask = np.ones((rows.stop - rows.start, cols.stop - cols.start), bool)
        masks.append((mask, (rows.start, cols.start)))
    out = []
    for det, lifted in zip(detections, lift_masks(masks, depth, scene.camera, params), strict=True):
        if isinstance(lifted, str):
            stats.dropped[lifted] += 1
            out.append(Detection(det.bbox, det.score, det.mask, dropped=lifted))
        else:
            stats.lifted += 1
            out.append(Detection(det.bbox, det.score, det.mask, lifted.center, lifted.radius_m))
    return out, stats


def perceive(
    scene: Scene, detector: Detector, segmenter: Segmenter, params: LiftParams | None = None
) -> PerceptionResult:
    import time

    depth = scene.depth_m()
    if depth is None:
        raise SceneError(f"{scene.id}: the perception route needs a depth image; the scene has none")
    rgb = scene.rgb()
    warm_up()  # the process's one-off clustering set-up is not this scene's lifting time
    t0 = time.perf_counter()
    dets = detector.detect(rgb, scene.crop, depth)
    t1 = time.perf_counter()
    dets = segmenter.segment(rgb, scene.crop, dets)
    t2 = time.perf_counter()
    dets, stats = lift_detections(dets, depth, scene, params)
    t3 = time.perf_counter()
    return PerceptionResult(scene.id, dets, stats, {"detect": t1 - t0, "segment": t2 - t1, "lift": t3 - t2})


# Visible-fraction classes of ground-truth fruit (KITTI-style): (label, lowest visibility), highest first;
# a fruit without a `visibility` is "unknown".
VISIBILITY_CLASSES: tuple[tuple[str, float], ...] = ((">=80%", 0.8), ("50-80%", 0.5), ("30-50%", 0.3), ("<30%", 0.0))
UNKNOWN_VISIBILITY = "unknown"


def visibility_class(visibility: float | None) -> str:
    """The visible-fraction class of a fruit (`UNKNOWN_VISIBILITY` when its visibility is not known)."""
    if visibility is None:
        return UNKNOWN_VISIBILITY
    return next(label for label, lo in VISIBILITY_CLASSES if visibility >= lo)


@dataclass(frozen=True)
class Accuracy:
    """Detection accuracy at 2D IoU >= 0.5 (one-to-one), and 3D error of matched, lifted fruit;
    `by_visibility`: (class, ground-truth fruit, matched) per visible-fraction class that has fruit."""

    n_gt: int
    n_det: int
    matched: int
    errors_m: tuple[float, ...]
    by_visibility: tuple[tuple[str, int, int], ...] = ()

    @property
    def precision(self) -> float:
        return self.matched / self.n_det if self.n_det else 0.0

    @property
    def recall(self) -> float:
        return self.matched / self.n_gt if self.n_gt else 0.0

    def recall_by_visibility(self) -> dict[str, dict[str, Any]]:
        """Per visible-fraction class (every class, then "unknown" when some fruit have no
        visibility): ground-truth fruit, matched, recall (None where the class has no fruit)."""
        counts = {c: (n, m) for c, n, m in self.by_visibility}
        labels = [c for c, _ in VISIBILITY_CLASSES] + ([UNKNOWN_VISIBILITY] if UNKNOWN_VISIBILITY in counts else [])
        out = {}
        for c in labels:
            n, m = counts.get(c, (0, 0))
            out[c] = {"n_gt": n, "matched": m, "recall": round(m / n, 4) if n else None}
        return out

    def to_json(self) -> dict[str, Any]:
        e = np.array(self.errors_m)
        return {
            "n_gt": self.n_gt,
            "n_detections": self.n_det,
            "matched_iou50": self.matched,
            "precision": round(self.precision, 4),
            "recall": round(self.recall, 4),
            "recall_by_visibility": self.recall_by_visibility(),
            "center_error_m_median": round(float(np.median(e)), 4) if e.size else None,
            "center_error_m_p90": round(float(np.percentile(e, 90)), 4) if e.size else None,
        }

    @staticmethod
    def pooled(items: list[Accuracy]) -> Accuracy:
        classes: dict[str, list[int]] = {}
        for a in items:
            for c, n, m in a.by_visibility:
                tally = classes.setdefault(c, [0, 0])
                tally[0] += n
                tally[1] += m
        return Accuracy(
            sum(a.n_gt for a in items),
            sum(a.n_det for a in items),
            sum(a.matched for a in items),
            tuple(e for a in items for e in a.errors_m),
            _ordered_classes(classes),
        )


def _ordered_classes(counts: dict[str, list[int]]) -> tuple[tuple[str, int, int], ...]:
    order = [c for c, _ in VISIBILITY_CLASSES] + [UNKNOWN_VISIBILITY]
    return tuple((c, counts[c][0], counts[c][1]) for c in order if c in counts)


def match(result: PerceptionResult, scene: Scene, iou_threshold: float = 0.5) -> list[tuple[int, int]]:
    """One-to-one (detection, ground-truth fruit) pairs: max total IoU, each pair >= threshold.

    Ground-truth indices count only fruit with a bbox, in scene order.
    """
    from scipy.optimize import linear_sum_assignment

    gts = [f for f in scene.fruits if f.bbox is not None]
    dets = result.detections
    if not gts or not dets:
        return []
    m = np.array([[iou(d.bbox, g.bbox) for g in gts] for d in dets])  # type: ignore[arg-type]
    rows, cols = linear_sum_assignment(-m)
    return [(int(i), int(j)) for i, j in zip(rows, cols, strict=True) if m[i, j] >= iou_threshold]


def accuracy(result: PerceptionResult, scene: Scene, iou_threshold: float = 0.5) -> Accuracy:
    """Match detections to ground-truth boxes one-to-one (max total IoU, each pair >= threshold);
    recall per visible-fraction class from each fruit's `visibility`."""
    gts = [f for f in scene.fruits if f.bbox is not None]
    errors: list[float] = []
    pairs = match(result, scene, iou_threshold)
    for i, j in pairs:
        c = result.detections[i].center
        if c is not None:
            errors.append(float(np.linalg.norm(np.subtract(c, gts[j].center))))
    found = {j for _, j in pairs}
    classes: dict[str, list[int]] = {}
    for j, fruit in enumerate(gts):
        tally = classes.setdefault(visibility_class(fruit.visibility), [0, 0])
        tally[0] += 1
        tally[1] += j in found
    return Accuracy(len(gts), len(result.detections), len(pairs), tuple(errors), _ordered_classes(classes))


# The labelled tree's region: the labelled fruit's X range padded by this much, and their depth (Y)
# range padded by this much (metres).
REGION_X_PAD_M = 0.05
REGION_Y_PAD_M = 0.10


@dataclass(frozen=True)
class RegionPrecision:
    """Precision counted only over the labelled region (where ground truth is complete).

    Detections in the region: those whose lifted centre lies within the labelled fruit's X range
    (padded by REGION_X_PAD_M) and depth band (their Y range padded by REGION_Y_PAD_M), plus every
    detection matched to a labelled fruit (wherever its lifted centre, if any, lies).
    """

    matched: int
    in_region: int

    @property
    def precision(self) -> float:
        return self.matched / self.in_region if self.in_region else 0.0

    def to_json(self) -> dict[str, Any]:
        return {"matched": self.matched, "in_region": self.in_region, "precision": round(self.precision, 4)}

    @staticmethod
    def pooled(items: list[RegionPrecision]) -> RegionPrecision:
        return RegionPrecision(sum(a.matched for a in items), sum(a.in_region for a in items))


def region_precision(result: PerceptionResult, scene: Scene, iou_threshold: float = 0.5) -> RegionPrecision:
    """Precision over the labelled fruit's region (see RegionPrecision)."""
    if not scene.fruits:
        return RegionPrecision(0, 0)
    c = np.array([f.center for f in scene.fruits], float)
    x_lo, x_hi = c[:, 0].min() - REGION_X_PAD_M, c[:, 0].max() + REGION_X_PAD_M
    y_lo, y_hi = c[:, 1].min() - REGION_Y_PAD_M, c[:, 1].max() + REGION_Y_PAD_M
    matched = {i for i, _ in match(result, scene, iou_threshold)}
    inside = set(matched)
    for i, d in enumerate(result.detections):
        if d.center is not None and x_lo <= d.center[0] <= x_hi and y_lo <= d.center[1] <= y_hi:
            inside.add(i)
    return RegionPrecision(len(matched), len(inside))
