"""Bounded memory on any scene (issue 23): a pixel budget read from the file header before any
pixel is decoded, and a fruit budget checked at load; both refused with a SceneError (an `input`
error record in a run) and a small peak RSS."""

from __future__ import annotations

import json
import os
import shutil
import struct
import subprocess
import sys
import zlib
from pathlib import Path

import cv2
import numpy as np
import pytest
from PIL import Image

from harvestbench.scene import SceneError, load_scene
from harvestbench.scene_files import check_file, read_rgb

BIG = 30000
CAM = {"fx": 600.0, "fy": 600.0, "cx": 320.0, "cy": 240.0, "width": 640, "height": 480}


def _chunk(kind: bytes, body: bytes) -> bytes:
    return struct.pack(">I", len(body)) + kind + body + struct.pack(">I", zlib.crc32(kind + body))


def _black_png(path: Path, w: int, h: int) -> None:
    """A valid w x h 8-bit RGB PNG, all black, written without holding its pixels: the zlib
    stream repeats one independently compressed block (Z_FULL_FLUSH resets the compressor)."""
    raw = h * (1 + 3 * w)  # a filter byte and the row's bytes, all zero
    chunk = 1 << 22
    comp = zlib.compressobj(9, zlib.DEFLATED, -15)
    block = comp.compress(bytes(chunk)) + comp.flush(zlib.Z_FULL_FLUSH)
    whole, rest = divmod(raw, chunk)
    tail = zlib.compressobj(9, zlib.DEFLATED, -15)
    end = tail.compress(bytes(rest)) + tail.flush(zlib.Z_FINISH)
    adler = ((raw % 65521) << 16) | 1  # the Adler-32 of `raw` zero bytes
    data = b"\x78\xda" + block * whole + end + struct.pack(">I", adler)
    ihdr = struct.pack(">IIBBBBB", w, h, 8, 2, 0, 0, 0)
    path.write_bytes(b"\x89PNG\r\n\x1a\n" + _chunk(b"IHDR", ihdr) + _chunk(b"IDAT", data) + _chunk(b"IEND", b""))


def _scene(root: Path, fruits: int = 3, side: tuple[int, int] = (640, 480), camera: dict | None = None) -> Path:
    root.mkdir(parents=True, exist_ok=True)
    w, h = side
    if w * h > 1e6:
        _black_png(root / "rgb.png", w, h)
    else:
        cv2.imwrite(str(root / "rgb.png"), np.zeros((h, w, 3), np.uint8))
    cam = camera or {**CAM, "width": w, "height": h, "cx": w / 2, "cy": h / 2}
    items = [{"id": f"f{i}", "center": [0.001 * (i % 200) - 0.1, 1.0 + 0.001 * (i // 200), 0.0]} for i in range(fruits)]
    meta = {"schema": "harvestbench.scene/1", "id": root.name, "crop": "apple", "depth": None, "camera": cam,
            "fruits": items}  # fmt: skip
    (root / "scene.json").write_text(json.dumps(meta))
    return root


@pytest.fixture(scope="module")
def big_scene(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """The issue's 30000 x 30000 image set: a 2.7 MB PNG and a camera to match."""
    return _scene(tmp_path_factory.mktemp("big") / "big", side=(BIG, BIG))


@pytest.fixture()
def no_decoder(monkeypatch: pytest.MonkeyPatch) -> None:
    """Any attempt to decode pixels fails the test (OpenCV and Pillow)."""

    def refuse(*_: object, **__: object) -> None:
        raise AssertionError("a decoder was called")

    monkeypatch.setattr(cv2, "imdecode", refuse)
    monkeypatch.setattr(cv2, "imread", refuse)
    monkeypatch.setattr(Image.Image, "load", refuse)


def test_a_30000_square_image_is_refused_from_its_header(big_scene: Path, no_decoder: None) -> None:
    assert 2e6 < (big_scene / "rgb.png").stat().st_size < 4e6
    with pytest.raises(SceneError, match=r"900\.0 megapixels is past the pixel budget of 50 megapixels"):
        load_scene(big_scene)
    lying = _scene(big_scene.parent / "lying", camera=CAM)  # a camera of 640x480, the 30000 x 30000 file
    shutil.copyfile(big_scene / "rgb.png", lying / "rgb.png")
    scene = load_scene(lying, check_files=False)
    for check in (lambda: check_file(big_scene / "rgb.png", "image"), scene.rgb, scene.check_images):
        with pytest.raises(
            SceneError, match=r"rgb\.png \(scene\.json field 'image'\): image of 30000x30000 = 900\.0 mega"
        ):
            check()
    with pytest.raises(SceneError, match="past the pixel budget"):
        read_rgb(big_scene / "rgb.png")  # an importer's source image


def test_the_pixel_budget_is_configurable(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    folder = _scene(tmp_path / "s", side=(1200, 1000))
    monkeypatch.setenv("HARVESTBENCH_MAX_MEGAPIXELS", "1")
    with pytest.raises(SceneError, match=r"1\.2 megapixels is past the pixel budget of 1 megapixels"):
        load_scene(folder)
    monkeypatch.setenv("HARVESTBENCH_MAX_MEGAPIXELS", "1.2")
    rgb = load_scene(folder).rgb()  # also shows the test's PNG writer (as for the 30000 x 30000 file) is a real PNG
    assert rgb.shape == (1000, 1200, 3) and not rgb.any()
    monkeypatch.setenv("HARVESTBENCH_MAX_MEGAPIXELS", "lots")
    with pytest.raises(ValueError, match="HARVESTBENCH_MAX_MEGAPIXELS must be a positive number"):
        load_scene(folder)


def test_a_scene_of_20000_fruit_is_refused_at_load(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    with pytest.raises(SceneError, match="fruits: 20000 entries are past the fruit budget of 2000"):
        load_scene(_scene(tmp_path / "many", fruits=20000))
    assert len(load_scene(_scene(tmp_path / "most", fruits=2000)).fruits) == 2000
    monkeypatch.setenv("HARVESTBENCH_MAX_FRUIT", "20000")
    assert len(load_scene(tmp_path / "many").fruits) == 20000


PEAK = """import resource, subprocess, sys
res = subprocess.run([sys.executable, "-m", "harvestbench.cli", *sys.argv[1:]], capture_output=True, text=True)
print(res.returncode, resource.getrusage(resource.RUSAGE_CHILDREN).ru_maxrss // 1024)
print(res.stderr)
"""


def _peak(*args: str) -> tuple[int, int, str]:
    """Exit status, peak RSS (MB) and stderr of one harvestbench command in a fresh process."""
    env = {k: v for k, v in os.environ.items() if not k.startswith("HARVESTBENCH_MAX_")}
    out = subprocess.run([sys.executable, "-c", PEAK, *args], capture_output=True, text=True, timeout=300, env=env)
    first, _, err = out.stdout.partition("\n")
    code, mb = first.split()
    return int(code), int(mb), err


def test_plan_and_prompt_refuse_both_past_the_budget_within_300_mb(big_scene: Path, tmp_path: Path) -> None:
    many = _scene(tmp_path / "many", fruits=20000)
    for args in (("plan", str(big_scene)), ("prompt", str(big_scene)), ("plan", str(many)), ("prompt", str(many))):
        code, mb, err = _peak(*args)
        assert code == 2 and "budget" in err, (args, code, err)
        assert mb < 300, (args, mb)
        print(args[0], Path(args[1]).name, f"{mb} MB")


def test_a_run_records_a_scene_past_a_budget_as_an_input_error(tmp_path: Path, synth_dir: Path) -> None:
    data = tmp_path / "data"
    _scene(data / "many", fruits=2001)
    cfg = tmp_path / "run.yaml"
    cfg.write_text(json.dumps({"name": "b", "datasets": [str(data)], "planners": ["greedy"], "models": [],
                               "arms": [2], "figures": []}))  # fmt: skip
    from recs import read_records

    res = subprocess.run([sys.executable, "-m", "harvestbench.cli", "run", str(cfg), "--out", str(tmp_path / "run")],
                         capture_output=True, text=True, timeout=300)  # fmt: skip
    (rec,) = read_records(tmp_path / "run")
    assert rec["status"] == "error" and rec["error_kind"] == "input", (rec, res.stderr)
    assert "past the fruit budget of 2000" in rec["error"]
