"""A provider fault is never a model result: `run` and `ask` against a misbehaving server in its
own process, keys and base URLs, repeats as real samples, and the wall-clock deadline."""

from __future__ import annotations

import csv
import json
import os
import subprocess
import sys
import time
from pathlib import Path

import pytest
import yaml

from fault_client import FaultServer, fault_config, one_scene
from fault_server import FAULTS
from harvestbench.experiments.config import EXIT_ERRORS
from harvestbench.records import RECORDS
from recs import read_records

CANARY = "sk-canary-0123456789abcdefghij"


def _cli(*args: str, env: dict[str, str] | None = None, timeout: float = 180) -> subprocess.CompletedProcess[str]:
    return subprocess.run(
        [sys.executable, "-m", "harvestbench.cli", *args],
        capture_output=True,
        text=True,
        timeout=timeout,
        env={**os.environ, **(env or {})},
    )


def _registry(tmp: Path, url: str, names: list[str]) -> Path:
    models = {
        n: {
            "provider": "openai-compatible",
            "model_id": n,
            "base_url": url + "/v1",
            "params": {"temperature": 0.0, "max_output_tokens": 512},
            "price_per_mtok": {"input": 1.0, "output": 2.0, "source": "test", "date": "2026-12-12"},
            "concurrency": 4,
        }
        for n in names
    }
    path = tmp / "models.yaml"
    path.write_text(yaml.safe_dump({"models": models}))
    return path


def test_every_fault_is_an_error_or_a_model_result_and_a_rerun_retries_only_errors(
    tmp_path: Path, synth_dir: Path, fault_server: FaultServer
) -> None:
    names = sorted(FAULTS)
    reg = _registry(tmp_path, fault_server.url, names)
    cfg = fault_config(tmp_path, one_scene(tmp_path, synth_dir), names)
    run_dir = tmp_path / "run"
    args = ("run", str(cfg), "--out", str(run_dir), "--registry", str(reg), "--no-cache")
    res = _cli(*args)
    assert res.returncode == EXIT_ERRORS, res.stdout + res.stderr
    assert "Traceback" not in res.stderr
    recs = read_records(run_dir)
    assert sorted(r["sample"]["method"] for r in recs) == names  # one record per sample
    by = {r["sample"]["method"]: r for r in recs}
    why = {n: (by[n]["status"], by[n]["attempts"], by[n]["error"]) for n in names}
    assert {n: by[n]["status"] for n in names} == FAULTS, why

    for n, r in by.items():
        if r["status"] == "error":  # no output: no metrics, a kind and a one-line reason
            assert r["metrics"] is None and r["reply"] is None and r["error_kind"] and "\n" not in r["error"]
        else:
            assert r["metrics"] is not None and r["error"] is None, n
    kinds = {n: by[n]["error_kind"] for n in names if FAULTS[n] == "error"}
    assert kinds["f-500"] == kinds["f-502"] == kinds["f-503"] == "server"
    assert (kinds["f-400"], kinds["f-401"], kinds["f-reset"]) == ("client", "auth", "connection")
    assert kinds["f-hang"] == kinds["f-trickle"] == kinds["f-408"] == "timeout" and by["f-408"]["attempts"] == 2
    details = by["f-details-string"]["usage"]
    assert (details["reasoning_tokens"], details["cached_tokens"], details["output_tokens"]) == (None, None, 100)
    assert {
        kinds[k] for k in ("f-invalid-json", "f-choices-string", "f-content-dict", "f-empty-choices", "f-html")
    } == {"malformed"}
    assert by["f-400"]["attempts"] == 1 and by["f-401"]["attempts"] == 1  # client errors are not retried
    assert by["f-500"]["attempts"] == 2
    # replies that were readable are model results, scored; unknown usage stays unknown
    assert by["f-content-parts"]["parse_status"] == "ok" and by["f-content-parts"]["metrics"]["n_pred"] == 1
    assert by["f-null-content"]["parse_status"] == "failed"  # the model said nothing: its failure
    for n in ("f-missing-usage", "f-usage-string"):
        assert by[n]["usage"]["total_tokens"] is None and by[n]["cost_usd"] is None
    assert by["f-prompt-tokens-string"]["usage"]["input_tokens"] is None
    assert by["f-prompt-tokens-string"]["usage"]["output_tokens"] == 100
    assert by["f-prompt-tokens-string"]["cost_usd"] is None
    assert by["f-429-seconds"]["attempts"] == 2 and by["f-429-date"]["attempts"] == 2
    assert by["f-429-seconds"]["usage"]["total_tokens"] == 1100 and by["f-429-seconds"]["cost_usd"] > 0
    # the error summary, and the tables: errored rows show no values, never zeros
    assert "samples got no usable reply" in res.stderr and "f-hang: 1 x timeout" in res.stderr
    rows = {r["method"]: r for r in csv.DictReader((run_dir / "tables" / "main.csv").open())}
    for n in names:
        if FAULTS[n] == "error":
            assert rows[n]["n_errors"] == "1" and rows[n]["n_scenes"] == "0"
            assert rows[n]["Detection % value"] == "" and rows[n]["Collision % (order) value"] == ""
        else:
            assert rows[n]["n_errors"] == "0" and rows[n]["n_scenes"] == "1"
    md = (run_dir / "tables" / "main.md").read_text()
    assert "f-500, " in md and "1 samples errored (1 server)" in md
    assert rows["f-missing-usage"]["avg_tokens"] == "" and rows["f-missing-usage"]["tokens_unknown"] == "1"

    calls = fault_server.calls()
    for n, least in (("f-429-seconds", 0.9), ("f-429-date", 0.4)):  # Retry-After honoured, both forms
        t = [c["t"] for c in calls if c["model"] == n]
        assert len(t) == 2 and t[1] - t[0] >= least, (n, t)
    first = len(calls)
    fault_server.set_mode("healthy")
    res = _cli(*args)
    assert res.returncode == 0, res.stdout + res.stderr
    again = fault_server.calls()[first:]
    errored = sorted(n for n in names if FAULTS[n] == "error")
    assert sorted(c["model"] for c in again) == errored  # one call each; none for a done sample
    latest = {r["key"]: r for r in read_records(run_dir)}
    assert len(latest) == len(names) and all(r["status"] == "done" for r in latest.values())
    assert len((run_dir / RECORDS).read_text().splitlines()) == len(names) + len(errored)


def test_no_openai_key_reaches_an_openai_compatible_server(
    tmp_path: Path, synth_dir: Path, fault_server: FaultServer, monkeypatch: pytest.MonkeyPatch
) -> None:
    env = {"OPENAI_API_KEY": CANARY}
    monkeypatch.delenv("HARVESTBENCH_OPENAI_COMPATIBLE_KEY", raising=False)
    reg = _registry(tmp_path, fault_server.url, ["local"])
    cfg = fault_config(tmp_path, one_scene(tmp_path, synth_dir), ["local", "openai-compatible:other"])
    out = tmp_path / "run"
    res = _cli("run", str(cfg), "--out", str(out), "--registry", str(reg), "--base-url", fault_server.url + "/v1",
               env=env)  # fmt: skip
    assert res.returncode == 0, res.stdout + res.stderr
    res = _cli("ask", str(synth_dir / "apple-1"), "--model", "openai-compatible:x", "--arms", "2", "--base-url",
               fault_server.url + "/v1", "--no-cache", env=env)  # fmt: skip
    assert res.returncode == 0, res.stdout + res.stderr
    calls = fault_server.calls()
    assert {c["model"] for c in calls} == {"local", "other", "x"}
    assert all(CANARY not in json.dumps(c["headers"]) for c in calls)
    assert CANARY not in (out / RECORDS).read_text() and CANARY not in res.stdout + res.stderr


def test_openai_compatible_without_a_base_url_is_a_clear_error(tmp_path: Path, synth_dir: Path) -> None:
    res = _cli("ask", str(synth_dir / "apple-1"), "--model", "openai-compatible:llava", "--arms", "2")
    assert res.returncode == 2 and "Traceback" not in res.stderr
    assert "openai-compatible:llava" in res.stderr and "base URL" in res.stderr
    cfg = fault_config(tmp_path, one_scene(tmp_path, synth_dir), ["openai-compatible:llava"])
    res = _cli("run", str(cfg), "--out", str(tmp_path / "r"), "--dry-run")  # prices it, says a run refuses
    assert res.returncode == 0 and "base URL" in res.stdout and "a real run refuses it" in res.stdout, res.stdout
    res = _cli("run", str(cfg), "--out", str(tmp_path / "r"))
    assert res.returncode == 2 and "base URL" in res.stderr and "Traceback" not in res.stderr
    assert not (tmp_path / "r" / RECORDS).exists()


def test_keyed_skips_an_openai_compatible_model_without_a_base_url(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    from harvestbench.experiments.config import RunConfig
    from harvestbench.experiments.models import select_models

    for var in ("OPENAI_API_KEY", "ANTHROPIC_API_KEY", "GEMINI_API_KEY", "GOOGLE_API_KEY", "ZHIPUAI_API_KEY",
                "HARVESTBENCH_QWEN_BASE_URL"):  # fmt: skip
        monkeypatch.delenv(var, raising=False)
    cfg = RunConfig(name="k", datasets=["synthetic-apple"])
    choice = select_models(cfg, None, None)
    assert choice.names == []  # a fresh machine calls no server that is not there
    assert dict(choice.skipped)["qwen2.5-vl-7b"].startswith("no base URL")
    monkeypatch.setenv("HARVESTBENCH_QWEN_BASE_URL", "http://127.0.0.1:9/v1")
    assert select_models(cfg, None, None).names == ["qwen2.5-vl-7b"]
    monkeypatch.delenv("HARVESTBENCH_QWEN_BASE_URL")
    assert select_models(cfg, None, None, base_url="http://127.0.0.1:9/v1").names == ["qwen2.5-vl-7b"]
    assert "glm-4.5v" in dict(select_models(cfg, None, None, base_url="http://127.0.0.1:9/v1").skipped)


def test_repeats_are_real_calls(tmp_path: Path, synth_dir: Path, fault_server: FaultServer) -> None:
    reg = _registry(tmp_path, fault_server.url, ["local"])
    cfg = fault_config(tmp_path, one_scene(tmp_path, synth_dir), ["local"], repeats=3)
    res = _cli("run", str(cfg), "--out", str(tmp_path / "run"), "--registry", str(reg))  # the cache is on
    assert res.returncode == 0, res.stdout + res.stderr
    assert len(fault_server.calls()) == 3
    recs = read_records(tmp_path / "run")
    assert sorted(r["sample"]["repeat"] for r in recs) == [0, 1, 2] and not any(r["cached"] for r in recs)
    res = _cli("run", str(cfg), "--out", str(tmp_path / "run2"), "--registry", str(reg))  # a new folder
    assert res.returncode == 0 and len(fault_server.calls()) == 3  # now each repeat is its own cache hit


def test_a_trickled_body_ends_at_the_deadline(synth_dir: Path, fault_server: FaultServer) -> None:
    t0 = time.monotonic()
    res = _cli("ask", str(synth_dir / "apple-1"), "--model", "openai-compatible:f-trickle", "--arms", "2",
               "--base-url", fault_server.url + "/v1", "--timeout", "3", "--max-attempts", "1", "--no-cache",
               "--json")  # fmt: skip
    elapsed = time.monotonic() - t0
    assert res.returncode == EXIT_ERRORS, res.stdout + res.stderr
    rec = json.loads(res.stdout)
    assert rec["status"] == "error" and rec["error_kind"] == "timeout" and "3 s deadline" in rec["error"]
    assert 3.0 <= rec["latency_s"] < 6.0 and elapsed < 30  # the body would take 60 s


def test_dry_run_rejects_what_run_rejects_and_estimates_tokens_and_cost(
    tmp_path: Path, synth_dir: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    data = one_scene(tmp_path, synth_dir)
    reg = _registry(tmp_path, "http://127.0.0.1:9", ["priced"])
    monkeypatch.delenv("OPENAI_API_KEY", raising=False)
    bad = {
        "arms": fault_config(tmp_path, data, ["priced"], "a.yaml", arms=[0]),
        "unknown model 'gpt-9'": fault_config(tmp_path, data, ["gpt-9"], "b.yaml"),
    }
    for needle, cfg in bad.items():
        res = _cli("run", str(cfg), "--dry-run", "--registry", str(reg))
        assert res.returncode == 2 and needle in res.stderr and "Traceback" not in res.stderr, res.stderr
    res = _cli("run", str(fault_config(tmp_path, data, ["gpt-4o"])), "--dry-run")  # priced before the key exists
    assert res.returncode == 0 and "OPENAI_API_KEY unset): priced above" in res.stdout, res.stdout + res.stderr
    cfg = fault_config(tmp_path, data, ["priced", "openai-compatible:free"], planners=["zone"], repeats=2)
    res = _cli("run", str(cfg), "--dry-run", "--registry", str(reg), "--base-url", "http://127.0.0.1:9/v1")
    assert res.returncode == 0, res.stderr
    lines = {ln.split()[1]: ln.split() for ln in res.stdout.splitlines() if ln.startswith(("model", "planner"))}
    assert lines["priced"][3:5] == ["2", "2"] and lines["priced"][5].startswith("~")
    est = int(lines["priced"][5][1:])
    assert est > 1000  # the prompt text and a 640x480 image
    assert float(lines["priced"][7]) == pytest.approx((est * 1.0 + 2 * 512 * 2.0) / 1e6, abs=0.01)
    assert lines["openai-compatible:free"][7] == "unknown"  # no price: unknown, never 0
    assert lines["zone"][3] == "1" and "5 samples, 5 to run" in res.stdout


@pytest.mark.real_data  # counts or reads the packaged ak-fuji scenes
def test_demo_dry_run_counts_every_scene_it_runs(tmp_path: Path) -> None:
    # a folder of its own: a `make demo` run in the checkout (runs/demo) would leave nothing to run
    res = _cli("demo", "--dry-run", "--scenes", "2", "--out", str(tmp_path / "demo"))
    assert res.returncode == 0, res.stderr
    # 2 scenes of each synthetic suite and 2 of the real ak-fuji scenes (the limit is per dataset), 4 planners
    assert "24 samples, 24 to run" in res.stdout.replace("\n", " ")
    assert "planner  traditional" in res.stdout
