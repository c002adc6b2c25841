"""The classical competitor: perception (detect -> segment -> lift) then the optimal planner on the
perceived centres, on the scene's workspace. Scored against ground truth like every other plan."""

from __future__ import annotations

from harvestbench.perception.config import PerceptionConfig
from harvestbench.perception.pipeline import PerceptionResult, make_detector, make_segmenter, perceive
from harvestbench.planners import Instance, PlannerResult, run_planner
from harvestbench.robot import RobotConfig
from harvestbench.scene import Scene


def plan_traditional(
    scene: Scene,
    robot: RobotConfig,
    time_limit_s: float = 2.0,
    perception: PerceptionConfig | None = None,
    planner: str = "optimal",
) -> tuple[PlannerResult, PerceptionResult]:
    """Perceive the scene with `perception` (None: the default no-weights pipeline), then plan.

    Callers running many scenes should build the models once: `load_pipeline` caches loaded
    open-vocabulary and SAM2 models per configuration, so this is cheap after the first call.
    """
    cfg = perception or PerceptionConfig()
    detector, segmenter = load_pipeline(cfg, scene)
    result = perceive(scene, detector, segmenter)
    inst = Instance.from_scene(scene, robot, result.centers)
    return run_planner(planner, inst, time_limit_s), result


_MODELS: dict[tuple[str, ...], object] = {}


def load_pipeline(cfg: PerceptionConfig, scene: Scene) -> tuple[object, object]:
    """(detector, segmenter) for one scene; weight-loaded models are loaded once per process."""
    from harvestbench.perception.pipeline import OPEN_VOCAB_DETECTORS

    if cfg.detector in OPEN_VOCAB_DETECTORS:
        key = ("det", cfg.detector, str(cfg.weights), str(cfg.detector_options()))
        if key not in _MODELS:
            _MODELS[key] = make_detector(cfg.detector, scene, cfg.weights, **cfg.detector_options())
        detector = _MODELS[key]
    else:  # the no-weights detectors take the scene's camera and depth prior
        detector = make_detector(cfg.detector, scene)
    if cfg.segmenter == "sam2":
        key = ("seg", "sam2", str(cfg.sam2_weights))
        if key not in _MODELS:
            _MODELS[key] = make_segmenter("sam2", cfg.sam2_weights)
        segmenter = _MODELS[key]
    else:
        segmenter = make_segmenter(cfg.segmenter)
    return detector, segmenter
