"""HarvestBench: can a vision-language model plan a multi-arm fruit harvester from one image?

The public API (documented in README.md, "Python API"):

    from harvestbench import load_scene, parse_reply, score_reply, RobotConfig
    scene = load_scene("path/to/scene")
    score = score_reply(scene, reply_text, RobotConfig.uniform(3))
    score.to_score_json()   # the docs/spec.md section 6 object

Names are imported on first use, so `import harvestbench` stays light.
"""

from __future__ import annotations

import importlib
from typing import TYPE_CHECKING, Any

__version__: str


def _version() -> str:
    from importlib.metadata import PackageNotFoundError, version

    try:
        return version("harvestbench")
    except PackageNotFoundError:
        return "0+unknown"


_API = {
    "Scene": "harvestbench.scene",
    "SceneError": "harvestbench.scene",
    "load_scene": "harvestbench.scene",
    "save_scene": "harvestbench.scene",
    "RobotConfig": "harvestbench.robot",
    "Plan": "harvestbench.plan",
    "ParseResult": "harvestbench.plan",
    "parse_reply": "harvestbench.plan",
    "SceneScore": "harvestbench.metrics",
    "score_plan": "harvestbench.metrics",
    "score_reply": "harvestbench.metrics",
    "aggregate": "harvestbench.metrics",
    "Record": "harvestbench.records",
    "read_records": "harvestbench.records",
    "RunConfig": "harvestbench.experiments",
    "load_config": "harvestbench.experiments",
    "run_experiment": "harvestbench.experiments",
}

__all__ = [
    "ParseResult",
    "Plan",
    "Record",
    "RobotConfig",
    "RunConfig",
    "Scene",
    "SceneError",
    "SceneScore",
    "__version__",
    "aggregate",
    "load_config",
    "load_scene",
    "parse_reply",
    "read_records",
    "run_experiment",
    "save_scene",
    "score_plan",
    "score_reply",
]


def __getattr__(name: str) -> Any:
    if name == "__version__":
        return _version()
    if name in _API:
        return getattr(importlib.import_module(_API[name]), name)
    raise AttributeError(f"module 'harvestbench' has no attribute {name!r}")


if TYPE_CHECKING:
    from harvestbench.experiments import RunConfig, load_config, run_experiment
    from harvestbench.metrics import SceneScore, aggregate, score_plan, score_reply
    from harvestbench.plan import ParseResult, Plan, parse_reply
    from harvestbench.records import Record, read_records
    from harvestbench.robot import RobotConfig
    from harvestbench.scene import Scene, SceneError, load_scene, save_scene
