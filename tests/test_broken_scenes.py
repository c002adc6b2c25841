"""Every kind of malformed scene folder through every command that loads a scene: exit 2, one
clear message naming the file and the field, never a traceback."""

from __future__ import annotations

import json
import shutil
from collections.abc import Iterator
from pathlib import Path

import pytest
import yaml
from typer.testing import CliRunner

from broken_scenes import BROKEN_SCENES, Broken, make_broken
from fake_providers import FakeProviderServer
from harvestbench.cli import app
from harvestbench.records import read_records
from harvestbench.scene import SceneError, load_scene

REPLY = json.dumps({"trajectory_steps_meters": {"Arm_1": [[0.0, 3.0, 0.0]], "Arm_2": [], "Arm_3": []}})


def _commands(folder: Path, tmp: Path) -> dict[str, list[str]]:
    reply = tmp / "reply.txt"
    reply.write_text(REPLY, encoding="utf-8")
    return {
        "score": ["score", str(folder), str(reply), "--arms", "3", "--json"],
        "plan": ["plan", str(folder), "--planner", "xzone-bottom-up", "--out", str(tmp / "plan.json")],
        "prompt": ["prompt", str(folder), "--depth", "image", "--save-images", str(tmp / "images")],
        "perceive": ["perceive", str(folder), "--json"],
    }


def test_there_are_at_least_40_kinds() -> None:
    names = [name for name, _ in BROKEN_SCENES]
    assert len(names) >= 40 and len(set(names)) == len(names)


def test_the_good_scene_passes_every_command(synth_dir: Path, tmp_path: Path) -> None:
    runner = CliRunner()
    for name, args in _commands(synth_dir / "apple-1", tmp_path).items():
        res = runner.invoke(app, args)
        assert res.exit_code == 0, (name, res.output)


@pytest.mark.parametrize(("name", "kind"), BROKEN_SCENES, ids=[n for n, _ in BROKEN_SCENES])
def test_broken_scene_is_exit_2_naming_file_and_field(name: str, kind: Broken, synth_dir: Path, tmp_path: Path) -> None:
    folder = make_broken(synth_dir / "apple-1", tmp_path / "scene", kind)
    runner = CliRunner()
    for command, args in _commands(folder, tmp_path).items():
        res = runner.invoke(app, args)
        out = res.output
        assert isinstance(res.exception, SystemExit), (command, res.exception)
        assert res.exit_code == 2, (command, out)
        assert "Traceback" not in out, (command, out)
        assert out.startswith("error: ") and kind.file in out and kind.field in out, (command, out)
        assert "{" not in out.splitlines()[0][:7]  # the error, not a JSON object or a prompt, comes out
    # The library says the same, as a SceneError, from loading plus decoding.
    with pytest.raises(SceneError) as info:
        load_scene(folder).check_images()
    assert kind.file in str(info.value) and kind.field in str(info.value)


@pytest.fixture(scope="module")
def fake_server() -> Iterator[FakeProviderServer]:
    with FakeProviderServer() as srv:
        srv.state.check = False
        srv.state.reply = REPLY
        yield srv


@pytest.mark.parametrize(("name", "kind"), BROKEN_SCENES, ids=[n for n, _ in BROKEN_SCENES])
def test_broken_scene_through_ask_and_run(
    name: str, kind: Broken, synth_dir: Path, tmp_path: Path, fake_server: FakeProviderServer
) -> None:
    """`ask` refuses before calling (exit 2, file and field named); inside `run` the broken scene's
    samples that read the broken file are error records naming it, and the good scene's complete."""
    data = tmp_path / "data"
    shutil.copytree(synth_dir / "apple-0", data / "good")
    folder = make_broken(synth_dir / "apple-1", data / "broken", kind)
    runner = CliRunner()
    calls = fake_server.state.calls
    url = fake_server.url + "/v1"
    res = runner.invoke(app, ["ask", str(folder), "--model", "openai-compatible:m", "--base-url", url, "--no-cache"])
    assert res.exit_code == 2 and "Traceback" not in res.output, res.output
    assert res.output.startswith("error: ") and kind.file in res.output and kind.field in res.output, res.output
    assert fake_server.state.calls == calls  # nothing was sent
    cfg = tmp_path / "c.yaml"
    cfg.write_text(yaml.safe_dump({"name": "b", "datasets": [str(data)], "planners": ["zone"], "depth": ["image"],
                                   "models": ["openai-compatible:m"], "base_url": url, "figures": [],
                                   "max_attempts": 1}))  # fmt: skip
    res = runner.invoke(app, ["run", str(cfg), "--out", str(tmp_path / "run"), "--no-cache"])
    assert res.exception is None or isinstance(res.exception, SystemExit), res.exception
    assert "Traceback" not in res.output
    recs = {(r.sample.scene, r.sample.kind): r for r in read_records(tmp_path / "run")}
    good = [r for (scene, _), r in recs.items() if scene == "apple-0"]
    assert len(good) == 2 and all(r.status == "done" for r in good)
    bad = [r for (scene, _), r in recs.items() if scene != "apple-0"]
    if name == "scene-json-missing":  # not a scene folder at all: named, not run
        assert not bad and "not scene folders (no scene.json): broken" in res.output
        return
    assert len(bad) == 2
    model = next(r for r in bad if r.sample.kind == "model")
    if kind.file != "masks.png":  # the model sample reads scene.json, the image and the depth image
        assert model.status == "error" and model.error_kind == "input", model
        assert kind.file in (model.error or "") and kind.field in (model.error or ""), model.error
    assert res.exit_code == (3 if any(r.status == "error" for r in bad) else 0), res.output
