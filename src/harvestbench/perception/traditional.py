"""The classical competitor: perception (detect -> segment -> lift) then the optimal planner on the
perceived centres, on the scene's workspace. Scored against ground truth like every other plan."""

from __future__ import annotations

from harvestbench.perception.pipeline import PerceptionResult, make_detector, make_segmenter, perceive
from harvestbench.planners import Instance, PlannerResult, run_planner
from harvestbench.robot import RobotConfig
from harvestbench.scene import Scene


def plan_traditional(
    scene: Scene,
    robot: RobotConfig,
    time_limit_s: float = 2.0,
    detector: str = "color",
    segmenter: str = "box",
    planner: str = "optimal",
) -> tuple[PlannerResult, PerceptionResult]:
    result = perceive(scene, make_detector(detector, scene), make_segmenter(segmenter))
    inst = Instance.from_scene(scene, robot, result.centers)
    return run_planner(planner, inst, time_limit_s), result
