"""The report's figures as drawn (issue 26): every text artist of every figure lies inside its
figure, lines with the same values stay visible, and the qualitative panels come in one fixed
order with readable titles; the failure analysis explains the optimal planner's parking waypoints."""

from __future__ import annotations

import shutil
from pathlib import Path
from typing import Any

import pytest
import yaml
from typer.testing import CliRunner

from fake_providers import FakeProviderServer
from harvestbench.cli import app
from harvestbench.record_parts import PlannerReportJSON
from harvestbench.report import figures
from harvestbench.report.build import build_report, load_run
from harvestbench.report.compact import rows_of
from harvestbench.report.failure_table import PARKING_NOTE, failure_rows
from harvestbench.report.rows import label
from loopback import loopback_registry

runner = CliRunner()


def _run(tmp_path: Path, synth_dir: Path, planners: list[str], models: list[str]) -> Path:
    data = tmp_path / "data"
    for sid in ("apple-0", "citrus-1"):
        shutil.copytree(synth_dir / sid, data / sid)
    with FakeProviderServer() as srv:
        reg = loopback_registry(tmp_path, srv.url)
        cfg = tmp_path / "cfg.yaml"
        cfg.write_text(yaml.safe_dump({"name": "fig", "datasets": [str(data)], "planners": planners,
                                       "models": models, "variants": ["V1"], "arms": [2]}))  # fmt: skip
        run_dir = tmp_path / "run"
        res = runner.invoke(app, ["run", str(cfg), "--out", str(run_dir), "--registry", str(reg), "--no-report"],
                            env={"HB_TEST_FAKE_KEY": "sk-test-HBSECRET0123456789"})  # fmt: skip
        assert res.exit_code == 0, res.output
    return run_dir


def _outside(fig: Any) -> list[tuple[str, Any]]:
    """The texts a drawn figure shows whose extent leaves the figure (a pixel of slack). Only the
    texts drawn count: matplotlib keeps labels of ticks outside the view, or of an axis turned off,
    and draws none of them."""
    from matplotlib.text import Text

    drawn: list[Text] = []
    draw = Text.draw

    def spy(self: Text, renderer: Any) -> Any:
        drawn.append(self)
        return draw(self, renderer)

    Text.draw = spy  # type: ignore[method-assign]
    try:
        fig.canvas.draw()
    finally:
        Text.draw = draw  # type: ignore[method-assign]
    renderer = fig.canvas.get_renderer()
    box = fig.bbox
    out = []
    for t in drawn:
        if not t.get_visible() or not t.get_text().strip():
            continue
        e = t.get_window_extent(renderer)
        if e.x0 < box.x0 - 1 or e.y0 < box.y0 - 1 or e.x1 > box.x1 + 1 or e.y1 > box.y1 + 1:
            out.append((t.get_text(), e))
    assert drawn, "no text drawn"
    return out


def test_every_figure_keeps_its_text_inside_and_its_lines_and_panels_readable(
    tmp_path: Path, synth_dir: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    run_dir = _run(tmp_path, synth_dir, ["optimal", "traditional", "zone"], ["local-fake"])
    drawn: dict[str, Any] = {}
    save = figures.save_figure

    def checked(fig: Any, out: Path, name: str) -> list[Path]:
        assert not _outside(fig), (name, _outside(fig))
        drawn[name] = [
            ([(ln.get_marker(), ln.get_linestyle(), ln.get_markersize(), ln.get_ydata().tolist()) for ln in ax.lines],
             ax.get_title(), ax.title.get_fontsize())
            for ax in fig.axes
        ]  # fmt: skip
        return save(fig, out, name)

    monkeypatch.setattr(figures, "save_figure", checked)
    build_report(run_dir, figures=list(figures.FIGURES))
    qualitative = sorted(n for n in drawn if n.startswith("qualitative_"))
    assert {"harvested_vs_delta", "errors", "fruit_count", "arm_count", "failures"} <= set(drawn)
    assert len(qualitative) == 2, sorted(drawn)
    for panel in drawn["harvested_vs_delta"]:
        lines = panel[0]
        assert len({(m, s) for m, s, _, _ in lines}) == len(lines)  # each row its own marker and dash
        sizes = [size for _, _, size, _ in lines]
        assert sizes == sorted(sizes, reverse=True) and len(set(sizes)) == len(sizes)  # earlier ones show around
        assert any(a[3] == b[3] for i, a in enumerate(lines) for b in lines[i + 1 :])  # identical values drawn
    orders = []
    for name in qualitative:
        panels = drawn[name][2:]  # after the input image and the 3D localisation
        titles = [t.rsplit(":", 1)[0] for _, t, _ in panels]
        assert all(size >= 12 for _, _, size in drawn[name]), name
        orders.append(titles)
    assert orders[0] == orders[1], orders  # the same order in every scene
    assert orders[0][0] == "Optimal planner" and orders[0][-1] == "local-fake", orders[0]
    assert orders[0].index("Zone baseline") > orders[0].index(next(t for t in orders[0] if t.startswith("Trad")))


def test_parking_waypoints_are_explained_and_counted_as_measured(tmp_path: Path, synth_dir: Path) -> None:
    from harvestbench.report.html import ReportData, failures_html

    run_dir = _run(tmp_path, synth_dir, ["optimal", "zone"], [])
    records = load_run(run_dir)
    assert all(not (r.solver and r.solver.get("parking_waypoints")) for r in records)
    plain = failure_rows(rows_of(records), label)
    assert all(not r.parking_note() for r in plain)
    # a plan of the parking fallback (as planners/parking.py reports it): its row says so
    parked = [
        r.model_copy(update={"solver": PlannerReportJSON.model_validate({**r.solver.model_dump(),
                                                                         "parking_waypoints": 1})})
        if r.solver is not None and r.method == "optimal" else r
        for r in records
    ]  # fmt: skip
    rows = failure_rows(rows_of(parked), label)
    assert [(r.method, r.dataset, r.fruit, r.waypoints) for r in rows] == [
        (r.method, r.dataset, r.fruit, r.waypoints) for r in plain
    ]  # the breakdown is what was measured
    notes = [r.parking_note() for r in rows if r.parking_note()]
    assert notes and all(n.startswith("Optimal planner / ") for n in notes)
    for r in rows:
        if r.method == "Optimal planner":  # one parking waypoint per plan, each plan of the row
            assert f": {r.parked_scenes} parking waypoints in {r.parked_scenes} plans; " in r.parking_note()
    html = failures_html(ReportData(run_dir, rows_of(parked), [], ["method"], [], {}, failures=rows))
    assert PARKING_NOTE.split(":")[0] in html and "outside the fruit" in html
    assert "Parking waypoints" not in failures_html(
        ReportData(run_dir, rows_of(records), [], ["method"], [], {}, failures=plain)
    )


def test_the_error_figure_of_rows_without_a_matched_waypoint_says_so_without_a_warning(tmp_path: Path) -> None:
    """A dataset where no row's waypoint matched a fruit (every reply empty) has no point to place:
    the panel says so, and matplotlib is never asked for a legend of nothing (its warning used to
    reach the console of every such run)."""
    import warnings

    from harvestbench.records import Record

    deltas = ("1.0", "0.5", "0.25")
    metrics = {
        "scene": "s", "parse_status": "ok", "n_gt": 3, "n_pred": 0, "detection_ratio": 0.0, "n_detected": 0,
        "harvested_ratio": dict.fromkeys(deltas, 0.0), "n_harvested": dict.fromkeys(deltas, 0),
        "order_violation": False, "kinematic_collision": False, "trajectory_distance_m": 0.0, "makespan_s": 0.0,
        "lateral_error_m": None, "depth_error_m": None, "dropped_waypoints": 0, "dropped_arms": 0,
        "first_conflict": None,
    }  # fmt: skip
    sample = {"dataset": "d", "scene": "s", "fruit_group": "<5", "method": "m", "kind": "model", "variant": "V1",
              "zone": "none", "depth": "none", "arms": 2, "repeat": 0}  # fmt: skip
    empty = Record.model_validate({"key": "k", "status": "done", "sample": sample, "metrics": metrics})
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        paths = figures.fig_errors(rows_of([empty]), tmp_path)
    assert paths and all(p.is_file() for p in paths)
