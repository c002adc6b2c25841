"""A run config with an arm array (`layouts: [[2, 2]]`, `partition: equal_load`) through
`harvestbench run` and `report`: the optimal, zone, greedy and Traditional rows and a model row on
a loopback server, whose records, tables and failure analysis name the rows and columns."""

from __future__ import annotations

import json
from collections.abc import Iterator
from pathlib import Path

import pytest
from typer.testing import CliRunner

from fake_providers import FakeProviderServer
from harvestbench.cli import app
from harvestbench.experiments.config import ConfigError, load_config
from harvestbench.vlm.prompt import ARRAY_TEMPLATE_VERSION, TEMPLATE_VERSION
from loopback import loopback_registry
from recs import read_records

runner = CliRunner()


@pytest.fixture()
def server() -> Iterator[FakeProviderServer]:
    with FakeProviderServer() as srv:
        yield srv


def _config(tmp_path: Path, synth_dir: Path, **extra: object) -> Path:
    cfg = {
        "name": "arr",
        "datasets": [str(synth_dir)],
        "scenes": ["apple-1", "apple-2"],
        "planners": ["optimal", "zone", "greedy", "traditional"],
        "models": ["local-fake"],
        "layouts": [[2, 2]],
        "partition": "equal_load",
        "time_limit_s": 1.0,
        "group_by": ["method", "dataset", "layout", "partition"],
        "figures": ["harvested_vs_delta", "layouts"],
        **extra,
    }
    path = tmp_path / "cfg.yaml"
    path.write_text(json.dumps(cfg))
    return path


def test_a_2x2_array_runs_and_reports_every_row(
    tmp_path: Path, synth_dir: Path, server: FakeProviderServer, monkeypatch: pytest.MonkeyPatch
) -> None:
    # the model puts every waypoint on Arm_1 (row 1): some of them out of its reach
    server.state.reply = json.dumps({"trajectory_steps_meters": {"Arm_1": [[0.0, 3.0, -0.5], [0.1, 3.0, 0.6]]}})
    monkeypatch.setenv("HB_TEST_FAKE_KEY", "sk-test-arrays")
    run_dir = tmp_path / "run"
    reg = loopback_registry(tmp_path, server.url)
    res = runner.invoke(app, ["run", str(_config(tmp_path, synth_dir)), "--out", str(run_dir), "--registry", str(reg)])
    assert res.exit_code == 0, res.output
    records = read_records(run_dir)
    assert len(records) == 2 * 5 and all(r["status"] == "done" for r in records)
    for r in records:
        assert r["sample"]["rows"] == 2 and r["sample"]["arms"] == 4 and r["sample"]["partition"] == "equal_load"
        assert "reach_violation" in r["metrics"]
    planners = [r for r in records if r["sample"]["kind"] == "planner"]
    for r in planners:
        assert r["solver"]["layout"] == [2, 2] and len(r["solver"]["rows"]) == 2
        assert r["metrics"]["reach_violation"] is False
    for r in (r for r in planners if r["sample"]["method"] == "optimal"):  # the array's makespan and proven bound
        rows = r["solver"]["rows"]
        assert r["solver"]["bound_valid"] and r["solver"]["makespan_s"] == max(row["makespan_s"] for row in rows)
        assert r["solver"]["objective_bound_makespan_s"] <= r["solver"]["makespan_s"]
    models = [r for r in records if r["sample"]["kind"] == "model"]
    assert {r["template_version"] for r in models} == {ARRAY_TEMPLATE_VERSION} != {TEMPLATE_VERSION}
    text = server.state.seen[0].body["messages"][0]["content"]
    prompt = "".join(p.get("text", "") for p in text) if isinstance(text, list) else text
    assert "in 2 rows of 2" in prompt and "- Arm_4: row 2 of 2, position 2 of 2; Z" in prompt
    assert any(r["metrics"]["reach_violation"] for r in models)
    main = (run_dir / "tables" / "main.md").read_text()
    assert "| Layout | Partition |" in main and "| 2x2 | equal_load |" in main
    for row in ("Optimal planner", "Zone baseline", "Greedy baseline", "local-fake"):
        assert row in main
    failures = (run_dir / "tables" / "failures.md").read_text()
    assert "out of reach % of waypoints" in failures and "local-fake [2x2 equal_load]" in failures
    assert "Out of reach (arm arrays)" in failures
    assert "local-fake [2x2 equal_load] / " in failures and "by arm: Arm_1 (row 1, col 1): " in failures
    layouts = (run_dir / "tables" / "layouts.md").read_text()
    assert "### Makespan s by layout" in layouts and "| Method | Dataset | 2x2 equal_load |" in layouts
    assert (run_dir / "figures" / "layouts.png").is_file()
    html = (run_dir / "report.html").read_text()
    assert "Arm_1 (row 1, col 1): " in html and "2x2" in html


def test_layouts_and_arms_in_a_config(tmp_path: Path, synth_dir: Path) -> None:
    cfg = load_config(_config(tmp_path, synth_dir, partition=["equal_load", "equal_height"], layouts=[[1, 4], [2, 2]]))
    assert cfg.layout_list() == [(1, 4), (2, 2)]
    from harvestbench.data.samples import samples_of

    samples = samples_of(cfg, [])
    per_scene = {(s.rows, s.arms, s.partition) for s in samples if s.scene == "apple-1" and s.method == "zone"}
    assert per_scene == {(1, 4, "equal_load"), (2, 4, "equal_load"), (2, 4, "equal_height")}
    assert len({s.key for s in samples}) == len(samples)
    one_row = next(s for s in samples if s.rows == 1)
    assert "rows" not in one_row.to_json() and "partition" not in one_row.to_json()
    with pytest.raises(ConfigError, match="arms or layouts, not both"):
        load_config(_config(tmp_path, synth_dir, arms=[4]))
    with pytest.raises(ConfigError, match="partition"):
        load_config(_config(tmp_path, synth_dir, partition="by_colour"))
    assert load_config(_config(tmp_path, synth_dir, layouts=None, arms=[3])).layout_list() == [(1, 3)]


def test_the_arm_layout_study_runs_with_its_table_and_figure(tmp_path: Path) -> None:
    """configs/arm_layout.yaml (every layout, both partitions) on one tall scene, for the planners
    (a shorter budget here; the shipped config's models are the keyed ones, none here)."""
    from harvestbench.demo import CONFIG_DIR
    from harvestbench.experiments.run import run_experiment
    from harvestbench.report.build import build_report

    cfg = load_config(CONFIG_DIR / "arm_layout.yaml")
    assert cfg.layout_list() == [(1, 4), (2, 2), (4, 1), (1, 6), (2, 3), (3, 2)]
    cfg = cfg.model_copy(update={"limit": 1, "planners": ["optimal", "zone", "greedy"], "time_limit_s": 0.5})
    run_experiment(cfg, tmp_path / "run", [])
    build_report(tmp_path / "run")
    records = read_records(tmp_path / "run")
    assert len(records) == 3 * (2 + 4 * 2) and all(r["status"] == "done" for r in records)
    layouts = (tmp_path / "run" / "tables" / "layouts.md").read_text()
    head = next(line for line in layouts.splitlines() if line.startswith("| Method"))
    assert head == (
        "| Method | Dataset | 1x4 | 2x2 equal_height | 2x2 equal_load | 4x1 equal_height | 4x1 equal_load | 1x6 "
        "| 2x3 equal_height | 2x3 equal_load | 3x2 equal_height | 3x2 equal_load |"
    )
    assert "| Optimal planner | synthetic-apple-tall |" in layouts and "–" not in layouts
    assert {"layouts.png", "layouts.pdf"} <= {p.name for p in (tmp_path / "run" / "figures").iterdir()}
    main = (tmp_path / "run" / "tables" / "main.md").read_text()
    assert "| Optimal planner | 1x4 | - |" in main and "| Optimal planner | 3x2 | equal_height |" in main


def test_ask_with_rows_sends_the_array_prompt_and_scores_the_array(
    tmp_path: Path, synth_dir: Path, server: FakeProviderServer, monkeypatch: pytest.MonkeyPatch
) -> None:
    server.state.reply = json.dumps({"trajectory_steps_meters": {"Arm_3": [[0.0, 3.0, -2.0]]}})  # row 2, far below
    monkeypatch.setenv("HB_TEST_FAKE_KEY", "sk-test-arrays")
    reg = loopback_registry(tmp_path, server.url)
    args = ["ask", str(synth_dir / "apple-2"), "--model", "local-fake", "--registry", str(reg), "--no-cache", "--json"]
    res = runner.invoke(app, [*args, "--arms", "4", "--rows", "2"])
    assert res.exit_code == 0, res.output
    rec = json.loads(res.stdout)
    assert rec["sample"]["rows"] == 2 and rec["sample"]["partition"] == "equal_load"
    assert rec["template_version"] == ARRAY_TEMPLATE_VERSION
    assert rec["metrics"]["reach_violation"] is True and rec["breakdown"]["waypoints"] == ["out of reach"]
    content = server.state.seen[-1].body["messages"][0]["content"]
    assert "in 2 rows of 2" in "".join(p.get("text", "") for p in content)
    one_row = json.loads(runner.invoke(app, [*args, "--arms", "4"]).stdout)
    assert "rows" not in one_row["sample"] and one_row["template_version"] == TEMPLATE_VERSION
    assert one_row["key"] != rec["key"]
