"""Provider batches of OpenAI-compatible servers, through the real `openai` SDK on loopback
servers: one that speaks `/v1/files` + `/v1/batches` (the OpenAI side of `fake_batches.py`)
gets its samples in batches; one that answers `GET /v1/batches` with 404, as vLLM's server does
(`fake_providers.py`), gets them per call, with a notice; the dry run says which path each model
takes. Then the report's "Provider batches" section, and the progress line's counts and ages."""

from __future__ import annotations

import json
import os
import re
import signal
import subprocess
import sys
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import pytest
from typer.testing import CliRunner

from fake_batches import FakeBatchServer
from fake_providers import FakeProviderServer
from harvestbench.cli import app
from harvestbench.data.samples import samples_of
from harvestbench.experiments.batch_run import status_line
from harvestbench.experiments.config import load_config
from harvestbench.report.build import report_is_current
from harvestbench.vlm.batches.base import BatchState
from harvestbench.vlm.batches.ledger import BATCHES, Ledger, LedgerEntry
from loopback import plan_reply
from recs import read_records

runner = CliRunner()
ENTRY = (
    "  {name}:\n    provider: openai-compatible\n    model_id: fake-model\n    base_url: {url}/v1\n"
    "    api_key_env: HB_TEST_FAKE_KEY\n    params: {{temperature: 0.0, max_output_tokens: 256}}\n"
    "    price_per_mtok: {{input: 1.0, output: 2.0, source: test, date: '2026-12-12'}}\n{extra}"
)


@pytest.fixture()
def servers(monkeypatch: pytest.MonkeyPatch) -> Iterator[tuple[FakeBatchServer, FakeProviderServer]]:
    monkeypatch.setenv("HB_TEST_FAKE_KEY", "sk-test-HBSECRET0123456789")
    with FakeBatchServer() as batches, FakeProviderServer() as vllm:
        batches.state.reply = vllm.state.reply = plan_reply(2)
        yield batches, vllm


def _setup(tmp_path: Path, synth_dir: Path, batches: FakeBatchServer, vllm: FakeProviderServer, models: list[str],
           limit: int = 3, batch: Any = None, discount: str = "") -> tuple[Path, Path]:  # fmt: skip
    reg = tmp_path / "models.yaml"
    reg.write_text("models:\n" + "".join([
        ENTRY.format(name="compat-batch", url=batches.url, extra=discount),
        ENTRY.format(name="vllm-a", url=vllm.url, extra=""),
        ENTRY.format(name="vllm-b", url=vllm.url, extra=""),  # the same server: probed once
        ENTRY.format(name="down", url="http://127.0.0.1:9", extra=""),  # nothing listens (connection refused)
    ]))  # fmt: skip
    opts = {"size": 2, "poll_s": 0.05, "max_wait_h": 0.05} if batch is None else batch
    cfg = {"name": "c", "datasets": [str(synth_dir)], "limit": limit, "models": models, "arms": [2],
           "figures": [], "batch": opts}  # fmt: skip
    path = tmp_path / "cfg.yaml"
    path.write_text(json.dumps(cfg))
    return path, reg


def _run(cfg: Path, reg: Path, run_dir: Path, *extra: str) -> Any:
    return runner.invoke(app, ["run", str(cfg), "--out", str(run_dir), "--registry", str(reg), "--no-cache",
                               "--no-report", *extra])  # fmt: skip


def _probes(srv: FakeBatchServer) -> int:
    return sum(m == "GET" and p.split("?")[0] == "/v1/batches" for m, p in srv.state.log)


def test_a_compatible_server_with_a_batch_api_gets_the_samples_in_batches(
    tmp_path: Path, synth_dir: Path, servers: tuple[FakeBatchServer, FakeProviderServer]
) -> None:
    batches, vllm = servers
    cfg, reg = _setup(tmp_path, synth_dir, batches, vllm, ["compat-batch"])
    run_dir = tmp_path / "run"
    res = _run(cfg, reg, run_dir)
    assert res.exit_code == 0, res.output
    recs = read_records(run_dir)
    assert len(recs) == 3 and all(r["status"] == "done" and r["parse_status"] == "ok" for r in recs)
    assert all(r["cost_usd"] is None for r in recs)  # the entry gives no batch discount: unknown, not list price
    assert len(batches.state.batches) == 2 and batches.state.count("POST", "/v1/files") == 2
    assert sorted(line["custom_id"].rsplit("-", 1)[1] for line in batches.state.inputs()) == sorted(
        r["key"] for r in recs
    )  # every sample through the batch, once
    body = batches.state.inputs()[0]["body"]  # the compatible per-call body: `max_tokens`
    assert body["model"] == "fake-model" and body["max_tokens"] == 256 and "max_completion_tokens" not in body
    assert _probes(batches) == 1 and batches.state.log[0] == ("GET", "/v1/batches?limit=1")  # probed first
    events = [json.loads(x) for x in (run_dir / BATCHES).read_text().splitlines()]
    assert {e["provider"] for e in events if e["event"] == "intent"} == {"openai-compatible"}
    assert "per-call" not in res.output


def test_a_discount_in_the_entry_prices_the_batch_samples(
    tmp_path: Path, synth_dir: Path, servers: tuple[FakeBatchServer, FakeProviderServer]
) -> None:
    batches, vllm = servers
    discount = "    batch_discount: {fraction: 0.25, source: test, date: '2026-12-12'}\n"
    cfg, reg = _setup(tmp_path, synth_dir, batches, vllm, ["compat-batch"], limit=1, discount=discount)
    res = _run(cfg, reg, tmp_path / "run")
    assert res.exit_code == 0, res.output
    (rec,) = read_records(tmp_path / "run")
    assert rec["cost_usd"] == pytest.approx((1000 * 1.0 + 100 * 2.0) / 1e6 * 0.75)


def test_a_kill_before_the_batch_id_is_adopted_by_the_input_file_where_the_server_drops_metadata(
    tmp_path: Path, synth_dir: Path, servers: tuple[FakeBatchServer, FakeProviderServer]
) -> None:
    batches, vllm = servers
    cfg, reg = _setup(tmp_path, synth_dir, batches, vllm, ["compat-batch"], limit=2)
    batches.state.keep_metadata, batches.state.create_delay_s = False, 60.0  # the id never reaches the run
    run_dir = tmp_path / "run"
    cmd = [sys.executable, "-m", "harvestbench.cli", "run", str(cfg), "--out", str(run_dir), "--registry", str(reg),
           "--no-cache", "--no-report"]  # fmt: skip
    proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, start_new_session=True)
    deadline = time.time() + 120
    while len(batches.state.batches) < 1:
        assert proc.poll() is None and time.time() < deadline, proc.communicate()[0].decode()
        time.sleep(0.05)
    os.killpg(proc.pid, signal.SIGKILL)
    proc.wait()
    assert [json.loads(x)["event"] for x in (run_dir / BATCHES).read_text().splitlines()] == ["intent"]
    batches.state.create_delay_s = 0.0
    res = _run(cfg, reg, run_dir)
    assert res.exit_code == 0, res.output
    (batch_id,) = batches.state.batches  # adopted (its input file names the tag): no second batch
    assert batches.state.batches[batch_id]["metadata"] is None
    events = [json.loads(x) for x in (run_dir / BATCHES).read_text().splitlines()]
    assert [(e["event"], e.get("batch_id")) for e in events][:2] == [("intent", None), ("submitted", batch_id)]
    assert len(read_records(run_dir)) == 2 and all(r["status"] == "done" for r in read_records(run_dir))
    assert len(batches.state.inputs()) == 2  # each sample submitted once


def test_with_batches_off_a_dropped_intent_frees_its_sample_to_run_per_call(
    tmp_path: Path, synth_dir: Path, servers: tuple[FakeBatchServer, FakeProviderServer]
) -> None:
    batches, vllm = servers
    cfg, reg = _setup(tmp_path, synth_dir, batches, vllm, ["compat-batch"], limit=2, batch=False)
    run_dir = tmp_path / "run"
    keys = sorted(s.key for s in samples_of(load_config(cfg), ["compat-batch"]))
    Ledger(run_dir).intent("hb00000000000000aa", "compat-batch", keys[:1], "openai-compatible")  # never sent
    res = _run(cfg, reg, run_dir)
    assert res.exit_code == 0, res.output
    recs = read_records(run_dir)
    assert sorted(r["key"] for r in recs) == keys and all(r["status"] == "done" for r in recs)
    assert batches.state.count("POST", "/v1/chat/completions") == 2 and not batches.state.batches
    events = [json.loads(x) for x in (run_dir / BATCHES).read_text().splitlines()]
    assert [(e["event"], e.get("phase")) for e in events] == [("intent", None), ("closed", "dropped")]


def test_a_server_without_batches_runs_per_call_with_a_notice(
    tmp_path: Path, synth_dir: Path, servers: tuple[FakeBatchServer, FakeProviderServer]
) -> None:
    batches, vllm = servers
    cfg, reg = _setup(tmp_path, synth_dir, batches, vllm, ["vllm-a", "vllm-b", "compat-batch"], limit=2)
    run_dir = tmp_path / "run"
    res = _run(cfg, reg, run_dir)
    assert res.exit_code == 0, res.output
    recs = read_records(run_dir)
    assert len(recs) == 6 and all(r["status"] == "done" for r in recs)
    assert vllm.state.calls == 4 and vllm.state.gets == ["/v1/batches?limit=1"]  # per call; one probe per server
    why = f"the server has no batch API (GET {vllm.url}/v1/batches answered HTTP 404): per-call requests"
    assert f"vllm-a: {why}" in res.output and f"vllm-b: {why}" in res.output
    assert not [x for x in res.output.splitlines() if x.startswith("compat-batch:")]  # no notice for it
    assert len(batches.state.batches) == 1  # its 2 samples in one batch
    models = {json.loads(x).get("model") for x in (run_dir / BATCHES).read_text().splitlines()} - {None}
    assert models == {"compat-batch"}  # no ledger entry for the per-call models


def test_dry_run_probes_and_says_which_path_each_model_takes(
    tmp_path: Path, synth_dir: Path, servers: tuple[FakeBatchServer, FakeProviderServer]
) -> None:
    batches, vllm = servers
    cfg, reg = _setup(tmp_path, synth_dir, batches, vllm, ["compat-batch", "vllm-a", "down"], limit=3)
    res = runner.invoke(app, ["run", str(cfg), "--registry", str(reg), "--dry-run", "--out", str(tmp_path / "r")])
    assert res.exit_code == 0, res.output
    again = " (probed now; the run probes again when it starts)"
    assert ("compat-batch: 2 provider batches; cost bound at the registry's batch discount; its server answers "
            f"the batch list{again}") in res.output  # fmt: skip
    assert (f"vllm-a: the server has no batch API (GET {vllm.url}/v1/batches answered HTTP 404): per-call "
            f"requests{again}") in res.output  # fmt: skip
    assert re.search(r"down: the server has no batch API here \(GET http://127.0.0.1:9/v1/batches: "
                     r"APIConnectionError: .*\): per-call requests", res.output), res.output  # fmt: skip
    assert "No model was called; the batch list of each OpenAI-compatible server was read" in res.output
    row = next(x for x in res.output.splitlines() if x.startswith("model    compat-batch"))
    assert row.split()[-1] == "unknown"  # batched with no discount in its entry: the bound is unknown
    assert [m for m, _ in batches.state.log] == ["GET"] and vllm.state.calls == 0  # only the probes
    off = _setup(tmp_path, synth_dir, batches, vllm, ["vllm-a"], batch=False)
    plain = runner.invoke(app, ["run", str(off[0]), "--registry", str(reg), "--dry-run", "--out", str(tmp_path / "r")])
    assert plain.exit_code == 0 and "Nothing was called." in plain.output and len(vllm.state.gets) == 1


def test_the_report_lists_batches_in_flight_and_then_how_they_closed(
    tmp_path: Path, synth_dir: Path, servers: tuple[FakeBatchServer, FakeProviderServer]
) -> None:
    batches, vllm = servers
    wait = {"size": 2, "poll_s": 0.05, "max_wait_h": 0.0003}  # about a second
    cfg, reg = _setup(tmp_path, synth_dir, batches, vllm, ["compat-batch"], batch=wait)
    cfg.write_text(json.dumps({**json.loads(cfg.read_text()), "planners": ["zone"]}))
    batches.state.hold.set()
    run_dir = tmp_path / "run"
    res = _run(cfg, reg, run_dir)
    assert res.exit_code == 3, res.output
    # the progress line off a terminal: submitted, in progress with request counts, the age, done
    assert re.search(r"batches: 2 submitted, 2 in progress \(0/3 requests\), oldest submitted 0m0\ds ago, 0 done",
                     res.output), res.output  # fmt: skip
    assert runner.invoke(app, ["report", str(run_dir)]).exit_code == 0
    page = (run_dir / "report.html").read_text()
    section = page[page.index('<section id="batches">') :].split("</section>")[0]
    ids = sorted(batches.state.batches)
    assert "2 provider batches in flight (3 requests)" in section and all(i in section for i in ids)
    rows = re.findall(r"<tr><td>(.*?)</td></tr>", section)
    cells = [r.split("</td><td>") for r in rows]
    assert sorted(c[2] for c in cells) == ids and sorted(c[3] for c in cells) == ["1", "2"]
    assert {c[0] for c in cells} == {"compat-batch"} and {c[1] for c in cells} == {"openai-compatible"}
    assert all(re.fullmatch(r"in_progress \(0 done, 0 failed of [12]\) at .*", c[6]) for c in cells), cells
    assert "<h3>Closed batches</h3><p>None yet.</p>" in section
    assert "2 provider batches in flight" in (run_dir / "tables" / "batches.md").read_text()
    assert report_is_current(run_dir)
    batches.state.hold.clear()
    again = _run(cfg, reg, run_dir)
    assert again.exit_code == 0, again.output
    assert not report_is_current(run_dir)
    assert runner.invoke(app, ["report", str(run_dir)]).exit_code == 0
    page = (run_dir / "report.html").read_text()
    section = page[page.index('<section id="batches">') :].split("</section>")[0]
    assert "No provider batch in flight: every submitted batch is closed." in section
    assert "<li>2 ended (every request has its result in the records)</li>" in section
    assert "batches-open" not in section


def test_a_changed_ledger_alone_makes_the_report_stale(
    tmp_path: Path, synth_dir: Path, servers: tuple[FakeBatchServer, FakeProviderServer]
) -> None:
    batches, vllm = servers
    cfg, reg = _setup(tmp_path, synth_dir, batches, vllm, ["compat-batch"], limit=2)
    run_dir = tmp_path / "run"
    assert _run(cfg, reg, run_dir).exit_code == 0
    assert runner.invoke(app, ["report", str(run_dir)]).exit_code == 0 and report_is_current(run_dir)
    records = (run_dir / "records.jsonl").read_bytes()
    Ledger(run_dir).intent("hb0123456789abcdef", "compat-batch", ["k1"], "openai-compatible")  # a new intent
    assert (run_dir / "records.jsonl").read_bytes() == records and not report_is_current(run_dir)
    assert runner.invoke(app, ["report", str(run_dir)]).exit_code == 0 and report_is_current(run_dir)
    page = (run_dir / "report.html").read_text()
    assert "unconfirmed: no batch id yet" in page and "(not known yet)" in page


def test_the_progress_line_counts_requests_and_the_time_since_submission() -> None:
    now = time.time()
    a = LedgerEntry("hba", "m", ["k1", "k2", "k3"], now - 4000, "batch-a", now - 3700)
    b = LedgerEntry("hbb", "m", ["k4", "k5"], now - 100, "batch-b", now - 90)
    states = {"hba": BatchState("batch-a", "running", 3, 2, 1), "hbb": BatchState("batch-b", "running", 2, 0, 0)}
    line = status_line([a, b], states, 4)
    assert line == "batches: 6 submitted, 2 in progress (3/5 requests), oldest submitted 1h01m ago, 4 done"
    assert status_line([], {}, 0) == ""
    assert status_line([], {}, 2) == "batches: 2 submitted, 0 in progress (0/0 requests), 2 done"


def test_the_progress_bar_on_a_terminal_shows_the_batches_in_its_status_field(
    tmp_path: Path, synth_dir: Path, servers: tuple[FakeBatchServer, FakeProviderServer],
    monkeypatch: pytest.MonkeyPatch,
) -> None:  # fmt: skip
    monkeypatch.setenv("TTY_COMPATIBLE", "1")  # rich takes stderr for a terminal
    monkeypatch.setenv("COLUMNS", "300")
    batches, vllm = servers
    wait = {"size": 2, "poll_s": 0.05, "max_wait_h": 0.0003}
    cfg, reg = _setup(tmp_path, synth_dir, batches, vllm, ["compat-batch"], batch=wait)
    cfg.write_text(json.dumps({**json.loads(cfg.read_text()), "planners": ["zone"]}))
    batches.state.hold.set()
    res = _run(cfg, reg, tmp_path / "run")
    assert res.exit_code == 3, res.output
    frames = re.sub(r"\x1b\[[0-9;?]*[A-Za-z]", "", res.output).split("\r")  # the bar, redrawn in place
    bar = [f for f in frames if " 3/6 done 3 errors 0 " in f]
    assert bar and re.search(r"cost \$0\.00 batches: 2 submitted, 2 in progress \(0/3 requests\), oldest submitted "
                             r"0m0\ds ago, 0 done", bar[-1]), bar[-1:]  # fmt: skip
    lines = res.output.split("\n")  # on a terminal the batches are in the bar only, not logged as lines
    assert not [x for x in lines if x.startswith("batches: ")]


def test_a_refused_key_is_named_as_such_and_each_key_of_one_server_is_probed(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    from harvestbench.vlm.batches.probe import probe_servers
    from harvestbench.vlm.registry import load_registry

    monkeypatch.setenv("HB_TEST_FAKE_KEY", "sk-test-HBSECRET0123456789")
    monkeypatch.setenv("HB_TEST_OTHER_KEY", "sk-test-HBOTHER0123456789")
    with FakeProviderServer() as srv:
        srv.state.get_status = 401
        text = (
            "models:\n"
            + ENTRY.format(name="a", url=srv.url, extra="")
            + ENTRY.format(name="b", url=srv.url, extra="").replace("HB_TEST_FAKE_KEY", "HB_TEST_OTHER_KEY")
        )
        (tmp_path / "models.yaml").write_text(text)
        reg = load_registry(tmp_path / "models.yaml")
        said = probe_servers([reg["a"], reg["b"]])
        assert srv.state.gets == ["/v1/batches?limit=1"] * 2  # two keys: two probes of one server
    why = said["a"]
    assert why is not None and "no batch API" not in why, said
    assert f"the batch list could not be read (GET {srv.url}/v1/batches answered HTTP 401: " in why
    assert "Incorrect API key provided" in why and "HBSECRET" not in why
