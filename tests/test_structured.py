"""Structured outputs (`response_format: json_schema`): the plan schema, the request body each
provider's official SDK sends (asserted on the loopback server), a tool-use / schema reply parsed
and scored like a free reply, a refused schema as a `client` error, the sample identity, and an
ablation-style run that compares `free` with `json_schema` in one run."""

from __future__ import annotations

import asyncio
import hashlib
import json
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import pytest
from typer.testing import CliRunner

from fake_providers import FakeProviderServer
from harvestbench.cli import app
from harvestbench.data.samples import Sample, samples_of
from harvestbench.experiments.config import RunConfig
from harvestbench.experiments.work import outcome_record
from harvestbench.records import RobotParams
from harvestbench.scene import Scene, load_scene
from harvestbench.vlm.plan_schema import SCHEMA_NAME, plan_schema
from harvestbench.vlm.prompt import PromptSpec
from harvestbench.vlm.providers import make_provider
from harvestbench.vlm.query import Outcome, Querier, RetryPolicy
from harvestbench.vlm.registry import ModelEntry
from harvestbench.vlm.route import build_request
from loopback import loopback_registry, plan_reply
from recs import read_records

FAKE_KEY = "sk-test-HBSECRET0123456789"
WIRES = ["openai", "openai-compatible", "anthropic", "gemini"]
REPLY = json.dumps({
    "workspace_metadata": {"detected_width_m": 1.0, "num_arms": 2},
    "picking_order": {"Arm_1": ["apple_1"], "Arm_2": []},
    "trajectory_steps_meters": {"Arm_1": [[-0.2, 2.9, 0.0]], "Arm_2": [[0.3, 3.0, 0.1]]},
    "reasoning": "two arms",
})  # fmt: skip
runner = CliRunner()


@pytest.fixture()
def server() -> Iterator[FakeProviderServer]:
    with FakeProviderServer() as srv:
        yield srv


@pytest.fixture(scope="module")
def scene(synth_dir: Path) -> Scene:
    return load_scene(synth_dir / "apple-1")


def _entry(wire: str, srv: FakeProviderServer) -> ModelEntry:
    base = srv.url + "/v1" if wire.startswith("openai") else srv.url
    return ModelEntry(name=f"fake-{wire}", provider=wire, model_id="fake-model", base_url=base,
                      params={"temperature": 0.0, "max_output_tokens": 512})  # fmt: skip


def _call(wire: str, srv: FakeProviderServer, scene: Scene, form: str, script: list[str]) -> tuple[Outcome, Any]:
    entry = _entry(wire, srv)
    provider = make_provider(entry, api_key=FAKE_KEY, timeout_s=5.0)
    request = build_request(scene, entry, PromptSpec(scene.crop, 2), provider.limits, 5.0, 0, form)
    srv.state.expect_text, srv.state.expect_model = request.text, "fake-model"
    srv.state.script.extend(script)

    async def go() -> Outcome:
        try:
            return await Querier(None, RetryPolicy(max_attempts=3, base_s=0.01)).ask(provider, request)
        finally:
            await provider.aclose()

    return asyncio.run(go()), request


def _objects(schema: dict[str, Any]) -> Iterator[dict[str, Any]]:
    if schema.get("type") == "object":
        yield schema
        for sub in schema["properties"].values():
            yield from _objects(sub)
    if schema.get("type") == "array":
        yield from _objects(schema["items"])


@pytest.mark.parametrize("arms", [1, 3, 7])
def test_the_plan_schema_spells_out_every_arm_for_strict_mode(arms: int) -> None:
    schema = plan_schema(arms)
    names = [f"Arm_{k}" for k in range(1, arms + 1)]
    for part in ("picking_order", "trajectory_steps_meters"):
        assert list(schema["properties"][part]["properties"]) == names
    waypoint = schema["properties"]["trajectory_steps_meters"]["properties"][f"Arm_{arms}"]["items"]
    assert waypoint == {"type": "array", "items": {"type": "number"}, "minItems": 3, "maxItems": 3}
    objects = list(_objects(schema))
    assert len(objects) == 4  # the plan, its metadata and the two per-arm objects
    for obj in objects:  # OpenAI strict mode: every property required, no other property allowed
        assert obj["additionalProperties"] is False and sorted(obj["required"]) == sorted(obj["properties"])
    plan_schema(arms)["properties"].clear()
    assert plan_schema(arms) == schema  # each caller gets its own copy
    with pytest.raises(ValueError):
        plan_schema(0)


def _sent_schema(wire: str, body: dict[str, Any]) -> Any:
    """The schema the SDK put on the wire, in that provider's field."""
    if wire.startswith("openai"):
        fmt = body["response_format"]
        assert fmt["type"] == "json_schema" and fmt["json_schema"]["name"] == SCHEMA_NAME
        assert fmt["json_schema"]["strict"] is True
        return fmt["json_schema"]["schema"]
    if wire == "anthropic":
        assert body["tool_choice"] == {"type": "tool", "name": SCHEMA_NAME}
        assert [t["name"] for t in body["tools"]] == [SCHEMA_NAME]
        return body["tools"][0]["input_schema"]
    config = body["generationConfig"]
    assert config["responseMimeType"] == "application/json"
    return config["responseJsonSchema"]


@pytest.mark.parametrize("wire", WIRES)
def test_json_schema_request_body_and_reply_scored_like_a_free_one(
    wire: str, server: FakeProviderServer, scene: Scene
) -> None:
    server.state.reply = REPLY
    out, request = _call(wire, server, scene, "json_schema", ["ok"])
    seen = server.state.seen[0]
    assert seen.problems == [] and out.ok and out.attempts == 1
    assert _sent_schema(wire, seen.body) == plan_schema(2)
    assert out.reply is not None and json.loads(out.reply.text) == json.loads(REPLY)  # the tool input as JSON text
    sample = Sample.of("t", str(scene.root), scene.id, "5-10", f"fake-{wire}", "model", "V1", "none", "none", 2, 0,
                       response_format="json_schema")  # fmt: skip
    rec = outcome_record(sample, scene, _entry(wire, server), out, request, RobotParams()).to_json()
    assert rec["status"] == "done" and rec["parse_status"] == "ok" and rec["sample"]["response_format"] == "json_schema"
    assert json.loads(rec["reply"]) == json.loads(REPLY) and rec["metrics"]["n_pred"] == 2
    free, free_request = _call(wire, server, scene, "free", ["ok"])  # the same reply, asked for freely
    body = server.state.seen[1].body
    assert not {"response_format", "tools", "tool_choice"} & set(body)
    assert "responseJsonSchema" not in body.get("generationConfig", {})
    free_rec = outcome_record(sample.model_copy(update={"response_format": "free"}), scene, _entry(wire, server),
                              free, free_request, RobotParams()).to_json()  # fmt: skip
    assert free_rec["metrics"] == rec["metrics"] and free_rec["plan"] == rec["plan"]
    assert free_request.cache_key != request.cache_key


@pytest.mark.parametrize("wire", WIRES)
def test_a_refused_schema_is_a_client_error_naming_the_reason(
    wire: str, server: FakeProviderServer, scene: Scene
) -> None:
    out, _ = _call(wire, server, scene, "json_schema", ["schema_reject"])
    assert not out.ok and out.error_kind == "client" and out.attempts == 1  # not retried
    assert out.error is not None and "response_format json_schema" in out.error
    assert "Invalid schema for response_format" in out.error  # the provider's own reason
    assert "HBSECRET" not in out.error


def test_free_keys_stay_as_they_were_and_json_schema_is_its_own_sample() -> None:
    fields = ("t", "/x", "apple-1", "5-10", "m", "model", "V1", "none", "none", 3, 0)
    before = hashlib.sha256(json.dumps(["t", "apple-1", "m", "V1", "none", "none", 3, 0]).encode()).hexdigest()[:20]
    assert Sample.of(*fields).key == before  # type: ignore[arg-type]
    assert Sample.of(*fields, response_format="free").key == before  # type: ignore[arg-type]
    assert Sample.of(*fields, response_format="json_schema").key != before  # type: ignore[arg-type]
    planner = Sample.of("t", "/x", "apple-1", "5-10", "optimal", "planner", "-", "-", "-", 3, 0, response_format="-")
    assert (
        planner.key
        == hashlib.sha256(json.dumps(["t", "apple-1", "optimal", "-", "-", "-", 3, 0]).encode()).hexdigest()[:20]
    )
    old = {k: v for k, v in Sample.of(*fields).to_json().items() if k != "response_format"}  # type: ignore[arg-type]
    assert Sample.model_validate(old).response_format == "free"  # a record written before the field


def test_axis_beats_config_beats_entry(synth_dir: Path) -> None:
    base = {"name": "t", "datasets": [str(synth_dir)], "limit": 1, "models": ["a", "b"]}
    entry = {"a": "json_schema", "b": "free"}

    def formats(**extra: object) -> dict[str, list[str]]:
        out: dict[str, list[str]] = {}
        for s in samples_of(RunConfig.model_validate({**base, **extra}), ["a", "b"], entry):
            out.setdefault(s.method, []).append(s.response_format)
        return out

    assert formats() == {"a": ["json_schema"], "b": ["free"]}
    assert formats(response_format="free") == {"a": ["free"], "b": ["free"]}
    both = ["free", "json_schema"]
    assert formats(response_format="free", response_formats=both) == {"a": both, "b": both}
    with pytest.raises(ValueError, match="listed more than once"):
        RunConfig.model_validate({**base, "response_formats": ["free", "free"]})


def test_ablation_style_run_compares_free_with_json_schema(
    tmp_path: Path, synth_dir: Path, server: FakeProviderServer, monkeypatch: pytest.MonkeyPatch
) -> None:
    server.state.reply = plan_reply(2)
    monkeypatch.setenv("HB_TEST_FAKE_KEY", FAKE_KEY)
    reg = loopback_registry(tmp_path, server.url)
    cfg = {"name": "ab", "datasets": [str(synth_dir)], "limit": 2, "planners": ["zone"], "models": ["local-fake"],
           "variants": ["V1", "V4"], "response_formats": ["free", "json_schema"], "arms": [2],
           "group_by": ["method", "variant", "dataset"], "figures": ["harvested_vs_delta"]}  # fmt: skip
    path = tmp_path / "ab.yaml"
    path.write_text(json.dumps(cfg))
    run_dir = tmp_path / "run"
    res = runner.invoke(app, ["run", str(path), "--out", str(run_dir), "--registry", str(reg), "--no-cache"])
    assert res.exit_code == 0, res.output
    recs = read_records(run_dir)
    models = [r for r in recs if r["sample"]["kind"] == "model"]
    assert len(models) == 2 * 2 * 2 and all(r["status"] == "done" for r in models)
    assert sorted({r["sample"]["response_format"] for r in models}) == ["free", "json_schema"]
    assert {r["sample"]["response_format"] for r in recs if r["sample"]["kind"] == "planner"} == {"-"}
    bodies = [s.body for s in server.state.seen]
    assert sum("response_format" in b for b in bodies) == 4 and len(bodies) == 8  # one call per sample
    table = (run_dir / "tables" / "main.md").read_text()
    assert "| Response format |" in table.splitlines()[0]
    rows = [line for line in table.splitlines() if line.startswith("| local-fake")]
    assert len(rows) == 2 * 2 and sum("| json_schema |" in r for r in rows) == 2  # format x variant (one crop)
    res = runner.invoke(app, ["run", str(path), "--out", str(run_dir), "--registry", str(reg), "--no-cache"])
    assert res.exit_code == 0 and len(server.state.seen) == 8  # resumed: nothing asked again
