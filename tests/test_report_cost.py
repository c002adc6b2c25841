"""Reports cost what is new (issue 25): scene thumbnails made once per image and cached under
$HARVESTBENCH_CACHE/thumbs/ (a damaged entry made again), and a rerun that ran nothing leaves an
up-to-date report as it is (its stamp), while a changed records file rebuilds it."""

from __future__ import annotations

import shutil
from pathlib import Path

import pytest
import yaml
from typer.testing import CliRunner

from harvestbench.cli import app
from harvestbench.records import RECORDS
from harvestbench.report.build import build_report, report_is_current
from harvestbench.report.stamp import STAMP
from harvestbench.scene import Scene

runner = CliRunner()


@pytest.fixture()
def cache(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> Path:
    root = tmp_path / "cache"
    monkeypatch.setenv("HARVESTBENCH_CACHE", str(root))
    return root


def _config(tmp_path: Path, synth_dir: Path) -> Path:
    data = tmp_path / "data"
    for sid in ("apple-0", "citrus-1", "apple-2"):
        shutil.copytree(synth_dir / sid, data / sid)
    cfg = tmp_path / "cfg.yaml"
    cfg.write_text(yaml.safe_dump({"name": "cost", "datasets": [str(data)], "planners": ["zone", "greedy"],
                                   "models": [], "arms": [2], "figures": []}))  # fmt: skip
    return cfg


def _run(cfg: Path, run_dir: Path, *extra: str) -> str:
    res = runner.invoke(app, ["run", str(cfg), "--out", str(run_dir), *extra])
    assert res.exit_code == 0, res.output
    return res.output


def _count_rgb(monkeypatch: pytest.MonkeyPatch) -> list[str]:
    calls: list[str] = []
    real = Scene.rgb

    def counted(self: Scene) -> object:
        calls.append(self.id)
        return real(self)

    monkeypatch.setattr(Scene, "rgb", counted)
    return calls


def test_thumbnails_are_made_once_per_image_and_the_second_report_decodes_no_image(
    tmp_path: Path, synth_dir: Path, cache: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    run_dir = tmp_path / "run"
    _run(_config(tmp_path, synth_dir), run_dir, "--no-report")
    calls = _count_rgb(monkeypatch)
    build_report(run_dir)
    assert sorted(calls) == ["apple-0", "apple-2", "citrus-1"]  # one decode per scene image
    entries = sorted((cache / "thumbs").glob("*.thumb"))
    assert len(entries) == 3
    first = (run_dir / "report.html").read_bytes()
    tables = {p.name: p.read_bytes() for p in (run_dir / "tables").iterdir()}
    calls.clear()
    build_report(run_dir)
    assert calls == []  # every thumbnail read from the cache
    assert (run_dir / "report.html").read_bytes() == first  # the cached JPEG is the computed one, byte for byte
    assert {p.name: p.read_bytes() for p in (run_dir / "tables").iterdir()} == tables


def test_a_damaged_thumbnail_is_made_again_and_rewritten(
    tmp_path: Path, synth_dir: Path, cache: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    run_dir = tmp_path / "run"
    _run(_config(tmp_path, synth_dir), run_dir, "--no-report")
    build_report(run_dir)
    first = (run_dir / "report.html").read_bytes()
    entries = sorted((cache / "thumbs").glob("*.thumb"))
    good = entries[0].read_bytes()
    entries[0].write_bytes(good[:-100])  # truncated
    flipped = bytearray(entries[1].read_bytes())
    flipped[-10] ^= 0xFF  # one byte of the JPEG changed
    entries[1].write_bytes(bytes(flipped))
    entries[2].write_bytes(b"")
    calls = _count_rgb(monkeypatch)
    build_report(run_dir)
    assert len(calls) == 3
    assert (run_dir / "report.html").read_bytes() == first
    assert entries[0].read_bytes() == good
    calls.clear()
    build_report(run_dir)
    assert calls == []


def test_a_rerun_that_ran_nothing_leaves_the_report_and_a_changed_records_file_rebuilds_it(
    tmp_path: Path, synth_dir: Path, cache: Path
) -> None:
    cfg = _config(tmp_path, synth_dir)
    run_dir = tmp_path / "run"
    out = _run(cfg, run_dir)
    assert "up to date" not in out
    html = run_dir / "report.html"
    assert (run_dir / STAMP).is_file() and report_is_current(run_dir)
    before = html.stat().st_mtime_ns
    out = _run(cfg, run_dir)
    assert "report up to date" in out
    assert html.stat().st_mtime_ns == before
    # the same records with one line repeated (the report would read the same): the file changed, so it is rebuilt
    lines = (run_dir / RECORDS).read_text().splitlines(keepends=True)
    (run_dir / RECORDS).write_text("".join(lines + lines[-1:]))
    assert not report_is_current(run_dir)
    out = _run(cfg, run_dir)
    assert "report up to date" not in out
    assert html.stat().st_mtime_ns != before and report_is_current(run_dir)


def test_a_missing_output_or_another_grouping_makes_the_report_stale(
    tmp_path: Path, synth_dir: Path, cache: Path
) -> None:
    cfg = _config(tmp_path, synth_dir)
    run_dir = tmp_path / "run"
    _run(cfg, run_dir)
    (run_dir / "tables" / "main.csv").unlink()
    assert not report_is_current(run_dir)
    res = runner.invoke(app, ["report", str(run_dir), "--if-stale"])
    assert res.exit_code == 0 and "up to date" not in res.output
    assert (run_dir / "tables" / "main.csv").is_file() and report_is_current(run_dir)
    res = runner.invoke(app, ["report", str(run_dir), "--if-stale"])
    assert res.exit_code == 0 and "report up to date" in res.output
    assert not report_is_current(run_dir, group_by=["method"])
    before = (run_dir / "report.html").stat().st_mtime_ns
    assert runner.invoke(app, ["report", str(run_dir)]).exit_code == 0  # asked for: always rebuilt
    assert (run_dir / "report.html").stat().st_mtime_ns != before
