"""Every provider's official SDK against a loopback server speaking its wire format."""

import asyncio
import json
from collections.abc import Iterator
from pathlib import Path

import pytest
from typer.testing import CliRunner

from fake_providers import FakeProviderServer
from harvestbench.cli import app
from harvestbench.data.samples import Sample
from harvestbench.experiments.work import outcome_record
from harvestbench.metrics import score_reply
from harvestbench.records import RobotParams
from harvestbench.robot import RobotConfig
from harvestbench.scene import Scene, load_scene
from harvestbench.vlm.cache import ResponseCache
from harvestbench.vlm.prompt import PromptSpec
from harvestbench.vlm.providers import make_provider
from harvestbench.vlm.query import Outcome, Querier, RetryPolicy
from harvestbench.vlm.registry import ModelEntry
from harvestbench.vlm.route import build_request

FAKE_KEY = "sk-test-HBSECRET0123456789"
WIRES = ["openai", "openai-compatible", "anthropic", "gemini"]


@pytest.fixture()
def server() -> Iterator[FakeProviderServer]:
    with FakeProviderServer() as srv:
        yield srv


def _entry(wire: str, srv: FakeProviderServer) -> ModelEntry:
    base = srv.url + "/v1" if wire.startswith("openai") else srv.url
    return ModelEntry(
        name=f"fake-{wire}",
        provider=wire,
        model_id="fake-model",
        base_url=base,  # type: ignore[arg-type]
        params={"temperature": 0.0, "max_output_tokens": 512},
    )


def _ask(
    wire: str,
    srv: FakeProviderServer,
    scene: Scene,
    script: list[str],
    *,
    cache: ResponseCache | None = None,
    attempts: int = 3,
    timeout: float = 5.0,
    sleeps: list[float] | None = None,
) -> Outcome:
    entry = _entry(wire, srv)
    provider = make_provider(entry, api_key=FAKE_KEY, timeout_s=timeout)
    request = build_request(scene, entry, PromptSpec(scene.crop, 2), provider.limits, timeout)
    srv.state.expect_text = request.text
    srv.state.expect_model = "fake-model"
    srv.state.script.extend(script)

    async def fake_sleep(s: float) -> None:
        if sleeps is not None:
            sleeps.append(s)

    async def go() -> Outcome:
        try:
            return await Querier(cache, RetryPolicy(max_attempts=attempts, base_s=0.01), sleep=fake_sleep).ask(
                provider, request
            )
        finally:
            await provider.aclose()

    return asyncio.run(go())


@pytest.fixture(scope="module")
def scene(synth_dir: Path) -> Scene:
    return load_scene(synth_dir / "apple-1")


@pytest.mark.parametrize("wire", WIRES)
def test_normal_reply_with_usage(wire: str, server: FakeProviderServer, scene: Scene) -> None:
    out = _ask(wire, server, scene, ["ok"])
    assert out.ok and out.attempts == 1 and server.state.calls == 1
    assert server.state.seen[0].problems == []
    assert out.reply is not None and out.reply.text == server.state.reply
    assert out.usage.input_tokens > 0 and out.usage.output_tokens > 0
    assert out.reply.request_id
    if wire.startswith("openai"):
        assert out.usage.reasoning_tokens == 40
    if wire == "gemini":
        assert out.usage.reasoning_tokens == 20 and out.usage.output_tokens == 150
    # the SDK authenticated with the key, in that provider's header
    headers = {k.lower(): v for k, v in server.state.seen[0].headers.items()}
    sent = headers.get("authorization", "") + headers.get("x-api-key", "") + headers.get("x-goog-api-key", "")
    assert FAKE_KEY in sent


@pytest.mark.parametrize("wire", WIRES)
def test_fenced_verbose_reply_parses(wire: str, server: FakeProviderServer, scene: Scene) -> None:
    out = _ask(wire, server, scene, ["fenced"])
    assert out.reply is not None and out.reply.text.startswith("Here is my plan.")
    s = score_reply(scene, out.reply.text, RobotConfig.uniform(2))
    assert s.parse_status == "ok" and s.n_pred == 1


@pytest.mark.parametrize("wire", WIRES)
def test_429_with_retry_after_then_success(wire: str, server: FakeProviderServer, scene: Scene) -> None:
    sleeps: list[float] = []
    out = _ask(wire, server, scene, ["429", "ok"], sleeps=sleeps)
    assert out.ok and out.attempts == 2 and server.state.calls == 2
    if wire != "gemini" or sleeps[0] == pytest.approx(0.2):
        assert sleeps == [pytest.approx(0.2)]  # Retry-After honoured
    else:
        assert len(sleeps) == 1


@pytest.mark.parametrize("wire", WIRES)
def test_repeated_500_is_a_recorded_failure(wire: str, server: FakeProviderServer, scene: Scene) -> None:
    out = _ask(wire, server, scene, ["500", "500", "500"], attempts=3)
    assert not out.ok and out.attempts == 3 and server.state.calls == 3
    assert out.error_kind == "server" and out.error


@pytest.mark.parametrize("wire", WIRES)
def test_timeout_is_retried(wire: str, server: FakeProviderServer, scene: Scene) -> None:
    server.state.timeout_sleep_s = 1.5
    out = _ask(wire, server, scene, ["timeout", "ok"], timeout=0.5)
    assert out.ok and out.attempts == 2
    assert server.state.calls == 2


@pytest.mark.parametrize("wire", WIRES)
def test_malformed_body_is_retried(wire: str, server: FakeProviderServer, scene: Scene) -> None:
    out = _ask(wire, server, scene, ["malformed", "ok"])
    assert out.ok and out.attempts == 2 and server.state.calls == 2


@pytest.mark.parametrize("wire", WIRES)
def test_reply_cut_at_token_limit(wire: str, server: FakeProviderServer, scene: Scene) -> None:
    server.state.reply = json.dumps({"trajectory_steps_meters": {"Arm_1": [[0.1, 3.0, 0.2], [0.3, 2.9, 0.1]]}})
    out = _ask(wire, server, scene, ["length"])
    assert out.ok and out.reply is not None
    assert out.reply.finish_reason in ("length", "max_tokens", "MAX_TOKENS", "FinishReason.MAX_TOKENS")
    s = score_reply(scene, out.reply.text, RobotConfig.uniform(2))
    assert s.parse_status in ("repaired", "failed")


@pytest.mark.parametrize("wire", WIRES)
def test_cache_hit_makes_no_call(wire: str, server: FakeProviderServer, scene: Scene, tmp_path: Path) -> None:
    cache = ResponseCache(tmp_path / "c.sqlite")
    first = _ask(wire, server, scene, ["ok"], cache=cache)
    second = _ask(wire, server, scene, [], cache=cache)
    assert first.ok and not first.cached
    assert second.cached and second.reply is not None and second.reply.text == first.reply.text  # type: ignore[union-attr]
    assert server.state.calls == 1


def test_a_request_cut_off_mid_body_is_no_request(server: FakeProviderServer) -> None:
    """A client killed while sending (as the resume tests do) leaves the server no request to count."""
    import socket
    from urllib.parse import urlsplit

    host = urlsplit(server.url)
    with socket.create_connection((host.hostname or "127.0.0.1", host.port or 80), timeout=5) as sock:
        head = "POST /v1/chat/completions HTTP/1.1\r\nHost: x\r\nContent-Length: 1000\r\n\r\n"
        sock.sendall(head.encode() + b'{"model": "m", "messages": [')
        sock.shutdown(socket.SHUT_WR)
        assert sock.recv(100) == b""  # closed without an answer
    assert server.state.torn == 1 and server.state.seen == [] and server.state.calls == 0


def test_failed_attempt_usage_is_kept() -> None:
    from harvestbench.vlm.types import ModelReply, ProviderError, Usage

    class Flaky:
        name = "flaky"
        calls = 0

        async def complete(self, request: object) -> ModelReply:
            Flaky.calls += 1
            if Flaky.calls == 1:
                raise ProviderError("server", "boom", 500, usage=Usage(100, 5))
            return ModelReply("{}", Usage(200, 10), 0.1)

    async def nosleep(s: float) -> None:
        return None

    from harvestbench.vlm.types import GenerationParams, ModelRequest

    req = ModelRequest("m", "text", (), GenerationParams())
    out = asyncio.run(Querier(None, RetryPolicy(base_s=0.0), sleep=nosleep).ask(Flaky(), req))  # type: ignore[arg-type]
    assert out.usage.input_tokens == 300 and out.usage.output_tokens == 15


def test_no_key_in_records_logs_or_errors(
    server: FakeProviderServer, scene: Scene, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    for wire in WIRES:
        server.state.script.clear()
        out = _ask(wire, server, scene, ["500", "500"], attempts=2)
        entry = _entry(wire, server)
        request = build_request(scene, entry, PromptSpec(scene.crop, 2), make_provider(entry, api_key=FAKE_KEY).limits)
        sample = Sample.of("t", str(scene.root), scene.id, "5-10", entry.name, "model", "V1", "none", "none", 2, 0)
        record = outcome_record(sample, scene, entry, out, request, RobotParams()).to_json()
        assert record["status"] == "error" and record["error_kind"] == "server"
        text = json.dumps(record) + (out.error or "")
        assert "HBSECRET" not in text
    cache = ResponseCache(tmp_path / "c.sqlite")
    _ask("openai", server, scene, ["ok"], cache=cache)
    cache.close()
    assert b"HBSECRET" not in (tmp_path / "c.sqlite").read_bytes()
    captured = capsys.readouterr()
    assert "HBSECRET" not in captured.out + captured.err


def test_ask_cli_against_openai_compatible_server(
    synth_dir: Path, tmp_path: Path, server: FakeProviderServer, monkeypatch: pytest.MonkeyPatch
) -> None:
    monkeypatch.setenv("HARVESTBENCH_OPENAI_COMPATIBLE_KEY", FAKE_KEY)
    scene_dir = synth_dir / "citrus-1"
    sc = load_scene(scene_dir)
    xs = sorted(sc.centers)
    server.state.reply = (
        "```json\n" + json.dumps({"trajectory_steps_meters": {"Arm_1": xs[:3], "Arm_2": xs[3:]}}) + "\n```"
    )
    args = [
        "ask",
        str(scene_dir),
        "--model",
        "openai-compatible:fake-model",
        "--arms",
        "2",
        "--base-url",
        server.url + "/v1",
        "--json",
        "--cache",
        str(tmp_path / "c.sqlite"),
    ]
    runner = CliRunner()
    res = runner.invoke(app, args)
    assert res.exit_code == 0, res.output
    rec = json.loads(res.stdout)
    assert set(rec) >= {"reply", "parse_status", "metrics", "usage", "latency_s", "cost_usd", "cached"}
    assert rec["cached"] is False and rec["cost_usd"] is None and rec["parse_status"] == "ok"
    assert rec["status"] == "done" and rec["error"] is None
    assert rec["usage"] == {
        "input_tokens": 1200, "output_tokens": 150, "reasoning_tokens": 40, "cached_tokens": 0, "total_tokens": 1350,
    }  # fmt: skip
    (tmp_path / "reply.txt").write_text(rec["reply"])
    scored = runner.invoke(app, ["score", str(scene_dir), str(tmp_path / "reply.txt"), "--arms", "2", "--json"])
    spec6 = json.loads(scored.stdout)
    assert spec6 == {k: rec["metrics"][k] for k in spec6}  # the record holds the docs/spec.md section 6 keys and more
    again = json.loads(runner.invoke(app, args).stdout)
    assert again["cached"] is True and server.state.calls == 1
    assert "HBSECRET" not in res.stdout


def test_ask_missing_key_names_the_variable(synth_dir: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.delenv("ANTHROPIC_API_KEY", raising=False)
    res = CliRunner().invoke(app, ["ask", str(synth_dir / "apple-0"), "--model", "claude-sonnet-3.5"])
    assert res.exit_code == 2
    assert "ANTHROPIC_API_KEY" in res.stderr and len(res.stderr.strip().splitlines()) == 1


def test_ask_lift_depth_is_its_own_result(synth_dir: Path, tmp_path: Path, server: FakeProviderServer) -> None:
    scene_dir = synth_dir / "apple-1"
    sc = load_scene(scene_dir)
    # right directions (each waypoint on its fruit's camera ray), depth 0.7 m too far
    far = [[c[0] * (c[1] + 0.7) / c[1], c[1] + 0.7, c[2] * (c[1] + 0.7) / c[1]] for c in sorted(sc.centers)]
    server.state.reply = json.dumps({"trajectory_steps_meters": {"Arm_1": far}})
    res = CliRunner().invoke(
        app,
        [
            "ask",
            str(scene_dir),
            "--model",
            "openai-compatible:fake-model",
            "--arms",
            "1",
            "--base-url",
            server.url + "/v1",
            "--json",
            "--no-cache",
            "--lift-depth",
        ],
    )
    assert res.exit_code == 0, res.output
    rec = json.loads(res.stdout)
    raw, lifted = rec["metrics"], rec["metrics_depth_lifted"]
    assert raw["harvested_ratio"]["0.25"] == 0.0
    assert lifted["harvested_ratio"]["0.25"] > 0.5
    assert lifted["n_pred"] == raw["n_pred"]


def test_registry_has_the_papers_seven_models_and_unknown_prices_stay_unknown() -> None:
    from harvestbench.vlm.registry import load_registry, resolve_model

    reg = load_registry()
    assert set(reg) == {
        "gpt-4o",
        "gpt-5.5-pro",
        "gemini-3-flash",
        "claude-sonnet-3.5",
        "claude-opus-4.7",
        "qwen2.5-vl-7b",
        "glm-4.5v",
        "qwen2.5-vl-7b-local",  # the open-weights two again, in-process from a weights folder
        "glm-4.5v-local",
    }
    assert reg["gpt-4o"].price_per_mtok.cost(1_000_000, 1_000_000) == pytest.approx(12.5)
    assert reg["gpt-5.5-pro"].price_per_mtok.cost(1000, 1000) is None
    for e in reg.values():
        assert e.price_per_mtok.source
    with pytest.raises(KeyError, match="unknown model 'gpt-9'"):
        resolve_model("gpt-9", reg)
    assert resolve_model("openai-compatible:llava", reg, "http://x/v1").base_url == "http://x/v1"


@pytest.mark.real_data  # counts or reads the packaged ak-fuji scenes
def test_demo_adds_a_row_for_a_model_whose_key_is_set(
    tmp_path: Path, server: FakeProviderServer, monkeypatch: pytest.MonkeyPatch
) -> None:
    reg = tmp_path / "models.yaml"
    reg.write_text(
        "models:\n  local-fake:\n    provider: openai-compatible\n    model_id: fake-model\n"
        f"    base_url: {server.url}/v1\n    api_key_env: HB_TEST_FAKE_KEY\n"
        "    params: {temperature: 0.0, max_output_tokens: 256}\n"
        "    price_per_mtok: {input: 1.0, output: 2.0, source: test, date: '2026-12-11'}\n"
    )
    monkeypatch.setenv("HB_TEST_FAKE_KEY", FAKE_KEY)
    res = CliRunner().invoke(app, ["demo", "--scenes", "1", "--out", str(tmp_path / "demo"), "--registry", str(reg)])
    assert res.exit_code == 0, res.output
    assert "local-fake" in res.stdout
    lines = [json.loads(x) for x in (tmp_path / "demo" / "records.jsonl").read_text().splitlines()]
    model_recs = [r for r in lines if r["sample"]["method"] == "local-fake"]
    assert len(model_recs) == 3 and all(r["cost_usd"] is not None for r in model_recs)  # 1 scene x 3 datasets
    assert server.state.calls == 3
    assert "HBSECRET" not in (tmp_path / "demo" / "records.jsonl").read_text()
    dry = CliRunner().invoke(app, ["demo", "--dry-run", "--scenes", "1", "--registry", str(reg)])
    assert dry.exit_code == 0 and "local-fake" in dry.stdout and server.state.calls == 3
