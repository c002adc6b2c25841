"""A metric and a planner added through their tables alone appear in the records, the tables and
the HTML report (docs/extending.md)."""

from __future__ import annotations

from pathlib import Path

import pytest
import yaml
from typer.testing import CliRunner

from harvestbench import methods, metric_table
from harvestbench.cli import app
from harvestbench.records import read_records


def _idle(scene: object, robot: object, opts: object) -> methods.Planned:
    from harvestbench.plan import Plan
    from harvestbench.planners import PlannerReport, PlannerResult

    n = len(scene.fruits)  # type: ignore[attr-defined]
    report = PlannerReport("idle", "feasible", 0.0, 0.0, n, 0, 0.0, 0.0, 0.0)
    return methods.Planned(PlannerResult(Plan.empty(robot.num_arms), report))  # type: ignore[attr-defined]


def test_a_metric_and_a_planner_through_their_tables(
    tmp_path: Path, synth_dir: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    spec = metric_table.MetricSpec(
        "waypoints_per_fruit", "Waypoints per fruit", "WP/fruit", "", False, "mean",
        lambda m: (float(m["waypoints_per_fruit"]), 1.0), "Waypoints planned per ground-truth fruit.",
        compute=lambda score: score.n_pred / score.n_gt,
    )  # fmt: skip
    metric_table.METRICS.append(spec)  # one entry in the metric table, read by every consumer
    monkeypatch.setitem(methods.PLANNERS, "idle", methods.PlannerSpec("Idle planner", _idle))
    try:
        _run_and_check(tmp_path, synth_dir)
    finally:
        metric_table.METRICS.remove(spec)


def _run_and_check(tmp_path: Path, synth_dir: Path) -> None:
    cfg = tmp_path / "c.yaml"
    cfg.write_text(yaml.safe_dump({"name": "ext", "datasets": [str(synth_dir)], "limit": 2,
                                   "planners": ["idle", "zone"], "models": [], "figures": []}))  # fmt: skip
    res = CliRunner().invoke(app, ["run", str(cfg), "--out", str(tmp_path / "run")])
    assert res.exit_code == 0, res.output
    recs = read_records(tmp_path / "run")
    assert {r.method for r in recs} == {"idle", "zone"}
    for r in recs:
        assert r.metrics is not None and r.metrics["waypoints_per_fruit"] == r.metrics["n_pred"] / r.metrics["n_gt"]
    md = (tmp_path / "run" / "tables" / "main.md").read_text()
    assert "Waypoints per fruit" in md.splitlines()[0] and "| Idle planner |" in md
    idle = next(line for line in md.splitlines() if line.startswith("| Idle planner |"))
    assert "| 0.00 [0.00, 0.00] |" in idle  # the idle planner plans no waypoint
    html = (tmp_path / "run" / "report.html").read_text()
    assert "Waypoints per fruit" in html and "Idle planner" in html
    assert "Waypoints planned per ground-truth fruit." in html  # its definition, from the table
