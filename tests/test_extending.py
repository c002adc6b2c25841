"""Extensions through their tables alone (docs/extending.md): a metric and a planner appear in
the records, the tables and the HTML report; a planner, a detector and a figure registered by a
module outside the package run through `harvestbench run`, `report` and `plan`; a name taken
twice and an unknown name are errors that say so."""

from __future__ import annotations

import importlib
import json
import sys
import textwrap
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import pytest
import yaml
from typer.testing import CliRunner

from harvestbench import crops, methods, metric_table
from harvestbench.cli import app
from harvestbench.experiments.config import ConfigError, load_config
from harvestbench.experiments.executors.table import EXECUTORS
from harvestbench.perception.pipeline import DETECTORS, SEGMENTERS
from harvestbench.planners import INSTANCE_PLANNERS
from harvestbench.records import read_records
from harvestbench.report.figures import FIGURES, register_figure
from harvestbench.table import DuplicateName, Table, UnknownName
from harvestbench.vlm.providers.table import PROVIDERS

TABLES: tuple[Table[Any], ...] = (
    methods.PLANNERS, INSTANCE_PLANNERS, DETECTORS, SEGMENTERS, EXECUTORS, FIGURES, PROVIDERS,
    metric_table.METRIC_TABLE, crops.CROPS,
)  # fmt: skip


@pytest.fixture
def restore_tables() -> Iterator[None]:
    """Every table as it was before the test (registrations are process state; xdist workers
    run many tests in one process)."""
    saved = [dict(t.items()) for t in TABLES]
    yield
    for table, before in zip(TABLES, saved, strict=True):
        for name in [n for n in table if n not in before]:
            table.unregister(name)
        for name, entry in before.items():
            if table.get(name) is not entry:
                table.register(name, entry, replace=True)


def _idle(scene: object, robot: object, opts: object) -> methods.Planned:
    from harvestbench.plan import Plan
    from harvestbench.planners import PlannerReport, PlannerResult

    n = len(scene.fruits)  # type: ignore[attr-defined]
    report = PlannerReport("idle", "feasible", 0.0, 0.0, n, 0, 0.0, 0.0, 0.0)
    return methods.Planned(PlannerResult(Plan.empty(robot.num_arms), report))  # type: ignore[attr-defined]


def test_a_metric_and_a_planner_through_their_tables(tmp_path: Path, synth_dir: Path, restore_tables: None) -> None:
    metric_table.register_metric(metric_table.MetricSpec(
        "waypoints_per_fruit", "Waypoints per fruit", "WP/fruit", "", False, "mean",
        lambda m: (float(m["waypoints_per_fruit"]), 1.0), "Waypoints planned per ground-truth fruit.",
        compute=lambda score: score.n_pred / score.n_gt,
    ))  # fmt: skip
    methods.register_planner("idle", methods.PlannerSpec("Idle planner", _idle))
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


# A user's module, outside the package: one planner, one detector and one figure, each one
# function (or class) and one registration.
PLUGIN = '''
from pathlib import Path

from harvestbench.methods import Planned, PlannerSpec, register_planner
from harvestbench.perception.pipeline import DetectorSpec, register_detector
from harvestbench.perception.types import Detection
from harvestbench.plan import Plan
from harvestbench.planners import PlannerReport, PlannerResult
from harvestbench.report.figures import register_figure


def plan_lone_arm(scene, robot, opts):
    """Arm 1 visits every fruit left to right; the other arms stay home."""
    pts = tuple(sorted(tuple(float(c) for c in f.center) for f in scene.fruits))
    n = len(pts)
    report = PlannerReport("lone-arm", "feasible", 0.0, 0.0, n, n, 0.0, 0.0, 0.0)
    plan = Plan(robot.num_arms, (pts,) + tuple(() for _ in range(robot.num_arms - 1)))
    return Planned(PlannerResult(plan, report))


class GroundTruthBoxes:
    """Detects exactly the scene's labelled boxes (an oracle detector)."""

    name = "gt-boxes"

    def __init__(self, scene):
        self.boxes = [tuple(f.bbox) for f in scene.fruits if f.bbox is not None]

    def detect(self, rgb, crop, depth=None):
        return [Detection(b, 1.0) for b in self.boxes]


def fig_method_counts(records, out):
    """Records per method, one bar each."""
    from collections import Counter

    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    counts = Counter(r.method for r in records)
    fig, ax = plt.subplots(figsize=(4, 3))
    ax.bar(list(counts), list(counts.values()))
    out.mkdir(parents=True, exist_ok=True)
    path = Path(out) / "method_counts.png"
    fig.savefig(path, metadata={"Software": None})
    plt.close(fig)
    return [path]


register_planner("lone-arm", PlannerSpec("Lone-arm planner", plan_lone_arm))
register_detector("gt-boxes", DetectorSpec("ground-truth boxes", lambda scene, _w, _opts: GroundTruthBoxes(scene)))
register_figure("method_counts", fig_method_counts)
'''


@pytest.fixture
def plugin(tmp_path: Path, monkeypatch: pytest.MonkeyPatch, restore_tables: None) -> Iterator[None]:
    """The user's module written outside the package and imported (its registrations undone after)."""
    folder = tmp_path / "user_code"
    folder.mkdir()
    (folder / "harvest_ext_user.py").write_text(textwrap.dedent(PLUGIN))
    monkeypatch.syspath_prepend(str(folder))
    importlib.import_module("harvest_ext_user")
    yield
    sys.modules.pop("harvest_ext_user", None)


def test_a_planner_detector_and_figure_from_outside_the_package(tmp_path: Path, synth_dir: Path, plugin: None) -> None:
    assert "lone-arm" in methods.PLANNERS and "gt-boxes" in DETECTORS and "method_counts" in FIGURES
    cfg = tmp_path / "c.yaml"
    cfg.write_text(yaml.safe_dump({
        "name": "user", "datasets": [str(synth_dir)], "limit": 2, "arms": [2], "models": [],
        "planners": ["lone-arm", "traditional", "zone"], "perception": {"detector": "gt-boxes"},
        "figures": ["method_counts"],
    }))  # fmt: skip
    run_dir = tmp_path / "run"
    runner = CliRunner()
    res = runner.invoke(app, ["run", str(cfg), "--out", str(run_dir), "--no-report"])
    assert res.exit_code == 0, res.output
    assert not (run_dir / "report.html").exists()
    res = runner.invoke(app, ["report", str(run_dir)])
    assert res.exit_code == 0, res.output

    recs = read_records(run_dir)
    assert {r.method for r in recs} == {"lone-arm", "traditional", "zone"} and all(r.status == "done" for r in recs)
    for r in (r for r in recs if r.method == "lone-arm"):  # its plan was scored: every fruit harvested
        assert r.metrics is not None and r.metrics["n_harvested"]["0.25"] == r.metrics["n_gt"] > 0
    trad = [r for r in recs if r.method == "traditional"]
    assert len(trad) == 2
    for r in trad:  # the registered detector ran, and its detections were lifted and planned
        assert r.perception is not None
        assert r.perception["pipeline"]["detector"] == "gt-boxes"
        assert r.perception["pipeline"]["label"] == "Traditional (ground-truth boxes + box)"
        acc = r.perception["accuracy"]
        assert acc["n_detections"] == acc["n_gt"] > 0 and acc["precision"] == acc["recall"] == 1.0
        assert len(r.perception["centers"]) == r.perception["lifting"]["lifted"] > 0
    md = (run_dir / "tables" / "main.md").read_text()
    assert "| Lone-arm planner |" in md and "| Zone baseline |" in md
    assert (run_dir / "figures" / "method_counts.png").is_file()
    html = (run_dir / "report.html").read_text()
    assert "Lone-arm planner" in html and 'alt="method_counts"' in html

    # `harvestbench plan` runs any planner of the table, the registered one included
    out = tmp_path / "plan.json"
    res = runner.invoke(app, ["plan", str(synth_dir / "apple-1"), "--planner", "lone-arm", "--arms", "2",
                              "--out", str(out)])  # fmt: skip
    assert res.exit_code == 0, res.output
    doc = json.loads(out.read_text())
    assert len(doc["trajectory_steps_meters"]["Arm_1"]) > 0 and doc["trajectory_steps_meters"]["Arm_2"] == []
    assert doc["solver"]["planner"] == "lone-arm"


def test_a_name_taken_twice_or_unknown_is_an_error_naming_the_known_ones(tmp_path: Path, restore_tables: None) -> None:
    spec = methods.PlannerSpec("Idle planner", _idle)
    with pytest.raises(DuplicateName, match="planner 'zone' is already registered"):
        methods.register_planner("zone", spec)
    assert methods.PLANNERS["zone"].label == "Zone baseline"
    with pytest.raises(DuplicateName, match="figure 'errors' is already registered"):
        register_figure("errors", lambda records, out: [])
    with pytest.raises(UnknownName) as err:
        methods.planner_spec("nope")
    assert (
        str(err.value) == "unknown planner 'nope'; known planners: optimal, traditional, zone, greedy, xzone-bottom-up"
    )
    assert isinstance(err.value, KeyError) and isinstance(err.value, ValueError)
    with pytest.raises(UnknownName, match="unknown figure 'nope'; known figures: harvested_vs_delta, fruit_count"):
        FIGURES["nope"]
    for table in TABLES:  # every table says what it has
        with pytest.raises(UnknownName, match=f"unknown {table.kind} 'nope'; known {table.kind}s: {next(iter(table))}"):
            table["nope"]
    # replace=True replaces in place; the order of the table is kept
    names = methods.PLANNERS.names()
    methods.register_planner("zone", spec, replace=True)
    assert methods.PLANNERS["zone"] is spec and methods.PLANNERS.names() == names
    # where a user meets them: a run config and the command line
    cfg = tmp_path / "c.yaml"
    cfg.write_text(yaml.safe_dump({"name": "x", "datasets": ["d"], "planners": ["nope"], "figures": []}))
    with pytest.raises(ConfigError, match="planners: unknown \\['nope'\\]; choose from optimal, traditional"):
        load_config(cfg)
    cfg.write_text(yaml.safe_dump({"name": "x", "datasets": ["d"], "planners": ["zone"], "figures": ["nope"]}))
    with pytest.raises(ConfigError, match="figures: unknown \\['nope'\\]; choose from harvested_vs_delta"):
        load_config(cfg)
    cfg.write_text(yaml.safe_dump({"name": "x", "datasets": ["d"], "executor": {"kind": "nope"}}))
    with pytest.raises(ConfigError, match="unknown executor 'nope'; known executors: local, ray"):
        load_config(cfg)
    res = CliRunner().invoke(app, ["plan", str(tmp_path), "--planner", "nope"])
    assert res.exit_code == 2 and "expected one of optimal, traditional, zone" in res.output


def test_a_temporary_registration_leaves_the_table_as_it_was() -> None:
    table: Table[int] = Table("thing")
    table.register("a", 1)
    table.register("b", 2)
    with table.registered("c", 3):
        assert table.names() == ("a", "b", "c") and table["c"] == 3
    with table.registered("a", 10, replace=True):
        assert table["a"] == 10
    assert table.names() == ("a", "b") and table["a"] == 1 and table.get("c") is None
    assert table.unregister("b") == 2 and list(table) == ["a"] and len(table) == 1
    with pytest.raises(ValueError, match="non-empty string"):
        table.register("", 0)
