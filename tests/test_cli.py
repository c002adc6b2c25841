import json
import subprocess
import sys
from pathlib import Path

import pytest
from typer.testing import CliRunner

from harvestbench.cli import app
from harvestbench.scene import load_scene

runner = CliRunner()


def _reply(tmp_path: Path, text: str) -> Path:
    p = tmp_path / "reply.txt"
    p.write_text(text)
    return p


def test_score_json_for_an_exact_plan(synth_dir: Path, tmp_path: Path) -> None:
    scene_dir = synth_dir / "apple-1"
    scene = load_scene(scene_dir)
    xs = sorted(scene.centers, key=lambda c: c[0])
    half = len(xs) // 2
    reply = "```json\n" + json.dumps({"trajectory_steps_meters": {"Arm_1": xs[:half], "Arm_2": xs[half:]}}) + "\n```"
    res = runner.invoke(app, ["score", str(scene_dir), str(_reply(tmp_path, reply)), "--arms", "2", "--json"])
    assert res.exit_code == 0, res.output
    out = json.loads(res.stdout)
    assert out["scene"] == scene.id and out["parse_status"] == "ok"
    assert out["n_gt"] == out["n_pred"] == len(xs)
    assert out["harvested_ratio"] == {"1.0": 1.0, "0.5": 1.0, "0.25": 1.0}
    assert out["detection_ratio"] == 1.0 and out["order_violation"] is False


def test_score_exits_zero_for_any_reply(synth_dir: Path, tmp_path: Path) -> None:
    for text in ["", "garbage {{{", "\x00\xff", '{"trajectory_steps_meters": {"Arm_9": [[1,2]]}}']:
        p = tmp_path / "r.bin"
        p.write_bytes(text.encode("utf-8", "surrogateescape") if isinstance(text, str) else text)
        res = runner.invoke(app, ["score", str(synth_dir / "citrus-0"), str(p), "--arms", "3", "--json"])
        assert res.exit_code == 0, res.output
        assert json.loads(res.stdout)["n_pred"] == 0
    (tmp_path / "bad.bin").write_bytes(b"\xff\xfe{\x80")
    res = runner.invoke(
        app,
        ["score", str(synth_dir / "citrus-0"), str(tmp_path / "bad.bin"), "--arms", "3", "--json"],
    )
    assert res.exit_code == 0 and json.loads(res.stdout)["parse_status"] == "failed"


def test_score_bad_scene_and_bad_flags(tmp_path: Path, synth_dir: Path) -> None:
    reply = _reply(tmp_path, "{}")
    res = runner.invoke(app, ["score", str(tmp_path / "nowhere"), str(reply), "--arms", "2", "--json"])
    assert res.exit_code == 2 and "scene.json: file not found" in res.stderr
    res = runner.invoke(app, ["score", str(synth_dir / "apple-0"), str(reply), "--arms", "0", "--json"])
    assert res.exit_code != 0
    res = runner.invoke(app, ["score", str(synth_dir / "apple-0"), str(tmp_path / "missing.txt"), "--arms", "2"])
    assert res.exit_code == 2 and "cannot read reply file" in res.stderr


def test_score_human_output_shows_first_conflict(synth_dir: Path, tmp_path: Path) -> None:
    scene = load_scene(synth_dir / "apple-2")
    xs = sorted(scene.centers, key=lambda c: c[0])
    reply = json.dumps({"trajectory_steps_meters": {"Arm_1": xs[-2:], "Arm_2": xs[:2]}})
    res = runner.invoke(app, ["score", str(synth_dir / "apple-2"), str(_reply(tmp_path, reply)), "--arms", "2"])
    assert res.exit_code == 0
    assert "first conflict" in res.stdout and "order_violation" in res.stdout


def test_data_synth_writes_valid_scenes(tmp_path: Path) -> None:
    res = runner.invoke(
        app,
        [
            "data",
            "synth",
            str(tmp_path / "out"),
            "--crop",
            "citrus",
            "--n",
            "2",
            "--seed",
            "3",
            "--fruits",
            "5-7",
            "--size",
            "320x240",
        ],
    )
    assert res.exit_code == 0, res.output
    folders = sorted((tmp_path / "out").iterdir())
    assert len(folders) == 2
    for f in folders:
        s = load_scene(f)
        assert s.crop == "citrus" and 5 <= len(s.fruits) <= 7 and s.camera.width == 320


def test_data_synth_rejects_bad_options(tmp_path: Path) -> None:
    for args in (["--crop", "pear"], ["--fruits", "9-3"], ["--size", "big"], ["--n", "0"]):
        res = runner.invoke(app, ["data", "synth", str(tmp_path), *args])
        assert res.exit_code == 2, args


def test_console_script_runs_as_a_process(synth_dir: Path, tmp_path: Path) -> None:
    exe = Path(sys.executable).with_name("harvestbench")
    proc = subprocess.run(
        [
            str(exe),
            "score",
            str(synth_dir / "apple-0"),
            str(_reply(tmp_path, "nothing")),
            "--arms",
            "2",
            "--json",
        ],
        capture_output=True,
        text=True,
        check=False,
    )
    assert proc.returncode == 0, proc.stderr
    assert set(json.loads(proc.stdout)) == {
        "scene",
        "parse_status",
        "n_gt",
        "n_pred",
        "detection_ratio",
        "harvested_ratio",
        "order_violation",
        "kinematic_collision",
        "trajectory_distance_m",
        "makespan_s",
    }


@pytest.mark.real_data  # counts or reads the packaged ak-fuji scenes
def test_demo_prints_the_baseline_table(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setenv("COLUMNS", "200")  # the same width under pytest-xdist (a pipe, 80 columns) as in a terminal
    res = runner.invoke(app, ["demo", "--scenes", "2", "--out", str(tmp_path / "demo")])
    assert res.exit_code == 0, res.output
    assert "Optimal planner" in res.stdout and "synthetic-citrus" in res.stdout and "report.html" in res.stdout
    recs = [json.loads(x) for x in (tmp_path / "demo" / "records.jsonl").read_text().splitlines()]
    assert len(recs) == 4 * (2 + 2 + 2)  # 4 keyless rows x 2 scenes of each of 3 datasets
    assert {r["sample"]["dataset"] for r in recs} == {"synthetic-apple", "synthetic-citrus", "ak-fuji"}
    opt = [r for r in recs if r["sample"]["method"] == "optimal"]
    assert all(r["metrics"]["harvested_ratio"]["0.25"] == 1.0 and not r["metrics"]["kinematic_collision"] for r in opt)
    table = (tmp_path / "demo" / "tables" / "main.md").read_text()
    assert (
        "| Optimal planner | synthetic-apple | 2 |" in table
        and "| Traditional (shape + depth + colour + box) | ak-fuji | 2 |" in table
    )
    assert (tmp_path / "demo" / "report.html").stat().st_size > 50_000
    before = (tmp_path / "demo" / "records.jsonl").read_bytes()
    again = runner.invoke(app, ["demo", "--scenes", "2", "--out", str(tmp_path / "demo")])
    assert again.exit_code == 0 and "Optimal planner" in again.stdout  # continued: nothing to run, table again
    assert (tmp_path / "demo" / "records.jsonl").read_bytes() == before and not (tmp_path / "demo.prev").exists()
    other = runner.invoke(app, ["demo", "--scenes", "2", "--arms", "2", "--out", str(tmp_path / "demo")])
    assert other.exit_code == 2 and "arms" in other.output and "--new" in other.output
    assert (tmp_path / "demo" / "records.jsonl").read_bytes() == before  # refused: nothing touched
    beside = runner.invoke(app, ["demo", "--scenes", "1", "--arms", "2", "--new", "--out", str(tmp_path / "demo")])
    assert beside.exit_code == 0, beside.output
    assert (tmp_path / "demo-2" / "records.jsonl").is_file()
    assert (tmp_path / "demo" / "records.jsonl").read_bytes() == before


def test_plan_writes_schedule_report_and_plot(synth_dir: Path, tmp_path: Path) -> None:
    out = tmp_path / "plan.json"
    png = tmp_path / "plan.png"
    res = runner.invoke(
        app,
        [
            "plan",
            str(synth_dir / "citrus-1"),
            "--planner",
            "optimal",
            "--arms",
            "2",
            "--out",
            str(out),
            "--time-limit",
            "5",
            "--plot",
            str(png),
        ],
    )
    assert res.exit_code == 0, res.output
    doc = json.loads(out.read_text())
    assert set(doc["schedule"]) == {"Arm_1", "Arm_2"}
    assert doc["solver"]["status"] in ("optimal", "feasible")
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    # the written plan scores through the same path as a model reply
    scored = runner.invoke(app, ["score", str(synth_dir / "citrus-1"), str(out), "--arms", "2", "--json"])
    metrics = json.loads(scored.stdout)
    assert metrics["harvested_ratio"]["0.25"] == 1.0 and metrics["kinematic_collision"] is False
    assert metrics["makespan_s"] <= doc["solver"]["makespan_s"] + 1e-9


def test_plan_rejects_unknown_planner(synth_dir: Path, tmp_path: Path) -> None:
    res = runner.invoke(app, ["plan", str(synth_dir / "apple-0"), "--planner", "magic", "--out", str(tmp_path / "p")])
    assert res.exit_code == 2
