"""The Traditional pipeline's run-config part: PerceptionConfig, its row label, the weights check,
and plan_traditional with a chosen pipeline."""

from __future__ import annotations

from pathlib import Path

import pytest
from pydantic import ValidationError

from harvestbench.perception.config import PerceptionConfig
from harvestbench.perception.traditional import plan_traditional
from harvestbench.perception.types import iou
from harvestbench.robot import RobotConfig
from harvestbench.scene import load_scene


def test_labels_name_the_pipeline() -> None:
    assert PerceptionConfig().label == "Traditional (shape + depth + colour + box)"  # the default (docs/perception.md)
    assert PerceptionConfig(detector="color").label == "Traditional (colour + box)"  # still selectable
    assert PerceptionConfig(detector="shape").label == "Traditional (shape + depth + box)"
    gd = PerceptionConfig(detector="grounding-dino", segmenter="sam2", weights="/w/gd", sam2_weights="/w/sam2")
    assert gd.label == "Traditional (GroundingDINO + SAM2)" and gd.key == "grounding-dino+sam2"
    assert gd.record()["label"] == gd.label and gd.record()["weights"] == "/w/gd"
    assert PerceptionConfig(detector="owlv2").label == "Traditional (OWLv2 + box)"


def test_config_is_strict() -> None:
    with pytest.raises(ValidationError, match="extra"):
        PerceptionConfig.model_validate({"detector": "color", "weight": "/x"})
    with pytest.raises(ValidationError, match="unknown detector"):
        PerceptionConfig(detector="yolo")
    with pytest.raises(ValidationError, match="takes no weights"):
        PerceptionConfig(detector="color", weights="/x")
    with pytest.raises(ValidationError, match="sam2_weights"):
        PerceptionConfig(segmenter="box", sam2_weights="/x")
    with pytest.raises(ValidationError):
        PerceptionConfig(box_threshold=1.5)


def test_check_names_the_missing_folder(tmp_path: Path) -> None:
    PerceptionConfig().check()  # no weights needed
    missing = str(tmp_path / "gd")
    cfg = PerceptionConfig(detector="grounding-dino", weights=missing)
    with pytest.raises(ValueError, match=r"GroundingDINO weights folder .*gd not found") as err:
        cfg.check()
    assert "\n" not in str(err.value) and "perception.weights" in str(err.value)
    (tmp_path / "empty").mkdir()
    with pytest.raises(ValueError, match=r"no config\.json"):
        PerceptionConfig(detector="owlv2", weights=str(tmp_path / "empty")).check()
    with pytest.raises(ValueError, match=r"perception\.sam2_weights"):
        PerceptionConfig(segmenter="sam2", sam2_weights=str(tmp_path / "sam2")).check()
    with pytest.raises(ValueError, match="no such model id in the Hugging Face cache"):
        PerceptionConfig(segmenter="sam2", sam2_weights="nobody/no-such-model").check()


def test_plan_traditional_uses_the_chosen_pipeline(synth_dir: Path) -> None:
    scene = load_scene(sorted(synth_dir.iterdir())[4])
    robot = RobotConfig(num_arms=3)
    _, default = plan_traditional(scene, robot, 2.0)  # the default: shape+color
    _, shape = plan_traditional(scene, robot, 2.0, PerceptionConfig(detector="shape"))
    _, colour = plan_traditional(scene, robot, 2.0, PerceptionConfig(detector="color"))
    assert colour.detections and shape.detections
    assert [d.bbox for d in default.detections] == [d.bbox for d in plan_traditional(
        scene, robot, 2.0, PerceptionConfig(detector="shape+color"))[1].detections]  # fmt: skip
    # every shape detection first, some boxes moved halfway to a colour blob (the blend, perception/combined.py)
    assert len(default.detections) >= len(shape.detections)
    assert all(iou(d.bbox, s.bbox) >= 0.3 for d, s in zip(default.detections, shape.detections, strict=False))
    assert [d.bbox for d in colour.detections] != [d.bbox for d in shape.detections]


def test_perception_record_is_json_with_pipeline_and_accuracy(synth_dir: Path) -> None:
    import json

    from harvestbench.perception.traditional import perception_record

    scene = load_scene(sorted(synth_dir.iterdir())[4])
    cfg = PerceptionConfig(detector="shape")
    _, perceived = plan_traditional(scene, RobotConfig(num_arms=3), 2.0, cfg)
    rec = json.loads(json.dumps(perception_record(cfg, perceived, scene), allow_nan=False))
    assert rec["pipeline"]["label"] == "Traditional (shape + depth + box)"
    assert rec["accuracy"]["n_gt"] == len(scene.fruits) and len(rec["centers"]) == rec["lifting"]["lifted"]
    assert 0 <= rec["labelled_region"]["precision"] <= 1
    assert len(rec["center_errors_m"]) <= rec["accuracy"]["matched_iou50"]


def test_paper_config_is_the_paper_setting() -> None:
    import yaml

    from harvestbench.vlm.registry import load_registry

    root = Path(__file__).resolve().parents[1]
    cfg = yaml.safe_load((root / "configs" / "paper.yaml").read_text(encoding="utf-8"))
    pipelines = [PerceptionConfig.model_validate(p) for p in cfg["perception"]]
    oracle = pipelines[0]
    assert oracle.label == "Traditional (GroundingDINO + SAM2)"
    assert (oracle.box_threshold, oracle.nms_iou) == (0.3, 0.789)  # the paper's tau_conf and tau_IoU
    assert cfg["variants"] == ["V1"] and cfg["arms"] == [3] and "traditional" in cfg["planners"]
    registry = load_registry(None)
    assert len(cfg["models"]) == 7 and all(m in registry for m in cfg["models"])
    assert all(str(d).startswith("./") for d in cfg["datasets"])  # folders the user imports
    with pytest.raises(ValueError, match=r"GroundingDINO weights folder \./weights/grounding-dino-tiny not found"):
        oracle.check()  # no weights in the repository: a clear error before any sample
