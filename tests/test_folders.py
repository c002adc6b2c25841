"""No command loses or mixes a user's data: run folders are bound to their config, config names
are folder names, and configs that cannot run say why (exit 2, one line, no traceback)."""

from __future__ import annotations

import shutil
from pathlib import Path
from typing import Any

import yaml
from typer.testing import CliRunner

from harvestbench.cli import app
from harvestbench.records import RECORDS
from recs import read_records

runner = CliRunner()


def _config(tmp: Path, file: str = "c.yaml", **fields: Any) -> Path:
    cfg = {"name": "t", "planners": ["zone"], "models": [], "arms": [3], "figures": [], **fields}
    path = tmp / file
    path.write_text(yaml.safe_dump(cfg))
    return path


def _one_line_error(res: Any, *needles: str) -> None:
    assert res.exit_code == 2, res.output
    errors = [ln for ln in res.output.splitlines() if ln.startswith("error: ")]
    assert "Traceback" not in res.output and len(errors) == 1, res.output
    for n in needles:
        assert n in res.output, (n, res.output)


def test_a_different_config_into_a_run_folder_is_refused_and_nothing_is_mixed(tmp_path: Path, synth_dir: Path) -> None:
    run_dir = tmp_path / "run"
    first = _config(tmp_path, "a.yaml", datasets=[str(synth_dir)], limit=2)
    assert runner.invoke(app, ["run", str(first), "--out", str(run_dir)]).exit_code == 0
    saved = {p.name: p.read_bytes() for p in run_dir.iterdir() if p.is_file() and p.name != "invocations.jsonl"}
    second = _config(tmp_path, "b.yaml", datasets=[str(synth_dir)], limit=2, arms=[2], planners=["zone", "greedy"])
    res = runner.invoke(app, ["run", str(second), "--out", str(run_dir)])
    _one_line_error(res, "arms", "planners", "--new")
    now = {p.name: p.read_bytes() for p in run_dir.iterdir() if p.is_file() and p.name != "invocations.jsonl"}
    assert now == saved  # config.yaml, provenance.json, records and tables untouched
    # --limit may grow the same config's run; config.yaml and provenance.json are kept as they were
    grow = runner.invoke(app, ["run", str(first), "--out", str(run_dir), "--limit", "3"])
    assert grow.exit_code == 0 and "2 already done, 1 done now" in grow.output
    assert (run_dir / "config.yaml").read_bytes() == saved["config.yaml"]
    assert len((run_dir / "invocations.jsonl").read_text().splitlines()) == 2
    # --new starts beside it
    res = runner.invoke(app, ["run", str(second), "--out", str(run_dir), "--new"])
    assert res.exit_code == 0, res.output
    assert {r["sample"]["arms"] for r in read_records(tmp_path / "run-2")} == {2}
    assert {r["sample"]["arms"] for r in read_records(run_dir)} == {3}


def test_configs_that_cannot_run_say_why(tmp_path: Path, synth_dir: Path) -> None:
    ds = str(synth_dir)
    empty = tmp_path / "empty"
    empty.mkdir()
    cases = {
        "name": _config(tmp_path, "n1.yaml", name="", datasets=[ds]),
        "plain folder name": _config(tmp_path, "n2.yaml", name="../x", datasets=[ds]),
        "listed more than once": _config(tmp_path, "d.yaml", datasets=[ds, ds]),
        "no scene folder": _config(tmp_path, "e.yaml", datasets=[str(empty)]),
        "apple-9 not found": _config(tmp_path, "s.yaml", datasets=[ds], scenes=["apple-0", "apple-9"]),
        "expands to 0 samples": _config(tmp_path, "z.yaml", datasets=[ds], planners=[]),
    }
    for needle, cfg in cases.items():
        for extra in ((), ("--dry-run",)):
            res = runner.invoke(app, ["run", str(cfg), "--out", str(tmp_path / "out"), *extra])
            _one_line_error(res, needle)
    assert not (tmp_path / "out").exists() and not (tmp_path / "runs").exists()
    assert not Path("runs/..").joinpath("x").exists()


def test_shipped_qualitative_with_a_small_limit_is_an_error_not_a_traceback(tmp_path: Path) -> None:
    res = runner.invoke(app, ["run", "configs/qualitative.yaml", "--limit", "4", "--out", str(tmp_path / "q")])
    _one_line_error(res, "synthetic-apple-0004 not found", "first 4 scenes")


def test_report_and_rescore_of_missing_or_empty_folders(tmp_path: Path) -> None:
    for cmd in ("report", "rescore"):
        _one_line_error(runner.invoke(app, [cmd, str(tmp_path / "nope")]), "not a run folder")
    (tmp_path / "empty").mkdir()
    (tmp_path / "empty" / RECORDS).write_text("")
    _one_line_error(runner.invoke(app, ["rescore", str(tmp_path / "empty")]), "no records")
    _one_line_error(runner.invoke(app, ["report", str(tmp_path / "empty")]), "no records")


def test_a_broken_scene_folder_is_an_error_record_and_the_other_samples_run(tmp_path: Path, synth_dir: Path) -> None:
    data = tmp_path / "data"
    for name in ("apple-0", "apple-1"):
        shutil.copytree(synth_dir / name, data / name)
    (data / "apple-1" / "scene.json").write_text('{"schema": "harvestbench.scene/1", "id": ')  # truncated
    cfg = _config(tmp_path, datasets=[str(data)], planners=["zone", "greedy"])
    res = runner.invoke(app, ["run", str(cfg), "--out", str(tmp_path / "run")])
    assert res.exit_code == 3, res.output
    recs = {(r["sample"]["scene"], r["sample"]["method"]): r for r in read_records(tmp_path / "run")}
    assert {k: r["status"] for k, r in recs.items()} == {
        ("apple-0", "zone"): "done", ("apple-0", "greedy"): "done",
        ("apple-1", "zone"): "error", ("apple-1", "greedy"): "error",
    }  # fmt: skip
    bad = recs[("apple-1", "zone")]
    assert bad["error_kind"] == "input" and "scene.json" in bad["error"] and bad["metrics"] is None
