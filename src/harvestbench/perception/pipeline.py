"""The oracle route's perception: detect -> segment -> lift, and its accuracy against ground truth."""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np

from harvestbench.perception.lift import LiftParams, LiftStats, lift_masks
from harvestbench.perception.types import Detection, Detector, Segmenter, box_slices, iou
from harvestbench.robot import Point
from harvestbench.scene import Scene, SceneError

DETECTORS = ("color", "grounding-dino")
SEGMENTERS = ("box", "sam2")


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


def depth_prior(scene: Scene) -> tuple[float, float]:
    """The dataset's depth prior (scene source `depth_prior_m`, else the paper's 2.5-3.5 m)."""
    prior = scene.source.get("depth_prior_m")
    if isinstance(prior, list | tuple) and len(prior) == 2:
        return float(prior[0]), float(prior[1])
    return (2.5, 3.5)


def make_detector(name: str, scene: Scene, weights: str | None = None, **options: Any) -> Detector:
    if name == "color":
        from harvestbench.perception.color import ColorDetector, ColorParams

        return ColorDetector(scene.camera.fx, ColorParams(depth_prior_m=depth_prior(scene)))
    if name == "grounding-dino":
        from harvestbench.perception.grounding_dino import GroundingDinoDetector

        return GroundingDinoDetector.load(weights, **options)
    raise ValueError(f"unknown detector {name!r}; choose one of {', '.join(DETECTORS)}")


def make_segmenter(name: str, weights: str | None = None) -> Segmenter:
    if name == "box":
        from harvestbench.perception.box import BoxSegmenter

        return BoxSegmenter()
    if name == "sam2":
        from harvestbench.perception.sam2 import Sam2Segmenter

        return Sam2Segmenter.load(weights)
    raise ValueError(f"unknown segmenter {name!r}; choose one of {', '.join(SEGMENTERS)}")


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
    t0 = time.perf_counter()
    dets = detector.detect(rgb, scene.crop)
    t1 = time.perf_counter()
    dets = segmenter.segment(rgb, scene.crop, dets)
    t2 = time.perf_counter()
    dets, stats = lift_detections(dets, depth, scene, params)
    t3 = time.perf_counter()
    return PerceptionResult(scene.id, dets, stats, {"detect": t1 - t0, "segment": t2 - t1, "lift": t3 - t2})


@dataclass(frozen=True)
class Accuracy:
    """Detection accuracy at 2D IoU >= 0.5 (one-to-one), and 3D error of matched, lifted fruit."""

    n_gt: int
    n_det: int
    matched: int
    errors_m: tuple[float, ...]

    @property
    def precision(self) -> float:
        return self.matched / self.n_det if self.n_det else 0.0

    @property
    def recall(self) -> float:
        return self.matched / self.n_gt if self.n_gt else 0.0

    def to_json(self) -> dict[str, Any]:
        e = np.array(self.errors_m)
        return {
            "n_gt": self.n_gt,
            "n_detections": self.n_det,
            "matched_iou50": self.matched,
            "precision": round(self.precision, 4),
            "recall": round(self.recall, 4),
            "center_error_m_median": round(float(np.median(e)), 4) if e.size else None,
            "center_error_m_p90": round(float(np.percentile(e, 90)), 4) if e.size else None,
        }

    @staticmethod
    def pooled(items: list[Accuracy]) -> Accuracy:
        return Accuracy(
            sum(a.n_gt for a in items),
            sum(a.n_det for a in items),
            sum(a.matched for a in items),
            tuple(e for a in items for e in a.errors_m),
        )


def accuracy(result: PerceptionResult, scene: Scene, iou_threshold: float = 0.5) -> Accuracy:
    """Match detections to ground-truth boxes one-to-one (max total IoU, each pair >= threshold)."""
    from scipy.optimize import linear_sum_assignment

    gts = [f for f in scene.fruits if f.bbox is not None]
    dets = result.detections
    errors: list[float] = []
    matched = 0
    if gts and dets:
        m = np.array([[iou(d.bbox, g.bbox) for g in gts] for d in dets])  # type: ignore[arg-type]
        rows, cols = linear_sum_assignment(-m)
        for i, j in zip(rows, cols, strict=True):
            if m[i, j] >= iou_threshold:
                matched += 1
                c = dets[i].center
                if c is not None:
                    errors.append(float(np.linalg.norm(np.subtract(c, gts[j].center))))
    return Accuracy(len(gts), len(dets), matched, tuple(errors))
