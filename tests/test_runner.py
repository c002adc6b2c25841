"""Experiments: config expansion, records, resume after SIGKILL, report, rescore, HTML in Chromium."""

from __future__ import annotations

import base64
import hashlib
import json
import os
import shutil
import signal
import subprocess
import sys
import time
from collections import Counter
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import pytest
from typer.testing import CliRunner

from fake_providers import FakeProviderServer
from harvestbench.cli import app
from harvestbench.data.samples import expand
from harvestbench.experiments.config import load_config
from harvestbench.records import RECORDS
from harvestbench.report.build import build_report
from harvestbench.scene import load_scene
from loopback import loopback_registry, plan_reply
from recs import read_records

FAKE_KEY = "sk-test-HBSECRET0123456789"
runner = CliRunner()
ROOT = Path(__file__).resolve().parents[1]


@pytest.fixture()
def server() -> Iterator[FakeProviderServer]:
    with FakeProviderServer() as srv:
        yield srv


_reply, _registry = plan_reply, loopback_registry


def _config(tmp_path: Path, synth_dir: Path, **extra: object) -> Path:
    cfg = {
        "name": "t",
        "datasets": [str(synth_dir)],
        "planners": ["zone"],
        "models": ["local-fake"],
        "variants": ["V1", "V3"],
        "arms": [2],
        "figures": ["harvested_vs_delta", "errors", "qualitative"],
        **extra,
    }
    path = tmp_path / "cfg.yaml"
    path.write_text(json.dumps(cfg))  # JSON is YAML
    return path


def test_config_errors_name_the_file_and_field(tmp_path: Path) -> None:
    bad = tmp_path / "bad.yaml"
    bad.write_text("name: x\ndatasets: [synthetic-apple]\nplanerz: [optimal]\n")
    res = runner.invoke(app, ["run", str(bad)])
    assert res.exit_code == 2 and "bad.yaml: planerz" in res.output
    bad.write_text("name: x\ndatasets: [synthetic-apple]\nplanners: [oracle]\n")
    res = runner.invoke(app, ["run", str(bad)])
    assert res.exit_code == 2 and "planners: unknown ['oracle']" in res.output
    res = runner.invoke(app, ["run", str(tmp_path / "missing.yaml")])
    assert res.exit_code == 2 and "file not found" in res.output
    bad.write_text("name: x\ndatasets: [synthetic-apple]\nvariants: [V7]\n")
    res = runner.invoke(app, ["run", str(bad)])
    assert res.exit_code == 2 and "bad.yaml: variants.0" in res.output
    bad.write_text("name: x\ndatasets: [synthetic-apple]\ngroup_by: [colour]\n")
    res = runner.invoke(app, ["run", str(bad)])
    assert res.exit_code == 2 and "group_by: unknown ['colour']" in res.output


def test_resuming_under_a_changed_config_is_refused(tmp_path: Path, synth_dir: Path) -> None:
    run_dir = tmp_path / "run"
    cfg = _config(tmp_path, synth_dir, models=[], limit=1)
    assert runner.invoke(app, ["run", str(cfg), "--out", str(run_dir), "--no-report"]).exit_code == 0
    changed = _config(tmp_path, synth_dir, models=[], limit=1, time_limit_s=9.0)
    res = runner.invoke(app, ["run", str(changed), "--out", str(run_dir)])
    assert res.exit_code == 2 and "time_limit_s" in res.output
    assert len(read_records(run_dir)) == 1  # nothing lost


def test_every_shipped_config_loads_and_expands(monkeypatch: pytest.MonkeyPatch) -> None:
    names = sorted(p.stem for p in (ROOT / "configs").glob("*.yaml") if p.stem != "models")
    assert names == ["ablation", "arm_count", "arm_layout", "demo", "fruit_count", "master", "paper", "qualitative",
                     "zones_depth"]  # fmt: skip
    for name in names:
        cfg = load_config(ROOT / "configs" / f"{name}.yaml")
        builtin = [d for d in cfg.datasets if d.startswith("synthetic-")] or ["synthetic-apple"]  # paper: user folders
        cfg = cfg.model_copy(update={"limit": 3, "datasets": builtin})
        samples = list(expand(cfg, ["gpt-4o"]))
        n_model = sum(s.kind == "model" for s in samples)
        robots = sum(1 if rows == 1 else len(cfg.partition) for rows, _ in cfg.layout_list())  # arrays: per partition
        per_scene = len(cfg.variants) * len(cfg.zones) * len(cfg.depth) * cfg.repeats * robots
        assert n_model == per_scene * len({(s.dataset, s.scene) for s in samples}), name
        assert len({s.key for s in samples}) == len(samples), name
        if len(cfg.perception) > 1:  # one Traditional row per pipeline
            methods = {s.method for s in samples if s.method.startswith("traditional")}
            assert methods == {f"traditional:{p.key}" for p in cfg.perception}, name


def test_dry_run_counts_samples_and_calls_nothing(tmp_path: Path, synth_dir: Path, server: FakeProviderServer,
                                                  monkeypatch: pytest.MonkeyPatch) -> None:  # fmt: skip
    cfg = _config(tmp_path, synth_dir)
    res = runner.invoke(app, ["run", str(cfg), "--dry-run", "--registry", str(_registry(tmp_path, server.url))])
    assert res.exit_code == 0, res.output
    assert "18 samples, 18 to run" in res.output  # 6 scenes x (1 planner + 1 model x 2 variants)
    assert "model    local-fake" in res.output and server.state.calls == 0


def test_missing_key_is_a_one_line_error(tmp_path: Path, synth_dir: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.delenv("OPENAI_API_KEY", raising=False)
    res = runner.invoke(
        app, ["run", str(_config(tmp_path, synth_dir, models=["gpt-4o"])), "--out", str(tmp_path / "r")]
    )
    assert res.exit_code == 2 and "OPENAI_API_KEY" in res.output
    assert not (tmp_path / "r" / RECORDS).exists()


def _run(cfg: Path, out: Path, reg: Path, *extra: str) -> subprocess.Popen[bytes]:
    env = {**os.environ, "HB_TEST_FAKE_KEY": FAKE_KEY}
    cmd = [sys.executable, "-m", "harvestbench.cli", "run", str(cfg), "--out", str(out), "--registry", str(reg)]
    return subprocess.Popen([*cmd, "--no-cache", *extra], env=env, stdout=subprocess.PIPE, stderr=subprocess.STDOUT,
                            start_new_session=True)  # fmt: skip


def _identity(body: dict[str, Any]) -> tuple[str, tuple[str, ...]]:
    """(sha256 of the prompt text, sha256 of each image's bytes) of an OpenAI chat request body."""
    text, images = "", []
    for msg in body.get("messages", []):
        content = msg.get("content")
        for part in content if isinstance(content, list) else [{"type": "text", "text": content}]:
            if part.get("type") == "text":
                text += part["text"]
            elif part.get("type") == "image_url":
                data = part["image_url"]["url"].split(",", 1)[1]
                images.append(hashlib.sha256(base64.b64decode(data)).hexdigest())
    return hashlib.sha256(text.encode()).hexdigest(), tuple(images)


def _record_identity(rec: dict[str, Any]) -> tuple[str, tuple[str, ...]]:
    return rec["prompt_sha256"], tuple(rec["image_sha256"])


def _tables(run_dir: Path) -> dict[str, bytes]:
    return {p.name: p.read_bytes() for p in sorted((run_dir / "tables").iterdir())}


def test_sigkill_then_resume_loses_nothing_and_repeats_no_call(
    tmp_path: Path, synth_dir: Path, server: FakeProviderServer
) -> None:
    server.state.reply = _reply(2)
    server.state.delay_s = 0.25
    reg = _registry(tmp_path, server.url)
    cfg = _config(tmp_path, synth_dir)
    run_dir = tmp_path / "killed"
    proc = _run(cfg, run_dir, reg, "--no-report")
    deadline = time.time() + 120
    while time.time() < deadline:
        recs = read_records(run_dir)
        if sum(r["sample"]["kind"] == "model" for r in recs) >= 4:
            break
        time.sleep(0.05)
    os.killpg(proc.pid, signal.SIGKILL)
    proc.wait()
    before = read_records(run_dir)
    n_models_before = sum(r["sample"]["kind"] == "model" for r in before)
    assert 4 <= n_models_before < 12, "the kill must land in the middle of the model samples"
    seen_before = {_identity(s.body) for s in server.state.seen}
    # a torn last line, as a kill in the middle of a write leaves it
    with (run_dir / RECORDS).open("a") as fh:
        fh.write('{"key": "torn')
    resumed = _run(cfg, run_dir, reg)
    out, _ = resumed.communicate(timeout=300)
    assert resumed.returncode == 0, out.decode()
    records = read_records(run_dir)
    keys = [r["key"] for r in records]
    assert len(keys) == len(set(keys)) == 6 + 12, "no sample lost, none duplicated"
    assert all(r["status"] == "done" for r in records)
    calls = Counter(_identity(s.body) for s in server.state.seen)
    assert len(calls) == 12 and len(server.state.seen) <= 12 + 1  # at most the one call in flight at the kill
    finished = [_record_identity(r) for r in before if r["sample"]["kind"] == "model"]
    assert len(set(finished)) == n_models_before
    assert all(calls[i] == 1 for i in finished), "a sample finished before the kill was called again"
    assert all(i in seen_before for i in finished)
    # the same tables as an uninterrupted run (another server, another directory)
    (tmp_path / "whole-reg").mkdir()
    with FakeProviderServer() as other:
        other.state.reply = _reply(2)
        whole = _run(cfg, tmp_path / "whole", _registry(tmp_path / "whole-reg", other.url))
        out2, _ = whole.communicate(timeout=300)
        assert whole.returncode == 0, out2.decode()
        assert other.state.calls == 12
    assert _tables(run_dir) == _tables(tmp_path / "whole")
    assert "HBSECRET" not in (run_dir / RECORDS).read_text() + (run_dir / "provenance.json").read_text()


def test_report_from_records_alone_and_rescore_changes_nothing(
    tmp_path: Path, synth_dir: Path, server: FakeProviderServer, monkeypatch: pytest.MonkeyPatch
) -> None:
    server.state.reply = _reply(2)
    monkeypatch.setenv("HB_TEST_FAKE_KEY", FAKE_KEY)
    run_dir = tmp_path / "run"
    cfg = _config(tmp_path, synth_dir)
    res = runner.invoke(
        app, ["run", str(cfg), "--out", str(run_dir), "--registry", str(_registry(tmp_path, server.url))]
    )
    assert res.exit_code == 0, res.output
    first = _tables(run_dir)
    assert set(first) == {"main.md", "main.tex", "main.csv", "variants.md", "paired.md", "failures.md"}
    md = first["main.md"].decode()
    columns = ["Harvested % δ=1.0", "Harvested % δ=0.25", "Detection %", "Collision % (order)", "Scenes"]
    columns += ["Kinematic collision %", "Distance m", "Makespan s", "Parse fail %", "Avg tokens", "Cost USD"]
    for col in columns:
        assert col in md
    assert "| local-fake |" in md and "**" in md and "1350" in md  # fake usage: 1350 tokens per call
    assert first["main.tex"].startswith(b"\\begin{tabular}") and b"\\toprule" in first["main.tex"]
    prov = json.loads((run_dir / "provenance.json").read_text())
    assert prov["template_version"] and prov["config"]["name"] == "t" and prov["dependencies"]["ortools"]
    assert prov["git_revision"] is None or len(prov["git_revision"]) == 40
    # report from the records alone: a copy of the run with only records + config rebuilds the same tables
    bare = tmp_path / "bare"
    bare.mkdir()
    shutil.copy(run_dir / RECORDS, bare / RECORDS)
    shutil.copy(run_dir / "config.yaml", bare / "config.yaml")
    assert runner.invoke(app, ["report", str(bare)]).exit_code == 0
    assert _tables(bare) == first
    calls = server.state.calls
    res = runner.invoke(app, ["rescore", str(run_dir)])
    assert res.exit_code == 0 and "0 changed" in res.output
    build_report(run_dir)
    assert _tables(run_dir) == first and server.state.calls == calls
    # figures in both formats
    figs = {p.name for p in (run_dir / "figures").iterdir()}
    assert {"harvested_vs_delta.png", "harvested_vs_delta.pdf", "errors.png"} <= figs
    assert any(n.startswith("qualitative_") and n.endswith(".pdf") for n in figs)


def test_depth_lifting_adds_its_own_rows(
    tmp_path: Path, synth_dir: Path, server: FakeProviderServer, monkeypatch: pytest.MonkeyPatch
) -> None:
    # the reply puts every waypoint at the right pixel but at 1 m depth: lifting fixes the depth
    scene = load_scene(sorted(synth_dir.iterdir())[1])
    wrong = [[f.center[0] / f.center[1], 1.0, f.center[2] / f.center[1]] for f in scene.fruits]
    server.state.reply = json.dumps({"trajectory_steps_meters": {"Arm_1": wrong, "Arm_2": []}})
    monkeypatch.setenv("HB_TEST_FAKE_KEY", FAKE_KEY)
    cfg = _config(tmp_path, synth_dir, planners=[], variants=["V1"], lift_depth=True, scenes=[scene.id])
    run_dir = tmp_path / "run"
    res = runner.invoke(
        app, ["run", str(cfg), "--out", str(run_dir), "--registry", str(_registry(tmp_path, server.url))]
    )
    assert res.exit_code == 0, res.output
    (rec,) = read_records(run_dir)
    assert rec["metrics"]["n_harvested"]["0.25"] == 0
    assert rec["metrics_depth_lifted"]["n_harvested"]["0.25"] >= len(scene.fruits) - 1
    md = (run_dir / "tables" / "main.md").read_text()
    assert "| local-fake |" in md and "| local-fake + depth lifting |" in md
    res = runner.invoke(app, ["rescore", str(run_dir)])
    assert res.exit_code == 0 and "0 changed" in res.output


def test_a_corrupt_image_is_an_error_record_and_the_run_goes_on(
    tmp_path: Path, synth_dir: Path, server: FakeProviderServer, monkeypatch: pytest.MonkeyPatch
) -> None:
    data = tmp_path / "data"
    for name in ("apple-0", "apple-1"):
        shutil.copytree(synth_dir / name, data / name)
    png = data / "apple-1" / "rgb.png"
    png.write_bytes(png.read_bytes()[:300])  # header intact (the size still validates), pixels gone
    server.state.reply = _reply(2)
    monkeypatch.setenv("HB_TEST_FAKE_KEY", FAKE_KEY)
    cfg = _config(tmp_path, data, planners=["zone", "traditional"], variants=["V1"])
    run_dir = tmp_path / "run"
    res = runner.invoke(
        app, ["run", str(cfg), "--out", str(run_dir), "--registry", str(_registry(tmp_path, server.url))]
    )
    assert res.exit_code == 3, res.output  # some samples errored: a distinct exit status
    recs = {(r["sample"]["scene"], r["sample"]["method"]): r for r in read_records(run_dir)}
    assert len(recs) == 6
    failed = {k for k, r in recs.items() if r["status"] == "error"}
    assert failed == {("apple-1", "traditional"), ("apple-1", "local-fake")}
    for k in failed:  # no output: no metrics at all, the input named
        assert "rgb.png" in recs[k]["error"] and recs[k]["error_kind"] == "input" and recs[k]["metrics"] is None
    assert recs[("apple-1", "zone")]["status"] == "done"  # the zone planner never reads the image
    assert server.state.calls == 1
    assert "| Traditional (shape + depth + colour + box) |" in (run_dir / "tables" / "main.md").read_text()


def test_rescore_detects_a_changed_record(tmp_path: Path, synth_dir: Path) -> None:
    run_dir = tmp_path / "run"
    cfg = _config(tmp_path, synth_dir, models=[])
    assert runner.invoke(app, ["run", str(cfg), "--out", str(run_dir), "--no-report"]).exit_code == 0
    lines = (run_dir / RECORDS).read_text().splitlines()
    rec = json.loads(lines[0])
    rec["metrics"]["makespan_s"] = -1.0  # a record scored by some other scorer
    (run_dir / RECORDS).write_text("\n".join([json.dumps(rec), *lines[1:]]) + "\n")
    res = runner.invoke(app, ["rescore", str(run_dir)])
    assert res.exit_code == 0 and "1 changed" in res.output
    assert json.loads((run_dir / RECORDS).read_text().splitlines()[0])["metrics"]["makespan_s"] > 0


def test_failed_samples_are_recorded_and_retried_on_resume(
    tmp_path: Path, synth_dir: Path, server: FakeProviderServer, monkeypatch: pytest.MonkeyPatch
) -> None:
    server.state.reply = _reply(2)
    server.state.script.extend(["500", "500", "500"])  # one of the two samples exhausts its two attempts
    monkeypatch.setenv("HB_TEST_FAKE_KEY", FAKE_KEY)
    reg = _registry(tmp_path, server.url)
    cfg = _config(tmp_path, synth_dir, planners=[], variants=["V1"], limit=2, max_attempts=2, retry_base_s=0.01)
    run_dir = tmp_path / "run"
    res = runner.invoke(app, ["run", str(cfg), "--out", str(run_dir), "--registry", str(reg), "--no-cache"])
    assert res.exit_code == 3, res.output
    recs = read_records(run_dir)
    assert [r["status"] for r in recs].count("error") == 1 and len(recs) == 2
    failed = next(r for r in recs if r["status"] == "error")
    assert failed["error_kind"] == "server" and failed["metrics"] is None and failed["attempts"] == 2
    assert failed["usage"] is not None  # usage of failed attempts is kept (zero here: 500s carry none)
    assert "local-fake: 1 x server" in res.output  # the error summary
    res = runner.invoke(app, ["run", str(cfg), "--out", str(run_dir), "--registry", str(reg), "--no-cache"])
    assert res.exit_code == 0 and "1 already done, 1 done now, 0 errors" in res.output


def test_html_report_renders_in_headless_chromium(
    tmp_path: Path, synth_dir: Path, server: FakeProviderServer, monkeypatch: pytest.MonkeyPatch
) -> None:
    chromium = shutil.which("chromium") or shutil.which("chromium-browser")
    assert chromium, "Chromium is installed by `make test` (Debian package chromium)"
    server.state.reply = "Plan follows </script><b>not markup</b> " + _reply(2)  # must stay text in the page
    monkeypatch.setenv("HB_TEST_FAKE_KEY", FAKE_KEY)
    run_dir = tmp_path / "run"
    cfg = _config(tmp_path, synth_dir, planners=["optimal", "zone"], variants=["V1"])
    reg = _registry(tmp_path, server.url)
    assert runner.invoke(app, ["run", str(cfg), "--out", str(run_dir), "--registry", str(reg)]).exit_code == 0
    html = run_dir / "report.html"
    assert "http://" not in html.read_text().replace("http://www.w3.org/2000/svg", "")  # nothing fetched
    flags = ["--headless", "--no-sandbox", "--disable-gpu", "--disable-quic", "--no-first-run",
             "--disable-background-networking", "--disable-component-update", "--disable-sync",
             f"--user-data-dir={tmp_path / 'profile'}", "--enable-logging=stderr", "--v=0",
             "--virtual-time-budget=5000", "--dump-dom", html.as_uri()]  # fmt: skip
    proc = subprocess.run([chromium, *flags], capture_output=True, text=True, timeout=120)
    dom, log = proc.stdout, proc.stderr
    assert proc.returncode == 0, log[-2000:]
    assert 'data-rendered="yes"' in dom, "the page's script ran to its end"
    assert "Optimal planner" in dom and "<table" in dom
    assert dom.count("<li><button") == 6 and "<polyline" in dom and dom.count('class="sample"') == 3  # first scene
    assert 'class="reply"' in dom and "Plan follows &lt;/script&gt;&lt;b&gt;not markup" in dom  # text, not markup
    console = [ln for ln in log.splitlines() if "CONSOLE" in ln or "Uncaught" in ln]
    assert not console, console


def test_best_distance_is_marked_only_among_complete_rows(tmp_path: Path, synth_dir: Path) -> None:
    from harvestbench.records import Record
    from harvestbench.report.build import markdown
    from harvestbench.report.compact import rows_of
    from harvestbench.report.rows import group_records

    run_dir = tmp_path / "run"
    cfg = _config(tmp_path, synth_dir, models=[], planners=["optimal"], limit=2)
    assert runner.invoke(app, ["run", str(cfg), "--out", str(run_dir), "--no-report"]).exit_code == 0
    recs = read_records(run_dir)
    lazy = []
    for r in recs:  # a planner that picks nothing: zero distance, zero harvest
        m = {**r["metrics"], "trajectory_distance_m": 0.0, "makespan_s": 0.0}
        m["n_harvested"] = dict.fromkeys(m["n_harvested"], 0)
        lazy.append({**r, "key": r["key"] + "x", "sample": {**r["sample"], "method": "idle"}, "metrics": m})
    typed = [Record.from_json(r) for r in recs + lazy]
    md = markdown(group_records(rows_of(typed), ["method", "dataset"]), ["method", "dataset"])
    idle = next(line for line in md.splitlines() if line.startswith("| idle |"))
    optimal = next(line for line in md.splitlines() if line.startswith("| Optimal planner |"))
    assert "**0.00 [0.00, 0.00]**" not in idle  # shortest, but it harvests nothing
    cells = optimal.split(" | ")  # [0] "| Optimal planner", [3] errors, [10] distance, [11] makespan
    assert cells[3] == "0" and cells[10].startswith("**") and cells[11].startswith("**"), optimal


def test_records_of_the_previous_schema_are_read_and_rescore_upgrades_them(tmp_path: Path, synth_dir: Path) -> None:
    run_dir = tmp_path / "run"
    run_dir.mkdir()
    reply = _reply(2)
    sample = {"dataset": str(synth_dir), "scene": "apple-0", "fruit_group": "<5", "method": "old-model",
              "kind": "model", "variant": "V1", "zone": "none", "depth": "none", "arms": 2, "repeat": 0}  # fmt: skip
    v1 = [  # as runs wrote them before records had a schema: status failed, no parsed plan, no robot
        {"key": "k-done", "sample": sample, "scene_dir": str(synth_dir / "apple-0"), "status": "done",
         "reply": reply, "model": "old-model", "scene": "apple-0", "parse_status": "ok", "error": None,
         "metrics": {"parse_status": "ok"}, "usage": {"input_tokens": 10, "output_tokens": 5, "total_tokens": 15},
         "latency_s": 0.1, "cost_usd": None},
        {"key": "k-failed", "sample": {**sample, "scene": "apple-1"}, "scene_dir": str(synth_dir / "apple-1"),
         "status": "failed", "reply": None, "parse_status": "failed", "metrics": {"parse_status": "failed"},
         "error": "APIConnectionError: boom", "latency_s": 0.0, "cost_usd": 0.0},
    ]  # fmt: skip
    (run_dir / RECORDS).write_text("".join(json.dumps(r) + "\n" for r in v1))
    recs = {r["key"]: r for r in read_records(run_dir)}
    assert recs["k-done"]["schema"] == "harvestbench.record/3"
    assert recs["k-done"]["plan"] is None and recs["k-done"]["metrics"] is None  # reading never parses or scores
    assert recs["k-failed"]["status"] == "error" and recs["k-failed"]["metrics"] is None
    res = runner.invoke(app, ["rescore", str(run_dir)])
    assert res.exit_code == 0, res.output
    lines = [json.loads(x) for x in (run_dir / RECORDS).read_text().splitlines()]
    assert all(x["schema"] == "harvestbench.record/3" for x in lines)
    done = next(x for x in lines if x["key"] == "k-done")
    assert done["plan"] is not None and done["breakdown"] is not None  # rescore parses and scores
    assert done["metrics"]["n_gt"] > 0 and done["robot"]["speed"] == 1.0  # scored again, with the default robot
    assert runner.invoke(app, ["report", str(run_dir)]).exit_code == 0


def test_the_progress_bar_shows_the_executors_status(
    tmp_path: Path, synth_dir: Path, monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]
) -> None:
    from harvestbench.experiments.executors.local import LocalExecutor
    from harvestbench.experiments.run import run_experiment

    class Counting(LocalExecutor):
        seen = 0

        def run(self, samples: Any, ctx: Any, emit: Any) -> None:
            def counted(rec: Any) -> None:
                self.seen += 1
                emit(rec)

            super().run(samples, ctx, counted)

        def status(self) -> str:
            return f"| status-{self.seen}-of-2"

    monkeypatch.setenv("COLUMNS", "400")  # a wide console, so the bar's last column is not cut
    data = tmp_path / "data"
    shutil.copytree(synth_dir / "apple-0", data / "apple-0")
    cfg = tmp_path / "c.yaml"
    cfg.write_text(json.dumps({"name": "bar", "datasets": [str(data)], "planners": ["zone", "greedy"],
                               "arms": [2], "figures": []}))  # fmt: skip
    run_experiment(load_config(cfg), tmp_path / "run", [], executor=Counting())
    assert "| status-2-of-2" in capsys.readouterr().err
