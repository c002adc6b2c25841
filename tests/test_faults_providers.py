"""A provider fault is never a model result, on the Anthropic Messages and the Gemini
generateContent wire formats: `harvestbench run` (the real `anthropic` and `google-genai` SDKs,
real HTTP) against the misbehaving server of tests/fault_server.py in its own process.

The expected map is the rule of docs/architecture.md ("The model route", "Runs and records"):
a readable reply is the model's `done` result whatever it says (empty, refused, blocked: a
parse failure); a status code, a dropped connection, the deadline, or a body that breaks the
wire format is an `error` of its kind, with no metrics; unknown usage stays unknown."""

from __future__ import annotations

import csv
import json
import os
import subprocess
import sys
import time
from pathlib import Path
from typing import Any

import pytest
import yaml

from fault_client import FaultServer, fault_config, one_scene
from harvestbench.experiments.config import EXIT_ERRORS
from harvestbench.records import RECORDS
from recs import read_records

DONE: tuple[str, None] = ("done", None)
# the faults both wires answer alike: fault -> (status, error kind)
COMMON: dict[str, tuple[str, str | None]] = {
    "f-429-seconds": DONE,  # 429 with Retry-After: 1, then a good answer
    "f-429-date": DONE,  # 429 with Retry-After as an HTTP date, then a good answer
    "f-500": ("error", "server"),
    "f-502": ("error", "server"),
    "f-503": ("error", "server"),
    "f-400": ("error", "client"),  # not retried
    "f-401": ("error", "auth"),  # not retried
    "f-403": ("error", "auth"),  # not retried
    "f-reset": ("error", "connection"),
    "f-hang": ("error", "timeout"),  # no answer before the deadline
    "f-trickle": ("error", "timeout"),  # a body trickled past the deadline
    "f-invalid-json": ("error", "malformed"),
    "f-html": ("error", "malformed"),  # an HTML error page with status 200
    "f-missing-usage": DONE,  # tokens and cost unknown
    "f-usage-string": DONE,  # usage unknown
    "f-tokens-string": DONE,  # input tokens unknown
    "f-error-200": ("error", "server"),  # an error object (overloaded / UNAVAILABLE) with status 200
    "f-list-body": ("error", "malformed"),  # a JSON array, not a reply object
}
ANTHROPIC: dict[str, tuple[str, str | None]] = {
    **COMMON,
    "f-529": ("error", "server"),  # overloaded
    "f-content-string": ("error", "malformed"),  # content is a list of blocks, never a string
    "f-content-null": ("error", "malformed"),
    "f-block-without-text": ("error", "malformed"),  # a text block must carry its text
    "f-block-string": ("error", "malformed"),
    "f-text-blocks": DONE,  # two text blocks: joined
    "f-cache-tokens-string": DONE,  # cached tokens unknown
    "f-refusal": DONE,  # stop_reason "refusal", no text: the model's answer (a parse failure)
    "f-thinking-only": DONE,  # thought and answered nothing: a parse failure
    "f-empty-content": DONE,  # said nothing: a parse failure
    "f-error-200-unknown": ("error", "malformed"),  # an error object that says nothing
}
GEMINI: dict[str, tuple[str, str | None]] = {
    **COMMON,
    "f-429-retry-info": DONE,  # 429 with google.rpc.RetryInfo {retryDelay: "1s"} and no header
    "f-candidates-empty": ("error", "malformed"),  # no candidates and no prompt feedback
    "f-candidates-string": ("error", "malformed"),
    "f-candidate-string": ("error", "malformed"),
    "f-content-string": ("error", "malformed"),
    "f-parts-string": ("error", "malformed"),
    "f-part-text-number": ("error", "malformed"),
    "f-parts-missing": DONE,  # content without parts (what Gemini sends for an empty turn): a parse failure
    "f-text-parts": DONE,  # text parts: joined
    "f-thought-part": DONE,  # the thought part is not the answer; its tokens are output tokens
    "f-safety": DONE,  # finishReason SAFETY and no content: the model's answer (a parse failure)
    "f-prompt-blocked": DONE,  # promptFeedback.blockReason, no candidates: refused (a parse failure)
    "f-thoughts-string": DONE,  # output tokens unknown
}
PARSE_FAILED = {
    "anthropic": {"f-refusal", "f-thinking-only", "f-empty-content"},
    "gemini": {"f-parts-missing", "f-safety", "f-prompt-blocked"},
}
WIRES = {"anthropic": ANTHROPIC, "gemini": GEMINI}


def _name(wire: str, fault: str) -> str:
    return f"{wire}-{fault}"


def _registry(tmp: Path, url: str) -> tuple[Path, dict[str, tuple[str, str | None]]]:
    models, expected = {}, {}
    for wire, faults in WIRES.items():
        for fault, outcome in faults.items():
            models[_name(wire, fault)] = {
                "provider": wire,
                "model_id": fault,
                "base_url": url,  # the SDKs add /v1/messages and /v1beta/models/...
                "params": {"temperature": 0.0, "max_output_tokens": 512},
                "price_per_mtok": {"input": 1.0, "output": 2.0, "source": "test", "date": "2026-12-12"},
                "concurrency": 2,
            }
            expected[_name(wire, fault)] = outcome
    path = tmp / "models.yaml"
    path.write_text(yaml.safe_dump({"models": models}))
    return path, expected


def _run(*args: str) -> subprocess.CompletedProcess[str]:
    env = {k: v for k, v in os.environ.items() if k not in ("GOOGLE_API_KEY", "GOOGLE_GENAI_USE_VERTEXAI")}
    env |= {"ANTHROPIC_API_KEY": "dummy-anthropic-key", "GEMINI_API_KEY": "dummy-gemini-key"}
    return subprocess.run(
        [sys.executable, "-m", "harvestbench.cli", *args], capture_output=True, text=True, timeout=180, env=env
    )


def _check_records(by: dict[str, dict[str, Any]], expected: dict[str, tuple[str, str | None]]) -> None:
    why = {n: (r["status"], r["error_kind"], r["attempts"], r["error"]) for n, r in by.items()}
    assert {n: (r["status"], r["error_kind"]) for n, r in by.items()} == expected, why
    for n, r in by.items():
        if r["status"] == "error":  # no output: no metrics, a kind and a one-line reason
            assert r["metrics"] is None and r["reply"] is None and r["error"] and "\n" not in r["error"], n
            assert "Traceback" not in r["error"] and "dummy-" not in r["error"], n
            assert r["attempts"] == (1 if r["error_kind"] in ("client", "auth") else 2), why[n]
        else:
            assert r["metrics"] is not None and r["error"] is None, n
            wire, fault = n.split("-", 1)
            assert r["parse_status"] == ("failed" if fault in PARSE_FAILED[wire] else "ok"), why[n]
            if r["parse_status"] == "ok":
                assert r["metrics"]["n_pred"] == 1, n


def _check_usage(by: dict[str, dict[str, Any]]) -> None:
    for wire in WIRES:
        u = {f: by[_name(wire, f)]["usage"] for f in ("f-missing-usage", "f-usage-string", "f-tokens-string")}
        for f in ("f-missing-usage", "f-usage-string"):  # unknown, never 0
            assert u[f]["input_tokens"] is None and u[f]["output_tokens"] is None, (wire, f, u[f])
            assert by[_name(wire, f)]["cost_usd"] is None
        assert u["f-tokens-string"]["input_tokens"] is None and u["f-tokens-string"]["output_tokens"] == 100
        assert by[_name(wire, "f-tokens-string")]["cost_usd"] is None
        ok = by[_name(wire, "f-429-seconds")]
        assert ok["usage"]["total_tokens"] == 1100 and ok["cost_usd"] == pytest.approx(1200 / 1e6), wire
    assert by["anthropic-f-cache-tokens-string"]["usage"]["cached_tokens"] is None
    assert by["anthropic-f-cache-tokens-string"]["usage"]["input_tokens"] == 1000
    assert by["anthropic-f-refusal"]["finish_reason"] == "refusal"
    assert by["gemini-f-safety"]["finish_reason"] == "SAFETY"
    assert by["gemini-f-prompt-blocked"]["finish_reason"] == "prompt blocked: SAFETY"
    blocked = by["gemini-f-prompt-blocked"]["usage"]  # zero counts are left out of proto3 JSON
    assert (blocked["input_tokens"], blocked["output_tokens"]) == (1000, 0)
    thought = by["gemini-f-thought-part"]["usage"]
    assert (thought["output_tokens"], thought["reasoning_tokens"]) == (150, 50)
    assert by["gemini-f-thoughts-string"]["usage"]["output_tokens"] is None


def test_every_anthropic_and_gemini_fault_is_an_error_or_a_model_result(
    tmp_path: Path, synth_dir: Path, fault_server: FaultServer
) -> None:
    reg, expected = _registry(tmp_path, fault_server.url)
    names = sorted(expected)
    cfg = fault_config(
        tmp_path, one_scene(tmp_path, synth_dir), names, name="faults-providers", timeout_s=4.0
    )  # the hang and the trickle take 30 s and 60 s
    run_dir = tmp_path / "run"
    args = ("run", str(cfg), "--out", str(run_dir), "--registry", str(reg), "--no-cache")
    res = _run(*args)
    assert res.returncode == EXIT_ERRORS, res.stdout + res.stderr
    assert "Traceback" not in res.stderr and "dummy-" not in res.stdout + res.stderr
    recs = read_records(run_dir)
    assert sorted(r["sample"]["method"] for r in recs) == names  # one record per sample
    by = {r["sample"]["method"]: r for r in recs}
    _check_records(by, expected)
    _check_usage(by)
    rows = {r["method"]: r for r in csv.DictReader((run_dir / "tables" / "main.csv").open())}
    for n in names:  # errored rows show no values, never zeros
        if expected[n][0] == "error":
            assert rows[n]["n_errors"] == "1" and rows[n]["n_scenes"] == "0" and rows[n]["Detection % value"] == ""
        else:
            assert rows[n]["n_errors"] == "0" and rows[n]["n_scenes"] == "1", n

    calls = fault_server.calls()
    waits = [("f-429-seconds", 0.9), ("f-429-date", 0.4)]
    for wire, fault, least in [(w, f, s) for w in WIRES for f, s in waits] + [("gemini", "f-429-retry-info", 0.9)]:
        t = [c["t"] for c in calls if c["model"] == fault and c["wire"] == wire]  # the server's wait honoured
        assert len(t) == 2 and t[1] - t[0] >= least, (wire, fault, t)
    first = len(calls)
    fault_server.set_mode("healthy")
    res = _run(*args)  # a rerun retries exactly the errored samples, once each
    assert res.returncode == 0, res.stdout + res.stderr
    again = sorted(f"{c['wire']}-{c['model']}" for c in fault_server.calls()[first:])
    assert again == sorted(n for n in names if expected[n][0] == "error")
    latest = {r["key"]: r for r in read_records(run_dir)}
    assert len(latest) == len(names) and all(r["status"] == "done" for r in latest.values())
    assert len((run_dir / RECORDS).read_text().splitlines()) == len(names) + len(again)


def test_a_trickled_anthropic_and_gemini_body_ends_at_the_deadline(
    tmp_path: Path, synth_dir: Path, fault_server: FaultServer
) -> None:
    reg, _ = _registry(tmp_path, fault_server.url)
    for wire in WIRES:
        t0 = time.monotonic()
        res = _run("ask", str(synth_dir / "apple-1"), "--model", _name(wire, "f-trickle"), "--registry", str(reg),
                   "--arms", "2", "--timeout", "2", "--max-attempts", "1", "--no-cache", "--json")  # fmt: skip
        assert res.returncode == EXIT_ERRORS, res.stdout + res.stderr
        rec = json.loads(res.stdout)
        assert rec["status"] == "error" and rec["error_kind"] == "timeout" and "2 s deadline" in rec["error"], rec
        assert 2.0 <= rec["latency_s"] < 5.0 and time.monotonic() - t0 < 30  # the body would take 60 s
