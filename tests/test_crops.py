"""A crop added through the crop table alone: rendered, prompted, perceived, planned, tabled and
reported; an unknown crop is a one-line error."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
import yaml
from typer.testing import CliRunner

from harvestbench import crops
from harvestbench.cli import app
from harvestbench.data.suites import write_synthetic_scene
from harvestbench.data.synth import SynthConfig
from harvestbench.records import read_records


def _pear_colors(rng: np.random.Generator) -> crops.Colors:
    base = np.array([0.70, 0.78, 0.22]) * rng.uniform(0.9, 1.05)  # green-yellow
    return base, np.array([0.80, 0.45, 0.10]), float(rng.uniform(0.0, 0.3)), 0.0, 0.5


PEAR = crops.CropProfile(
    "pear",
    (0.05, 0.08),
    "ripe pear.",
    crops.ColorRule(((20, 40),), 90.0),
    _pear_colors,
    (0.9, 0.85, 0.6),
    "lenticels",
    0.02,
)


def test_a_crop_through_its_table(tmp_path: Path) -> None:
    with crops.CROPS.registered("pear", PEAR):  # register_crop(PEAR), undone after the test
        _pears(tmp_path)


def _pears(tmp_path: Path) -> None:
    data = tmp_path / "pears"
    for i in range(2):
        write_synthetic_scene(SynthConfig(crop="pear", fruits=(3, 6)), 5, i, f"pear-{i}", data / f"pear-{i}")
    scene = json.loads((data / "pear-0" / "scene.json").read_text())
    assert scene["crop"] == "pear"
    runner = CliRunner()
    res = runner.invoke(app, ["prompt", str(data / "pear-0"), "--arms", "2"])
    assert res.exit_code == 0 and "A ripe pear in this image is 5-8 cm (0.05-0.08 m) wide" in res.stdout
    cfg = tmp_path / "c.yaml"
    cfg.write_text(yaml.safe_dump({"name": "pears", "datasets": [str(data)], "planners": ["zone", "traditional"],
                                   "models": [], "arms": [2], "figures": []}))  # fmt: skip
    res = runner.invoke(app, ["run", str(cfg), "--out", str(tmp_path / "run")])
    assert res.exit_code == 0, res.output
    recs = read_records(tmp_path / "run")
    assert len(recs) == 4 and all(r.status == "done" for r in recs)
    trad = [r for r in recs if r.method == "traditional"]
    assert all(r.perception and r.perception["centers"] for r in trad)  # the pear colour rule found fruit
    md = (tmp_path / "run" / "tables" / "main.md").read_text()
    assert "| Zone baseline | " + str(data) in md
    assert "pear-0" in (tmp_path / "run" / "report.html").read_text()


def test_an_unknown_crop_is_a_one_line_error(synth_dir: Path, tmp_path: Path) -> None:
    import shutil

    folder = tmp_path / "kiwi"
    shutil.copytree(synth_dir / "apple-0", folder)
    meta = json.loads((folder / "scene.json").read_text())
    (folder / "scene.json").write_text(json.dumps({**meta, "crop": "kiwi"}))
    res = CliRunner().invoke(app, ["prompt", str(folder), "--arms", "2"])
    assert res.exit_code == 2 and "unknown crop 'kiwi'" in res.output and "apple, citrus" in res.output
    with pytest.raises(ValueError, match="unknown crop 'kiwi'"):
        crops.crop_profile("kiwi")
