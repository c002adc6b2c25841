"""Dry runs and messages a new user meets (issue 26): a dry run prices a model whose key is not set
yet (a real run still refuses it), a missing weights folder names its pipeline once, and the
perception extra's install hint is the two-step command that keeps torch on its CPU build."""

from __future__ import annotations

import sys
from pathlib import Path

import pytest
import yaml
from typer.testing import CliRunner

from harvestbench.cli import app

runner = CliRunner()


def _config(tmp_path: Path, synth_dir: Path, **extra: object) -> Path:
    cfg = {"name": "msg", "datasets": [str(synth_dir)], "scenes": ["apple-0", "citrus-1"], "planners": ["zone"],
           "models": ["gpt-4o"], "figures": [], **extra}  # fmt: skip
    path = tmp_path / "cfg.yaml"
    path.write_text(yaml.safe_dump(cfg))
    return path


def test_a_dry_run_prices_a_model_whose_key_is_not_set_and_a_real_run_refuses_it(
    tmp_path: Path, synth_dir: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    monkeypatch.delenv("OPENAI_API_KEY", raising=False)
    cfg = _config(tmp_path, synth_dir)
    res = runner.invoke(app, ["run", str(cfg), "--dry-run", "--out", str(tmp_path / "run")])
    assert res.exit_code == 0, res.output
    row = next(ln for ln in res.output.splitlines() if ln.startswith("model    gpt-4o"))
    tokens, cost = row.split()[-3], row.split()[-1]
    assert tokens.startswith("~") and int(tokens[1:]) > 0 and float(cost) > 0, row  # priced
    assert "gpt-4o: no key (OPENAI_API_KEY unset): priced above; a real run refuses it" in res.output
    res = runner.invoke(app, ["run", str(cfg), "--out", str(tmp_path / "run")])
    assert res.exit_code == 2 and "gpt-4o: no key (OPENAI_API_KEY unset)" in res.output, res.output
    assert not (tmp_path / "run" / "records.jsonl").exists()


def test_a_missing_weights_folder_names_its_pipeline_once(tmp_path: Path, synth_dir: Path) -> None:
    perception = [{"detector": "grounding-dino", "segmenter": "box", "weights": str(tmp_path / "no-such-weights")}]
    cfg = _config(tmp_path, synth_dir, planners=["traditional"], models=[], perception=perception)
    res = runner.invoke(app, ["run", str(cfg), "--dry-run"])
    assert res.exit_code == 2, res.output
    line = next(ln for ln in res.output.splitlines() if "not found" in ln)
    assert line.count("Traditional (GroundingDINO + box)") == 1, line
    assert "perception (" not in line, line


def test_the_perception_install_hint_pins_torch_first(monkeypatch: pytest.MonkeyPatch) -> None:
    from harvestbench.perception.weights import WeightsError, require_torch

    monkeypatch.setitem(sys.modules, "torch", None)  # as if torch were not installed
    with pytest.raises(WeightsError) as err:
        require_torch()
    msg = str(err.value)
    assert "pip install torch==2.13.0 && pip install 'harvestbench[perception]'" in msg, msg
    assert "\n" not in msg
