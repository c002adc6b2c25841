import json
import math
import shutil
from pathlib import Path

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

from harvestbench.scene import Camera, SceneError, load_scene, save_scene


def _copy(src: Path, tmp_path: Path) -> Path:
    dst = tmp_path / "scene"
    shutil.copytree(src, dst)
    return dst


def _edit(folder: Path, **changes: object) -> None:
    meta = json.loads((folder / "scene.json").read_text())
    meta.update(changes)
    (folder / "scene.json").write_text(json.dumps(meta))


def test_round_trip(synth_dir: Path, tmp_path: Path) -> None:
    scene = load_scene(synth_dir / "apple-1")
    rgb, depth, masks = scene.rgb(), scene.depth_m(), scene.instance_masks()
    assert rgb.shape == (480, 640, 3) and rgb.dtype == np.uint8
    assert depth is not None and masks is not None
    out = save_scene(scene, tmp_path / "copy", rgb, depth, masks)
    again = load_scene(out)
    assert again.to_json() == scene.to_json()
    assert np.array_equal(again.rgb(), rgb)
    d2 = again.depth_m()
    assert d2 is not None
    assert np.array_equal(np.isnan(d2), np.isnan(depth))
    assert np.nanmax(np.abs(d2 - depth)) < 1e-6  # both quantised to millimetres


def test_missing_scene_json(tmp_path: Path) -> None:
    with pytest.raises(SceneError, match=r"scene\.json: file not found"):
        load_scene(tmp_path)


def test_missing_image_names_field(synth_dir: Path, tmp_path: Path) -> None:
    folder = _copy(synth_dir / "apple-0", tmp_path)
    (folder / "rgb.png").unlink()
    with pytest.raises(SceneError, match=r"rgb\.png \(scene\.json field 'image'\): file not found"):
        load_scene(folder)


def test_wrong_image_size(synth_dir: Path, tmp_path: Path) -> None:
    folder = _copy(synth_dir / "apple-0", tmp_path)
    import cv2

    cv2.imwrite(str(folder / "depth.png"), np.zeros((100, 120), np.uint16))
    with pytest.raises(SceneError, match=r"depth\.png \(scene\.json field 'depth'\): size 120x100 does not match"):
        load_scene(folder)


def test_intrinsics_that_do_not_match(synth_dir: Path, tmp_path: Path) -> None:
    folder = _copy(synth_dir / "apple-0", tmp_path)
    meta = json.loads((folder / "scene.json").read_text())
    meta["camera"]["width"] = 1280
    meta["camera"]["cx"] = 640.0
    (folder / "scene.json").write_text(json.dumps(meta))
    with pytest.raises(SceneError, match=r"rgb\.png \(scene\.json field 'image'\): size 640x480 does not match camera"):
        load_scene(folder)
    meta["camera"]["width"] = 640
    meta["camera"]["cx"] = 900.0
    (folder / "scene.json").write_text(json.dumps(meta))
    with pytest.raises(SceneError, match=r"camera\.cx/cy"):
        load_scene(folder)


def test_non_finite_centre(synth_dir: Path, tmp_path: Path) -> None:
    folder = _copy(synth_dir / "apple-0", tmp_path)
    text = (folder / "scene.json").read_text()
    meta = json.loads(text)
    meta["fruits"][1]["center"] = [0.1, float("nan"), 0.2]
    (folder / "scene.json").write_text(json.dumps(meta))  # json writes NaN
    with pytest.raises(SceneError, match=r"fruits\[1\]\.center\[1\]: Input should be a finite number"):
        load_scene(folder)


def test_unknown_schema(synth_dir: Path, tmp_path: Path) -> None:
    folder = _copy(synth_dir / "apple-0", tmp_path)
    _edit(folder, schema="harvestbench.scene/9")
    with pytest.raises(SceneError, match=r"schema: unknown schema 'harvestbench\.scene/9'"):
        load_scene(folder)


def test_broken_json_and_bad_fields(synth_dir: Path, tmp_path: Path) -> None:
    folder = _copy(synth_dir / "apple-0", tmp_path)
    (folder / "scene.json").write_text('{"schema": "harvestbench.scene/1",')
    with pytest.raises(SceneError, match="invalid JSON at line 1"):
        load_scene(folder)
    shutil.rmtree(folder)
    folder = _copy(synth_dir / "apple-0", tmp_path)
    _edit(folder, fruits=[])
    with pytest.raises(SceneError, match="fruits"):
        load_scene(folder)
    _edit(folder, fruits=[{"id": "a", "center": [0, 3, 0], "bbox": [10, 10, 5, 20]}])
    with pytest.raises(SceneError, match=r"fruits\[0\]\.bbox"):
        load_scene(folder)


def test_corrupt_image(synth_dir: Path, tmp_path: Path) -> None:
    folder = _copy(synth_dir / "apple-0", tmp_path)
    (folder / "rgb.png").write_bytes(b"\x89PNG\r\n\x1a\n garbage")
    with pytest.raises(SceneError, match=r"rgb\.png \(scene\.json field 'image'\): corrupt PNG"):
        load_scene(folder)


def test_depth_npy_accepted(synth_dir: Path, tmp_path: Path) -> None:
    folder = _copy(synth_dir / "apple-0", tmp_path)
    depth = load_scene(folder).depth_m()
    assert depth is not None
    np.save(folder / "depth.npy", np.nan_to_num(depth, nan=0.0))
    _edit(folder, depth="depth.npy")
    d = load_scene(folder).depth_m()
    assert d is not None
    assert np.array_equal(np.isnan(d), np.isnan(depth))


CAM = Camera(fx=600.0, fy=610.0, cx=320.0, cy=240.0, width=640, height=480)


@given(
    st.floats(-2000, 2000, allow_nan=False),
    st.floats(-2000, 2000, allow_nan=False),
    st.floats(0.06, 100.0, allow_nan=False),
)
def test_projection_and_back_projection_are_inverse(u: float, v: float, d: float) -> None:
    p = CAM.back_project(u, v, d)
    assert p[1] == d
    uv = CAM.project(p)
    assert uv is not None
    assert uv[0] == pytest.approx(u, abs=1e-6) and uv[1] == pytest.approx(v, abs=1e-6)


@given(st.floats(-5, 5), st.floats(0.051, 50), st.floats(-5, 5))
def test_back_projection_of_projection(x: float, y: float, z: float) -> None:
    uv = CAM.project((x, y, z))
    assert uv is not None
    back = CAM.back_project(uv[0], uv[1], y)
    assert back == pytest.approx((x, y, z), abs=1e-9 * max(1.0, abs(x) + abs(z)) + 1e-9)


def test_points_near_or_behind_camera_do_not_project() -> None:
    assert CAM.project((0.0, 0.05, 0.0)) is None
    assert CAM.project((0.0, -1.0, 0.0)) is None
    assert CAM.project((0.1, 0.06, 0.0)) == pytest.approx((600 * 0.1 / 0.06 + 320, 240.0))
    assert not math.isnan(CAM.project((0.0, 1.0, 1.0))[1])  # type: ignore[index]


def test_header_problems_fail_at_load_and_pixel_problems_on_use(synth_dir: Path, tmp_path: Path) -> None:
    folder = _copy(synth_dir / "apple-0", tmp_path)
    depth = load_scene(folder).depth_m()
    assert depth is not None
    np.save(folder / "depth.npy", np.rint(np.nan_to_num(depth) * 1000).astype(np.int64))
    _edit(folder, depth="depth.npy")
    with pytest.raises(SceneError, match=r"depth\.npy \(scene\.json field 'depth'\): a \.npy depth must hold floating"):
        load_scene(folder)  # the header says int64: refused before any pixel is read
    np.save(folder / "depth.npy", np.nan_to_num(depth).astype(np.float64))
    assert load_scene(folder).depth_m() is not None  # float64 metres are fine
    png = folder / "rgb.png"
    png.write_bytes(png.read_bytes()[:5000])  # header intact
    scene = load_scene(folder)
    with pytest.raises(SceneError, match=r"rgb\.png \(scene\.json field 'image'\): truncated PNG"):
        scene.check_images()
    with pytest.raises(SceneError, match="truncated PNG"):
        scene.rgb()


def test_every_problem_gets_its_own_line(synth_dir: Path, tmp_path: Path) -> None:
    folder = _copy(synth_dir / "apple-0", tmp_path)
    meta = json.loads((folder / "scene.json").read_text())
    meta["image"] = "../x.png"
    meta["fruits"][0]["center"] = ["0.1", 3.0, 0.0]
    meta["fruits"][1]["center"] = [0.1, -3.0, 0.0]
    (folder / "scene.json").write_text(json.dumps(meta))
    with pytest.raises(SceneError) as info:
        load_scene(folder)
    assert len(info.value.problems) == 3
    assert all(p.startswith(str(folder / "scene.json")) for p in info.value.problems)
    assert [p.split(": ")[1] for p in info.value.problems] == ["image", "fruits[0].center[0]", "fruits[1].center"]


def test_importer_source_images_are_converted(tmp_path: Path) -> None:
    import cv2

    from harvestbench.scene import read_rgb

    cv2.imwrite(str(tmp_path / "grey.png"), np.full((4, 5), 7, np.uint8))
    assert read_rgb(tmp_path / "grey.png").shape == (4, 5, 3)
    with pytest.raises(SceneError, match=r"grey\.png \(scene\.json field 'image'\): must be an 8-bit RGB"):
        read_rgb(tmp_path / "grey.png", "image")
    (tmp_path / "bad.png").write_bytes(b"junk")
    with pytest.raises(SceneError, match=r"bad\.png: not a readable image"):
        read_rgb(tmp_path / "bad.png")
