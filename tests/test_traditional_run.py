"""The paper's oracle setting through `harvestbench run`: a run config chooses the Traditional
pipeline's parts (GroundingDINO + SAM2 from weight folders, small random-weight models saved
here), and the pipeline names its rows in the records, the tables and the report."""

from __future__ import annotations

from pathlib import Path

import yaml
from typer.testing import CliRunner

from harvestbench.cli import app
from harvestbench.records import read_records
from test_perception_models import build_grounding_dino, build_sam2


def test_grounding_dino_and_sam2_pipeline_through_run(tmp_path: Path, synth_dir: Path) -> None:
    for sub in ("gdino", "sam2"):
        (tmp_path / sub).mkdir()
    gdino, sam2 = build_grounding_dino(tmp_path / "gdino"), build_sam2(tmp_path / "sam2")
    cfg = {
        "name": "oracle", "datasets": [str(synth_dir)], "limit": 1, "planners": ["traditional", "zone"],
        "models": [], "figures": [],
        "perception": [
            {"detector": "grounding-dino", "segmenter": "sam2", "weights": str(gdino), "sam2_weights": str(sam2),
             "box_threshold": 0.0, "text_threshold": 0.0},
            {"detector": "color", "segmenter": "box"},
        ],
    }  # fmt: skip
    path = tmp_path / "oracle.yaml"
    path.write_text(yaml.safe_dump(cfg))
    res = CliRunner().invoke(app, ["run", str(path), "--out", str(tmp_path / "run")])
    assert res.exit_code == 0, res.output
    recs = read_records(tmp_path / "run")
    trad = {r.method: r for r in recs if r.method.startswith("traditional")}
    assert set(trad) == {"traditional:grounding-dino+sam2", "traditional:color+box"}
    oracle = trad["traditional:grounding-dino+sam2"]
    assert oracle.status == "done" and oracle.perception is not None
    assert oracle.perception["pipeline"]["label"] == "Traditional (GroundingDINO + SAM2)"
    assert oracle.perception["pipeline"]["weights"] == str(gdino)
    md = (tmp_path / "run" / "tables" / "main.md").read_text()
    assert "| Traditional (GroundingDINO + SAM2) |" in md and "| Traditional (colour + box) |" in md
    html = (tmp_path / "run" / "report.html").read_text()
    assert "Traditional (GroundingDINO + SAM2)" in html


def test_missing_weights_stop_the_run_before_any_sample(tmp_path: Path, synth_dir: Path) -> None:
    cfg = {"name": "noweights", "datasets": [str(synth_dir)], "limit": 1, "planners": ["traditional"],
           "models": [], "perception": {"detector": "grounding-dino", "segmenter": "box",
                                        "weights": str(tmp_path / "nowhere")}}  # fmt: skip
    path = tmp_path / "c.yaml"
    path.write_text(yaml.safe_dump(cfg))
    for extra in ((), ("--dry-run",)):
        res = CliRunner().invoke(app, ["run", str(path), "--out", str(tmp_path / "run"), *extra])
        assert res.exit_code == 2 and "nowhere" in res.output and "Traceback" not in res.output, res.output
    assert not (tmp_path / "run" / "records.jsonl").exists()
