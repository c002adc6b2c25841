"""The report is built from the records alone (issue 24): every table and the failure analysis of
a run folder copied without its scenes, each scene folder loaded at most once and only for the
images the report shows, and the record schema's upgrade of a folder the previous version wrote."""

from __future__ import annotations

import json
import shutil
from collections import Counter
from pathlib import Path

import pytest
import yaml
from typer.testing import CliRunner

from fake_providers import FakeProviderServer
from harvestbench import scene as scene_module
from harvestbench.cli import app
from harvestbench.data.suites import write_synthetic_scene
from harvestbench.data.synth import SynthConfig
from harvestbench.records import RECORDS
from harvestbench.report.build import build_report
from loopback import loopback_registry
from recs import read_records

runner = CliRunner()
V2_RUN = Path(__file__).parent / "data" / "run-v2"  # written by the code of schema 2 (commit 7749053)


def _run(tmp_path: Path, data: Path, figures: list[str]) -> Path:
    with FakeProviderServer() as srv:
        reg = loopback_registry(tmp_path, srv.url)
        cfg = tmp_path / "cfg.yaml"
        cfg.write_text(yaml.safe_dump({"name": "rr", "datasets": [str(data)], "planners": ["zone", "traditional"],
                                       "models": ["local-fake"], "variants": ["V1"], "arms": [2],
                                       "figures": figures}))  # fmt: skip
        run_dir = tmp_path / "run"
        res = runner.invoke(app, ["run", str(cfg), "--out", str(run_dir), "--registry", str(reg), "--no-report"],
                            env={"HB_TEST_FAKE_KEY": "sk-test-HBSECRET0123456789"})  # fmt: skip
        assert res.exit_code == 0, res.output
    return run_dir


def _outputs(run_dir: Path) -> dict[str, str]:
    return {p.name: p.read_text() for p in sorted((run_dir / "tables").glob("*"))}


def test_a_run_folder_copied_without_its_scenes_reports_every_table_and_the_failure_analysis(
    tmp_path: Path, synth_dir: Path
) -> None:
    data = tmp_path / "data"
    for sid in ("apple-0", "citrus-1"):
        shutil.copytree(synth_dir / sid, data / sid)
    run_dir = _run(tmp_path, data, [])
    for rec in read_records(run_dir):
        assert rec["status"] == "done" and rec["breakdown"] is not None, rec["key"]
        assert len(rec["breakdown"]["fruit"]) == rec["metrics"]["n_gt"]
        assert len(rec["breakdown"]["waypoints"]) == rec["metrics"]["n_pred"]
    assert runner.invoke(app, ["report", str(run_dir)]).exit_code == 0
    here = _outputs(run_dir)
    assert "failures.md" in here and "Zone baseline" in here["failures.md"] and "local-fake" in here["failures.md"]
    elsewhere = tmp_path / "copied"
    shutil.copytree(run_dir, elsewhere, ignore=shutil.ignore_patterns("tables", "figures", "report.html"))
    shutil.rmtree(data)  # the other machine has no scene folders
    res = runner.invoke(app, ["report", str(elsewhere)])
    assert res.exit_code == 0, res.output
    assert _outputs(elsewhere) == here  # every table, the failure analysis included
    html = (elsewhere / "report.html").read_text()
    assert "No plans to analyse." not in html and "hallucinated % of waypoints" in html


def test_the_report_loads_each_scene_folder_once_and_only_for_the_images_it_shows(
    tmp_path: Path, synth_dir: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    data = tmp_path / "data"
    for sid in ("apple-0", "apple-1", "citrus-2"):
        shutil.copytree(synth_dir / sid, data / sid)
    run_dir = _run(tmp_path, data, ["qualitative", "harvested_vs_delta", "errors"])
    loads: Counter[str] = Counter()
    real = scene_module.load_scene

    def counted(folder: str | Path, *args: object, **kw: object) -> scene_module.Scene:
        loads[str(folder)] += 1
        return real(folder, *args, **kw)  # type: ignore[arg-type]

    monkeypatch.setattr(scene_module, "load_scene", counted)
    build_report(run_dir)
    assert sorted(loads) == sorted(str(data / s) for s in ("apple-0", "apple-1", "citrus-2"))
    assert set(loads.values()) == {1}, loads  # thumbnails and the qualitative figure share one load
    assert (run_dir / "figures" / "qualitative_apple-0.png").is_file()
    assert (run_dir / "tables" / "failures.md").is_file()


def _v2_folder(tmp_path: Path, scenes: Path) -> Path:
    run_dir = tmp_path / "v2"
    run_dir.mkdir()
    for name in (RECORDS, "config.yaml"):
        (run_dir / name).write_text((V2_RUN / name).read_text().replace("@SCENES@", str(scenes)))
    return run_dir


def test_a_folder_of_schema_2_is_upgraded_its_report_says_to_rescore_and_rescore_stores_the_breakdowns(
    tmp_path: Path,
) -> None:
    lines = [json.loads(x) for x in (V2_RUN / RECORDS).read_text().splitlines()]
    assert {x["schema"] for x in lines} == {"harvestbench.record/2"} and not any("breakdown" in x for x in lines)
    scenes = tmp_path / "scenes"
    run_dir = _v2_folder(tmp_path, scenes)  # its scenes are not here yet: the upgrade needs none
    recs = read_records(run_dir)
    assert {r["schema"] for r in recs} == {"harvestbench.record/3"} and all(r["breakdown"] is None for r in recs)
    assert all(r["metrics"]["n_gt"] > 0 for r in recs)  # what needs no scene is all kept
    res = runner.invoke(app, ["report", str(run_dir)])
    assert res.exit_code == 0, res.output
    rows = {ln.split(" | ")[0].lstrip("| ") for ln in (run_dir / "tables" / "main.md").read_text().splitlines()}
    assert {"Zone baseline", "Greedy baseline", "Traditional (colour + box)"} <= rows, rows  # as the records say
    html = (run_dir / "report.html").read_text()
    assert "6 scored records were written before failure breakdowns were stored" in html
    assert "harvestbench rescore" in html and not (run_dir / "tables" / "failures.md").exists()
    for i, group in enumerate(((2, 4), (5, 10))):  # the scenes the fixture was run on, rebuilt
        cfg = SynthConfig(crop="apple", fruits=group)  # type: ignore[arg-type]
        write_synthetic_scene(cfg, 11, i, f"apple-{i}", scenes / f"apple-{i}")
    res = runner.invoke(app, ["rescore", str(run_dir)])
    assert res.exit_code == 0 and "rescored 6 records; 6 changed" in res.output, res.output
    lines = [json.loads(x) for x in (run_dir / RECORDS).read_text().splitlines()]
    assert {x["schema"] for x in lines} == {"harvestbench.record/3"} and all(x["breakdown"] for x in lines)
    old = {x["key"]: x for x in (json.loads(y) for y in (V2_RUN / RECORDS).read_text().splitlines())}
    for x in lines:  # the same scenes, the same scorer: only the breakdown is new
        assert x["metrics"] == old[x["key"]]["metrics"], x["key"]
    assert runner.invoke(app, ["report", str(run_dir)]).exit_code == 0
    assert "written before failure breakdowns" not in (run_dir / "report.html").read_text()
    assert "Zone baseline" in (run_dir / "tables" / "failures.md").read_text()


def test_records_read_from_their_json_text_equal_those_read_through_the_upgrade_path(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    """`read_records` validates a current line from its JSON text and anything else through
    `Record.from_json`: both give the same records; an older schema is upgraded, a torn line is
    dropped, a line that is not a record is named and skipped, and the garbage collector it pauses
    while reading is on again afterwards."""
    import gc

    from harvestbench.records import Record
    from harvestbench.records import read_records as read_typed

    v2_lines = (V2_RUN / RECORDS).read_text().splitlines()
    upgraded = [Record.from_json(json.loads(line)) for line in v2_lines]
    current = [rec.to_line() for rec in upgraded]
    assert all('"schema": "harvestbench.record/3"' in line for line in current)
    compact = json.dumps(json.loads(current[0]), separators=(",", ":"))  # not to_line's spacing: the slow path
    foreign = json.dumps({**json.loads(current[1]), "status": "finished"})  # valid JSON, not a record
    run = tmp_path / "mixed"
    run.mkdir()
    lines = [*current, compact, v2_lines[0], foreign, '{"key": "torn']
    (run / RECORDS).write_text("\n".join(lines) + "\n")
    assert gc.isenabled()
    got = read_typed(run)
    assert gc.isenabled()
    assert got == [*upgraded, upgraded[0], upgraded[0]]
    assert [r.to_line() for r in got[: len(current)]] == current
    assert f"{run / RECORDS}:{len(current) + 3}: not a record" in capsys.readouterr().err


def test_the_scene_browser_shows_one_sample_per_row_and_scene_whatever_the_repeats() -> None:
    """The browser's data grows with the rows and scenes, not the repeats: per scene, one sample
    of each (method, variant, zone, depth, arms), the lowest repeat that is done, with the number
    of repeats beside it."""
    from harvestbench.records import Record
    from harvestbench.report.compact import rows_of
    from harvestbench.report.scenes import scene_payload

    base = [Record.from_json(json.loads(line)) for line in (V2_RUN / RECORDS).read_text().splitlines()]
    base = [r.model_copy(update={"scene_dir": None}) for r in base]  # no images: the data only
    recs = []
    for r in base:
        for repeat in (3, 1, 2, 0):
            failed = repeat == 0 and r.sample.method == "zone"  # its lowest repeat errored
            update: dict[str, object] = {"sample": r.sample.model_copy(update={"repeat": repeat})}
            if failed:
                update.update(status="error", error_kind="timeout", error="deadline", metrics=None)
            recs.append(r.model_copy(update=update))
    payload = scene_payload(rows_of(recs))
    assert [p["scene"] for p in payload] == ["apple-0", "apple-1"]
    for p in payload:
        shown = {s["method"]: (s["repeat"], s["repeats"], s["status"]) for s in p["samples"]}
        assert len(p["samples"]) == 3
        assert shown["Zone baseline"] == (1, 4, "done")
        assert shown["Greedy baseline"] == (0, 4, "done")
