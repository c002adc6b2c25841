"""The classical competitor: perception (detect -> segment -> lift) then the optimal planner on the
perceived centres, on the scene's workspace. Scored against ground truth like every other plan."""

from __future__ import annotations

from collections.abc import Sequence

from harvestbench.perception.config import PerceptionConfig
from harvestbench.perception.pipeline import PerceptionResult, make_detector, make_segmenter, perceive
from harvestbench.perception.types import Detector, Segmenter
from harvestbench.planners import Instance, PlannerResult
from harvestbench.robot import Point, RobotConfig
from harvestbench.scene import Scene


def plan_traditional(
    scene: Scene,
    robot: RobotConfig,
    time_limit_s: float = 2.0,
    perception: PerceptionConfig | None = None,
    planner: str = "optimal",
    threads: int = 1,
    wall_limit_s: float | None = None,
) -> tuple[PlannerResult, PerceptionResult]:
    """Perceive the scene with `perception` (None: the default no-weights pipeline), then plan
    within the deterministic work budget `time_limit_s` (`threads` CP-SAT workers, `wall_limit_s`
    the wall-clock safety stop; `harvestbench.planners.budget`): the two stages of the
    `traditional` entry of `methods.PLANNERS`, in one call.

    Callers running many scenes should build the models once: `load_pipeline` caches loaded
    open-vocabulary and SAM2 models per configuration, so this is cheap after the first call.
    """
    result = perceive_scene(scene, perception)
    return plan_perceived(scene, robot, result.centers, time_limit_s, threads, planner, wall_limit_s), result


def perceive_scene(scene: Scene, perception: PerceptionConfig | None = None) -> PerceptionResult:
    """The perception stage: detect -> segment -> lift with `perception` (None: the default)."""
    detector, segmenter = load_pipeline(perception or PerceptionConfig(), scene)
    return perceive(scene, detector, segmenter)


def plan_perceived(
    scene: Scene,
    robot: RobotConfig,
    centers: Sequence[Point],
    time_limit_s: float,
    threads: int = 1,
    planner: str = "optimal",
    wall_limit_s: float | None = None,
) -> PlannerResult:
    """The planning stage: `planner` on the perceived centres, on the scene's workspace."""
    from harvestbench import planners  # looked up at each call (a test may wrap `run_planner`)

    inst = Instance.from_scene(scene, robot, centers)
    return planners.run_planner(planner, inst, time_limit_s, threads, wall_limit_s=wall_limit_s)


_DETECTORS: dict[tuple[str, ...], Detector] = {}
_SEGMENTERS: dict[tuple[str, ...], Segmenter] = {}


def load_pipeline(cfg: PerceptionConfig, scene: Scene) -> tuple[Detector, Segmenter]:
    """(detector, segmenter) for one scene; weight-loaded models are loaded once per process."""
    from harvestbench.perception.lift import warm_up
    from harvestbench.perception.pipeline import DETECTORS, SEGMENTERS

    warm_up()  # once per process, with the models: not counted in any scene's perception seconds

    if DETECTORS[cfg.detector].weights:
        key = ("det", cfg.detector, str(cfg.weights), str(cfg.detector_options()))
        if key not in _DETECTORS:
            _DETECTORS[key] = make_detector(cfg.detector, scene, cfg.weights, **cfg.detector_options())
        detector = _DETECTORS[key]
    else:  # the no-weights detectors take the scene's camera and depth prior
        detector = make_detector(cfg.detector, scene)
    if SEGMENTERS[cfg.segmenter].weights:
        seg_key = ("seg", cfg.segmenter, str(cfg.sam2_weights))
        if seg_key not in _SEGMENTERS:
            _SEGMENTERS[seg_key] = make_segmenter(cfg.segmenter, cfg.sam2_weights)
        segmenter = _SEGMENTERS[seg_key]
    else:
        segmenter = make_segmenter(cfg.segmenter)
    return detector, segmenter


def perception_record(cfg: PerceptionConfig | None, result: PerceptionResult, scene: Scene) -> dict[str, object]:
    """The `perception` field of a Traditional record: the pipeline (label and parts), the perceived
    centres, lifting counts, and detection accuracy against the scene's ground truth (precision,
    recall at IoU 0.5, 3D error; precision over the labelled region) so reports can pool it per dataset."""
    from harvestbench.perception.pipeline import accuracy, region_precision

    cfg = cfg or PerceptionConfig()
    acc = accuracy(result, scene)
    return {
        "pipeline": cfg.record(),
        "centers": [list(c) for c in result.centers],
        "lifting": result.stats.to_json(),
        "accuracy": acc.to_json(),
        "center_errors_m": [round(e, 5) for e in acc.errors_m],  # per matched, lifted fruit: pool medians
        "labelled_region": region_precision(result, scene).to_json(),
    }
