"""Provider batches (`run --batch`, OpenAI Files + Batches) through the real `openai` SDK against a
loopback server speaking that wire format: a batch that completes, partial failure, expiry, a
batch rejected at validation, SIGKILL after submission and rerun, and a kill after submission
but before the batch id was written (the rerun adopts the tagged batch). The server's own log
proves that no sample is submitted twice."""

from __future__ import annotations

import json
import os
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

from fake_batches import FakeBatchServer
from harvestbench.cli import app
from harvestbench.data.samples import samples_of
from harvestbench.experiments.config import load_config
from harvestbench.experiments.dryrun import dry_run
from harvestbench.vlm.batches.ledger import BATCHES
from harvestbench.vlm.plan_schema import plan_schema
from loopback import plan_reply
from recs import read_records

FAKE_KEY = "sk-test-HBSECRET0123456789"
runner = CliRunner()


@pytest.fixture()
def server(monkeypatch: pytest.MonkeyPatch) -> Iterator[FakeBatchServer]:
    monkeypatch.setenv("HB_TEST_FAKE_KEY", FAKE_KEY)
    with FakeBatchServer() as srv:
        srv.state.reply = plan_reply(2)
        yield srv


WIRES = ["openai", "anthropic", "gemini"]


def _setup(
    tmp_path: Path, synth_dir: Path, srv: FakeBatchServer, wire: str, limit: int = 3, **extra: Any
) -> tuple[Path, Path]:
    reg = tmp_path / "models.yaml"
    base = srv.url + "/v1" if wire == "openai" else srv.url  # as each SDK takes its base URL
    reg.write_text(
        f"models:\n  fake-gpt:\n    provider: {wire}\n    model_id: fake-model\n"
        f"    base_url: {base}\n    api_key_env: HB_TEST_FAKE_KEY\n"
        "    params: {temperature: 0.0, max_output_tokens: 256}\n"
        "    price_per_mtok: {input: 1.0, output: 2.0, source: test, date: '2026-12-12'}\n"
        "    batch_discount: {fraction: 0.5, source: test, date: '2026-12-12'}\n"
        "  local-vllm:\n    provider: openai-compatible\n    model_id: m\n    base_url: http://127.0.0.1:9/v1\n"
    )
    cfg = {"name": "b", "datasets": [str(synth_dir)], "limit": limit, "models": ["fake-gpt"], "arms": [2],
           "figures": [], "batch": {"size": 2, "poll_s": 0.05, "max_wait_h": 0.05}, **extra}  # fmt: skip
    path = tmp_path / "cfg.yaml"
    path.write_text(json.dumps(cfg))
    return path, reg


def _run(cfg: Path, reg: Path, run_dir: Path, *extra: str) -> Any:
    return runner.invoke(app, ["run", str(cfg), "--out", str(run_dir), "--registry", str(reg), "--no-cache",
                               "--no-report", *extra])  # fmt: skip


def _ledger(run_dir: Path) -> list[dict[str, Any]]:
    return [json.loads(x) for x in (run_dir / BATCHES).read_text().splitlines()]


def _uploads(srv: FakeBatchServer, wire: str) -> int:
    """OpenAI input-file uploads (Gemini's inline requests need none: as many as batches)."""
    return srv.state.count("POST", "/v1/files") if wire == "openai" else len(srv.state.batches)


def _submitted_keys(srv: FakeBatchServer) -> Counter[str]:
    """How often each sample key was sent to the provider, from the server's own inputs."""
    return Counter(line["custom_id"].rsplit("-", 1)[1] for line in srv.state.inputs())


@pytest.mark.parametrize("wire", WIRES)
def test_a_batch_run_completes_at_the_discount(
    tmp_path: Path, synth_dir: Path, server: FakeBatchServer, wire: str
) -> None:
    cfg, reg = _setup(tmp_path, synth_dir, server, wire)
    run_dir = tmp_path / "run"
    res = _run(cfg, reg, run_dir)
    assert res.exit_code == 0, res.output
    recs = read_records(run_dir)
    assert len(recs) == 3 and all(r["status"] == "done" and r["parse_status"] == "ok" for r in recs)
    assert all(r["cost_usd"] == pytest.approx((1000 * 1.0 + 100 * 2.0) / 1e6 * 0.5) for r in recs)
    assert len(server.state.batches) == 2 and _uploads(server, wire) == 2
    assert sorted(_submitted_keys(server).values()) == [1, 1, 1] and set(_submitted_keys(server)) == {
        r["key"] for r in recs
    }
    body = server.state.inputs()[0]["body"]
    if wire == "openai":  # the line's body is the per-call chat-completions body
        assert body["model"] == "fake-model" and body["messages"][0]["content"][0]["type"] == "image_url"
    elif wire == "anthropic":  # the request's params are the per-call Messages body
        assert body["model"] == "fake-model" and body["messages"][0]["content"][0]["type"] == "image"
        assert body["max_tokens"] == 256 and body["temperature"] == 0.0
    else:  # an inline GenerateContentRequest
        part = body["contents"][0]["parts"][0]
        image = part.get("inlineData") or part["inline_data"]  # proto3 JSON takes either spelling
        assert image.get("mimeType", image.get("mime_type")) == "image/png" and image["data"]
        assert body["generationConfig"]["maxOutputTokens"] == 256
    tags = {line["custom_id"].rsplit("-", 1)[0] for line in server.state.inputs()}  # the tag in every custom id
    if wire != "anthropic":  # and in the batch's own metadata (Message Batches have none)
        tag_field = "harvestbench_tag" if wire == "openai" else "displayName"
        assert {b["metadata"][tag_field] for b in server.state.batches.values()} == tags
    events = _ledger(run_dir)
    assert [e["event"] for e in events].count("intent") == 2 and {e["tag"] for e in events} == tags
    assert [e.get("phase") for e in events if e["event"] == "closed"] == ["ended", "ended"]
    assert "batches: 2 submitted, 0 in progress" in res.output  # the progress line, off a terminal
    again = _run(cfg, reg, run_dir)
    assert again.exit_code == 0 and len(server.state.batches) == 2  # nothing to do


@pytest.mark.parametrize("wire", WIRES)
def test_dry_run_counts_batches_and_names_per_call_models(
    tmp_path: Path, synth_dir: Path, server: FakeBatchServer, wire: str
) -> None:
    cfg, reg = _setup(tmp_path, synth_dir, server, wire, models=["fake-gpt", "local-vllm"], batch=False)
    res = runner.invoke(app, ["run", str(cfg), "--registry", str(reg), "--dry-run", "--batch",
                              "--out", str(tmp_path / "r")])  # fmt: skip
    assert res.exit_code == 0, res.output
    assert "fake-gpt: 1 provider batches" in res.output  # --batch: the default size, 1000 requests
    refused = "local-vllm: the server has no batch API here (GET http://127.0.0.1:9/v1/batches: APIConnectionError"
    assert refused in res.output and "per-call requests (probed now" in res.output  # nothing listens on port 9
    plain = runner.invoke(app, ["run", str(cfg), "--registry", str(reg), "--dry-run", "--out", str(tmp_path / "r")])
    assert plain.exit_code == 0 and "provider batches" not in plain.output and "per-call" not in plain.output
    batched = load_config(cfg).model_copy(update={"batch": True})
    (row, _), (row_list, _) = (dry_run(c, ["fake-gpt", "local-vllm"], reg, None) for c in (batched, load_config(cfg)))
    assert row.batches == 1 and row_list.batches is None
    assert (
        row.cost_usd is not None
        and row_list.cost_usd is not None
        and row.cost_usd == pytest.approx(row_list.cost_usd / 2)
    )
    assert server.state.log == []  # nothing was called


@pytest.mark.parametrize("wire", WIRES)
def test_partial_failure_then_only_the_failed_sample_is_resubmitted(
    tmp_path: Path, synth_dir: Path, server: FakeBatchServer, wire: str
) -> None:
    cfg, reg = _setup(tmp_path, synth_dir, server, wire)
    run_dir = tmp_path / "run"
    keys = sorted(s.key for s in samples_of(load_config(cfg), ["fake-gpt"]))
    server.state.fail_keys = {keys[1]}
    res = _run(cfg, reg, run_dir)
    assert res.exit_code == 3, res.output
    recs = {r["key"]: r for r in read_records(run_dir)}
    bad = recs[keys[1]]
    assert bad["status"] == "error" and bad["error_kind"] == "client" and bad["metrics"] is None
    assert "Invalid image: could not be decoded" in bad["error"]
    assert [recs[k]["status"] for k in (keys[0], keys[2])] == ["done", "done"]
    server.state.fail_keys = set()
    again = _run(cfg, reg, run_dir)
    assert again.exit_code == 0, again.output
    assert _submitted_keys(server) == Counter({keys[0]: 1, keys[1]: 2, keys[2]: 1})  # only the failed one again


@pytest.mark.parametrize("wire", WIRES)
def test_an_expired_batch_leaves_batch_expired_errors_retried_next_run(
    tmp_path: Path, synth_dir: Path, server: FakeBatchServer, wire: str
) -> None:
    cfg, reg = _setup(tmp_path, synth_dir, server, wire, limit=2)
    server.state.mode, server.state.expire_after = "expire", 1
    run_dir = tmp_path / "run"
    res = _run(cfg, reg, run_dir)
    assert res.exit_code == 3, res.output
    recs = read_records(run_dir)
    assert sorted(r["status"] for r in recs) == ["done", "error"]
    expired = next(r for r in recs if r["status"] == "error")
    # OpenAI names each unfinished request in its error file; a Gemini job just has no response for it
    why = {"openai": "completion window expired", "anthropic": "the request expired before it ran"}.get(
        wire, "expired or was cancelled before this request ran"
    )
    assert expired["error_kind"] == "batch_expired" and why in expired["error"]
    assert [e["phase"] for e in _ledger(run_dir) if e["event"] == "closed"] == ["expired"]
    server.state.mode = "complete"
    again = _run(cfg, reg, run_dir)
    assert again.exit_code == 0, again.output
    assert _submitted_keys(server)[expired["key"]] == 2 and sum(_submitted_keys(server).values()) == 3


@pytest.mark.parametrize("wire", WIRES)
def test_a_batch_rejected_at_validation_errs_each_sample_with_the_message(
    tmp_path: Path, synth_dir: Path, server: FakeBatchServer, wire: str
) -> None:
    cfg, reg = _setup(tmp_path, synth_dir, server, wire)
    server.state.mode = "fail"
    run_dir = tmp_path / "run"
    res = _run(cfg, reg, run_dir)
    assert res.exit_code == 3, res.output
    recs = read_records(run_dir)
    assert len(recs) == 3 and all(r["status"] == "error" and r["error_kind"] == "client" for r in recs)
    why = {"openai": "is not supported by the Batch API", "anthropic": "does not support Message Batches"}.get(
        wire, "does not support batch mode"
    )
    assert all(why in r["error"] for r in recs)
    assert "HBSECRET" not in (run_dir / "records.jsonl").read_text() + (run_dir / BATCHES).read_text()


def _spawn(cfg: Path, reg: Path, run_dir: Path) -> subprocess.Popen[bytes]:
    cmd = [sys.executable, "-m", "harvestbench.cli", "run", str(cfg), "--out", str(run_dir), "--registry", str(reg),
           "--no-cache", "--no-report"]  # fmt: skip
    return subprocess.Popen(cmd, env=dict(os.environ), stdout=subprocess.PIPE, stderr=subprocess.STDOUT,
                            start_new_session=True)  # fmt: skip


def _wait_for(cond: Any, proc: subprocess.Popen[bytes], what: str) -> None:
    deadline = time.time() + 120
    while not cond():
        assert proc.poll() is None and time.time() < deadline, f"never {what}: {proc.communicate()[0].decode()}"
        time.sleep(0.05)


def _kill(proc: subprocess.Popen[bytes]) -> None:
    os.killpg(proc.pid, signal.SIGKILL)
    proc.wait()


@pytest.mark.parametrize("wire", WIRES)
def test_sigkill_after_submission_then_rerun_collects_and_submits_nothing_twice(
    tmp_path: Path, synth_dir: Path, server: FakeBatchServer, wire: str
) -> None:
    cfg, reg = _setup(tmp_path, synth_dir, server, wire)
    server.state.hold.set()  # the batches stay in progress while the run polls them
    run_dir = tmp_path / "run"
    proc = _spawn(cfg, reg, run_dir)
    submitted = lambda: (run_dir / BATCHES).exists() and sum(e["event"] == "submitted" for e in _ledger(run_dir)) == 2  # noqa: E731
    _wait_for(submitted, proc, "submitted both batches")
    _wait_for(lambda: any(m == "GET" and "/batches/" in p for m, p in server.state.log), proc, "polled")
    _kill(proc)
    assert read_records(run_dir) == []
    server.state.hold.clear()  # the batches finish while the run is down
    cfg, reg = _setup(tmp_path, synth_dir, server, wire, batch=False)  # rerun even without batches:
    res = _run(cfg, reg, run_dir)  # the open batches are collected, no sample is called per call
    assert res.exit_code == 0, res.output
    recs = read_records(run_dir)
    assert len(recs) == 3 and all(r["status"] == "done" for r in recs)
    assert len(server.state.batches) == 2 and _uploads(server, wire) == 2
    assert sorted(_submitted_keys(server).values()) == [1, 1, 1]  # nothing submitted twice


@pytest.mark.parametrize("wire", WIRES)
def test_kill_before_the_batch_id_was_written_the_rerun_adopts_the_tagged_batch(
    tmp_path: Path, synth_dir: Path, server: FakeBatchServer, wire: str
) -> None:
    cfg, reg = _setup(tmp_path, synth_dir, server, wire, limit=2)
    server.state.create_delay_s = 60.0  # the batch exists at the provider; its id never reaches the run
    run_dir = tmp_path / "run"
    proc = _spawn(cfg, reg, run_dir)
    _wait_for(lambda: len(server.state.batches) == 1, proc, "created the batch")
    _kill(proc)
    events = _ledger(run_dir)
    assert [e["event"] for e in events] == ["intent"]  # the intent, and no batch id
    server.state.create_delay_s = 0.0
    res = _run(cfg, reg, run_dir)
    assert res.exit_code == 0, res.output
    (batch_id,) = server.state.batches
    events = _ledger(run_dir)
    assert [(e["event"], e.get("batch_id")) for e in events][:2] == [("intent", None), ("submitted", batch_id)]
    assert {e["tag"] for e in events} == {events[0]["tag"]}  # adopted: no second batch
    assert len(server.state.batches) == 1 and sorted(_submitted_keys(server).values()) == [1, 1]
    assert len(read_records(run_dir)) == 2 and all(r["status"] == "done" for r in read_records(run_dir))


@pytest.mark.parametrize("wire", ["openai"])
def test_a_run_that_stops_waiting_leaves_its_batches_in_flight_for_the_next(
    tmp_path: Path, synth_dir: Path, server: FakeBatchServer, wire: str
) -> None:
    wait = {"size": 2, "poll_s": 0.05, "max_wait_h": 0.0003}  # about a second
    cfg, reg = _setup(tmp_path, synth_dir, server, wire, batch=wait, planners=["zone"])
    server.state.hold.set()
    run_dir = tmp_path / "run"
    res = _run(cfg, reg, run_dir)
    assert res.exit_code == 3 and "2 provider batches still in flight" in res.output, res.output
    assert [r["sample"]["kind"] for r in read_records(run_dir)] == ["planner"] * 3  # the models' samples wait
    shown = runner.invoke(app, ["report", str(run_dir)])
    assert shown.exit_code == 0 and "2 provider batches in flight (3 samples" in shown.output, shown.output
    server.state.hold.clear()
    again = _run(cfg, reg, run_dir)
    assert again.exit_code == 0 and len(read_records(run_dir)) == 6, again.output
    assert len(server.state.batches) == 2  # collected, nothing submitted again
    assert runner.invoke(app, ["report", str(run_dir)]).output.count("in flight") == 0


@pytest.mark.parametrize("wire", ["gemini"])
def test_batch_replies_fill_the_response_cache_and_a_hit_is_not_submitted(
    tmp_path: Path, synth_dir: Path, server: FakeBatchServer, wire: str
) -> None:
    cfg, reg = _setup(tmp_path, synth_dir, server, wire, limit=2)
    for run_dir in (tmp_path / "first", tmp_path / "second"):  # the response cache: the test session's own
        res = runner.invoke(app, ["run", str(cfg), "--out", str(run_dir), "--registry", str(reg), "--no-report"])
        assert res.exit_code == 0, res.output
    first, second = read_records(tmp_path / "first"), read_records(tmp_path / "second")
    assert [r["cached"] for r in first] == [False, False] and [r["cached"] for r in second] == [True, True]
    assert [r["reply"] for r in second] == [r["reply"] for r in first]
    assert len(server.state.batches) == 1  # the second run submitted nothing
    assert not (tmp_path / "second" / BATCHES).exists()


@pytest.mark.parametrize("wire", WIRES)
def test_json_schema_samples_go_through_batches_with_the_schema(
    tmp_path: Path, synth_dir: Path, server: FakeBatchServer, wire: str
) -> None:
    cfg, reg = _setup(tmp_path, synth_dir, server, wire, limit=1, response_format="json_schema")
    res = _run(cfg, reg, tmp_path / "run")
    assert res.exit_code == 0, res.output
    (rec,) = read_records(tmp_path / "run")
    assert rec["sample"]["response_format"] == "json_schema" and rec["parse_status"] == "ok"
    assert json.loads(rec["reply"]) == json.loads(plan_reply(2))  # for Anthropic: the tool's input as JSON text
    assert (rec["finish_reason"] == "tool_use") == (wire == "anthropic")
    body = server.state.inputs()[0]["body"]
    sent = {"openai": lambda: body["response_format"]["json_schema"]["schema"],
            "anthropic": lambda: body["tools"][0]["input_schema"],
            "gemini": lambda: body["generationConfig"]["responseJsonSchema"]}[wire]()  # fmt: skip
    assert sent == plan_schema(2)
