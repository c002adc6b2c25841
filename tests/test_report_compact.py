"""The report's compact rows (issue 25: its memory grows with the rows and scenes shown, not with
the records): the rows streamed from the records file give every table, the failure analysis,
the perception and layout tables, the paired comparisons and the scene browser exactly as the
full records do; the aggregates are those of the metric table over the records' own metrics; no
parsed record is held while the page is written; a user's figure still gets full records."""

from __future__ import annotations

import gc
import json
import shutil
from collections import Counter
from pathlib import Path

import pytest
import yaml
from typer.testing import CliRunner

from fake_providers import FakeProviderServer
from harvestbench.cli import app
from harvestbench.data.samples import Sample
from harvestbench.metric_table import table_aggregate
from harvestbench.records import RECORDS, Record, error_summary
from harvestbench.report import build as build_module
from harvestbench.report import html as html_module
from harvestbench.report.build import build_report, csv_text, latex, markdown, variant_summary
from harvestbench.report.compact import (
    LIFTED,
    Row,
    RowSample,
    full_records,
    load_records,
    load_rows,
    rows_of,
)
from harvestbench.report.failure_table import failure_markdown, failure_rows
from harvestbench.report.figures import FIGURES, register_figure
from harvestbench.report.layouts import layout_markdown
from harvestbench.report.paired import paired_markdown, paired_rows
from harvestbench.report.perception_table import perception_markdown
from harvestbench.report.rows import array_label, group_records
from harvestbench.report.scenes import one_load_each, scene_payload
from loopback import loopback_registry

runner = CliRunner()


@pytest.fixture(scope="module")
def run_dir(tmp_path_factory: pytest.TempPathFactory, synth_dir: Path) -> Path:
    """A real run (planners, the Traditional pipeline, a loopback model on two variants with
    depth lifting), then lines a long run has: a key retried (an error, then done), errors of
    their own, a parking plan, a record without breakdown and unknown usage, a foreign line and a
    torn tail."""
    tmp = tmp_path_factory.mktemp("compact")
    data = tmp / "data"
    for sid in ("apple-0", "citrus-1"):
        shutil.copytree(synth_dir / sid, data / sid)
    with FakeProviderServer() as srv:
        reg = loopback_registry(tmp, srv.url)
        cfg = tmp / "cfg.yaml"
        cfg.write_text(yaml.safe_dump({"name": "compact", "datasets": [str(data)], "models": ["local-fake"],
                                       "planners": ["optimal", "traditional", "zone"], "variants": ["V1", "V2"],
                                       "arms": [2, 3], "lift_depth": True}))  # fmt: skip
        run = tmp / "run"
        res = runner.invoke(app, ["run", str(cfg), "--out", str(run), "--registry", str(reg), "--no-report"],
                            env={"HB_TEST_FAKE_KEY": "sk-test-HBSECRET0123456789"})  # fmt: skip
        assert res.exit_code == 0, res.output
    lines = (run / RECORDS).read_text().splitlines()
    recs = [json.loads(line) for line in lines]
    model = [r for r in recs if r["sample"]["kind"] == "model"]
    planned = next(r for r in recs if r["sample"]["method"] == "optimal" and r.get("perception") is None)
    gone = dict.fromkeys(("metrics", "plan", "breakdown", "metrics_depth_lifted"))
    retried = {**model[0], **gone, "status": "error", "error_kind": "timeout", "error": "deadline"}
    lone = [{**model[1], **gone, "key": f"zz{i}", "status": "error", "error_kind": "rate_limit", "error": f"429 #{i}"}
            for i in range(2)]  # fmt: skip
    parked = json.loads(json.dumps(planned))
    parked["key"], parked["solver"]["parking_waypoints"] = "zzpark", 2
    older = {**model[2], "key": "zzolder", "breakdown": None, "usage": None, "cost_usd": None}
    extra = [json.dumps(r) for r in (*lone, parked, older)]
    body = [json.dumps(retried), *lines, *extra, json.dumps({"key": "x", "status": "finished"})]
    (run / RECORDS).write_text("\n".join(body) + '\n{"key": "torn')
    return run


def test_streamed_rows_give_every_table_and_the_browser_of_the_full_records(run_dir: Path) -> None:
    rows = load_rows(run_dir, errors=True)
    full = load_records(run_dir)
    ref = rows_of(full)  # the same records, held in memory
    assert [r.key for r in rows] == [r.key for r in full] and any(r.key.endswith("-lifted") for r in rows)
    assert next(r for r in rows if r.key == json.loads((run_dir / RECORDS).read_text().splitlines()[0])["key"]).ok
    assert [(r.method, r.status) for r in full_records(rows)] == [(r.method, r.status) for r in full]
    assert full_records(rows) == full  # read again by offset, the derived rows made again
    for by in (["method", "dataset"], ["method", "dataset", "variant", "arms", "repeat", "layout"]):
        mine, theirs = group_records(rows, by), group_records(ref, by)
        for fn in (markdown, latex, csv_text):
            assert fn(mine, by) == fn(theirs, by)
    assert variant_summary(rows) == variant_summary(ref) != ""
    plain = [r for r in rows if not r.method.endswith(LIFTED)]
    plain_ref = [r for r in ref if not r.method.endswith(LIFTED)]
    assert paired_markdown(paired_rows(plain)) == paired_markdown(paired_rows(plain_ref)) != ""
    assert perception_markdown(rows) == perception_markdown(ref) != ""
    assert layout_markdown(rows) == layout_markdown(ref) != ""
    failures = failure_rows(plain, array_label)
    assert failure_markdown(failures) == failure_markdown(failure_rows(plain_ref, array_label)) != ""
    notes = [f.parking_note() for f in failures]
    assert notes == [f.parking_note() for f in failure_rows(plain_ref, array_label)]
    assert any(n.startswith("Optimal planner / ") for n in notes)  # the parking plan added above, at least
    assert (
        error_summary(rows) == error_summary(full) == ["local-fake: 2 x rate_limit (e.g. 429 #0)"]
    )  # the retried key's error is gone
    with one_load_each():
        assert scene_payload(rows) == scene_payload(ref)


def test_the_aggregates_and_failure_counts_are_those_of_the_records_themselves(run_dir: Path) -> None:
    """The packed parts give the metric table's own numbers over the records' metrics, and the
    counted breakdowns the counts of the stored category lists."""
    rows, full = load_rows(run_dir), load_records(run_dir)
    groups = group_records(rows, ["method", "dataset"])
    for g in groups:
        keys = {r.key for r in g.records}
        mine = [r.metrics for r in full if r.key in keys and r.metrics is not None]
        assert g.agg is not None and g.agg.values == table_aggregate(mine)
        assert g.agg.n_fruit == sum(m.n_gt for m in mine)
    fr = {(f.method, f.dataset): f for f in failure_rows(rows, array_label)}
    by_row: dict[tuple[str, str], Counter[str]] = {}
    for rec, row in zip(full, rows, strict=True):
        if rec.ok and rec.breakdown is not None:
            by_row.setdefault((array_label(row), rec.sample.dataset), Counter()).update(rec.breakdown.waypoints)
    assert {k: f.waypoints for k, f in fr.items()} == by_row


def test_a_report_holds_no_parsed_record_while_it_writes_the_page(
    run_dir: Path, tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    run = tmp_path / "run"
    shutil.copytree(run_dir, run)
    page = html_module.html_page
    alive: list[int] = []

    def counted(data: html_module.ReportData) -> str:
        gc.collect()
        alive.append(sum(type(o) is Record for o in gc.get_objects()))  # isinstance would wake lazy attributes (torch)
        assert all(isinstance(r, Row) for r in data.records)
        return page(data)

    monkeypatch.setattr(html_module, "html_page", counted)
    build_report(run)
    assert alive == [0]
    assert (run / "report.html").is_file() and "local-fake + depth lifting" in (run / "tables/main.md").read_text()


def test_a_figure_registered_from_outside_gets_the_full_records(run_dir: Path, tmp_path: Path) -> None:
    got: list[list[Record]] = []

    def mine(records: list[Record], out: Path) -> list[Path]:
        got.append(list(records))
        return []

    register_figure("compact-test", mine)
    try:
        run = tmp_path / "run"
        shutil.copytree(run_dir, run)
        build_module.build(run, figures=["compact-test", "errors"])
    finally:
        FIGURES.unregister("compact-test")
    (records,) = got
    assert records and all(isinstance(r, Record) and r.ok for r in records)
    assert records == [r for r in load_records(run_dir) if r.ok]


def test_a_row_sample_has_every_field_of_a_sample() -> None:
    assert set(RowSample.__slots__) == set(Sample.model_fields)


def test_resamples_drawn_in_blocks_give_the_intervals_of_one_draw(monkeypatch: pytest.MonkeyPatch) -> None:
    """A row's 1,000 bootstrap resamples are drawn in blocks (memory bounded whatever the row's
    size): the same indices, so the same estimates to the bit, as drawing them at once."""
    import numpy as np

    from harvestbench import metric_table
    from harvestbench.metric_table import METRICS, boot_index, estimate_parts, table_aggregate_parts

    rng = np.random.default_rng(5)
    for n in (1, 3, 50, 2000):
        parts = rng.random((n, len(METRICS), 2))
        parts[:, :, 1] = np.round(3 * parts[:, :, 1])  # some denominators 0
        for n_boot in (0, 1000):
            idx = boot_index(n, n_boot)
            at_once = {s.name: estimate_parts(s, np.ascontiguousarray(parts[:, j]), idx) for j, s in enumerate(METRICS)}
            for block in (1 << 20, 777, 3):
                monkeypatch.setattr(metric_table, "BOOT_BLOCK", block)
                assert table_aggregate_parts(parts, n_boot) == at_once, (n, n_boot, block)
