"""Every kind of malformed scene folder through every command that loads a scene: exit 2, one
clear message naming the file and the field, never a traceback."""

from __future__ import annotations

import json
from pathlib import Path

import pytest
from typer.testing import CliRunner

from broken_scenes import BROKEN_SCENES, Broken, make_broken
from harvestbench.cli import app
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
