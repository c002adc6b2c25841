from pathlib import Path

import numpy as np
import pytest

from harvestbench.data.suites import FRUIT_GROUPS, SUITES, ensure_suite, fruit_group, load_suite
from harvestbench.data.synth import SynthConfig, generate_scene
from harvestbench.scene import load_scene

SCENES = [f"{crop}-{i}" for crop in ("apple", "citrus") for i in range(3)]


@pytest.mark.parametrize("name", SCENES)
def test_ground_truth_consistent_with_images(synth_dir: Path, name: str) -> None:
    scene = load_scene(synth_dir / name)
    masks = scene.instance_masks()
    depth = scene.depth_m()
    assert masks is not None and depth is not None
    assert set(np.unique(masks)) - {0} == set(range(1, len(scene.fruits) + 1))
    for k, f in enumerate(scene.fruits, start=1):
        m = masks == k
        vs, us = np.nonzero(m)
        assert f.bbox == (us.min(), vs.min(), us.max(), vs.max())  # bbox = mask extent
        uv = scene.camera.project(f.center)
        assert uv is not None
        # the centre projects inside its (visible) bbox, allowing for a hidden centre by half a radius
        r_px = scene.camera.fx * f.diameter_m / 2 / f.center[1]
        assert f.bbox[0] - r_px <= uv[0] <= f.bbox[2] + 1 + r_px
        assert f.bbox[1] - r_px <= uv[1] <= f.bbox[3] + 1 + r_px
        vals = depth[m]
        vals = vals[np.isfinite(vals)]
        if vals.size >= 3:
            # the visible surface lies between the front of the sphere and its centre, plus noise
            med = float(np.median(vals))
            assert f.center[1] - f.diameter_m / 2 - 0.05 <= med <= f.center[1] + 0.05
        assert 2.5 <= f.center[1] <= 3.5
        assert 0.06 <= f.diameter_m <= 0.10
        assert f.visibility is not None and 0.1 <= f.visibility <= 1.0


def test_centres_project_inside_their_bbox_mostly(synth_dir: Path) -> None:
    inside = total = 0
    for name in SCENES:
        scene = load_scene(synth_dir / name)
        for f in scene.fruits:
            uv = scene.camera.project(f.center)
            assert uv is not None and f.bbox is not None
            total += 1
            inside += f.bbox[0] <= uv[0] <= f.bbox[2] + 1 and f.bbox[1] <= uv[1] <= f.bbox[3] + 1
    assert inside / total > 0.9


def test_deterministic_per_seed() -> None:
    cfg = SynthConfig(crop="citrus", fruits=(5, 10))
    a = generate_scene(cfg, 5, 2, "x")
    b = generate_scene(cfg, 5, 2, "x")
    c = generate_scene(cfg, 6, 2, "x")
    assert a[0] == b[0]
    assert np.array_equal(a[1], b[1]) and np.array_equal(a[3], b[3])
    assert np.array_equal(np.isnan(a[2]), np.isnan(b[2]))
    assert not np.array_equal(a[1], c[1])


def test_dense_scenes_show_occlusion(synth_dir: Path) -> None:
    vis = [f.visibility for name in ("apple-2", "citrus-2") for f in load_scene(synth_dir / name).fruits]
    assert min(v for v in vis if v is not None) < 0.6
    assert max(v for v in vis if v is not None) > 0.8


def test_fruit_count_groups(synth_dir: Path) -> None:
    for crop in ("apple", "citrus"):
        for i, (lo, hi) in enumerate(FRUIT_GROUPS):
            n = len(load_scene(synth_dir / f"{crop}-{i}").fruits)
            assert lo <= n <= hi
    assert [fruit_group(n) for n in (1, 4, 5, 10, 11)] == ["<5", "<5", "5-10", "5-10", ">10"]


def _hue_of_fruit(scene_dir: Path) -> tuple[np.ndarray, np.ndarray]:
    import cv2

    scene = load_scene(scene_dir)
    rgb = scene.rgb()
    masks = scene.instance_masks()
    assert masks is not None
    hsv = cv2.cvtColor(rgb, cv2.COLOR_RGB2HSV)
    return hsv[masks > 0], hsv[masks == 0]


def test_looks_like_an_orchard(synth_dir: Path) -> None:
    import cv2

    for name in SCENES:
        scene = load_scene(synth_dir / name)
        rgb = scene.rgb()
        hsv = cv2.cvtColor(rgb, cv2.COLOR_RGB2HSV)
        hue = hsv[..., 0].astype(int)  # OpenCV hue: 0-180
        green = ((hue > 30) & (hue < 90) & (hsv[..., 1] > 60)).mean()
        assert green > 0.3, name  # foliage dominates the frame
        # texture: not flat colour fields
        gray = cv2.cvtColor(rgb, cv2.COLOR_RGB2GRAY).astype(float)
        assert cv2.Laplacian(gray, cv2.CV_64F).std() > 4.0
    apple_fruit, _ = _hue_of_fruit(synth_dir / "apple-2")
    citrus_fruit, _ = _hue_of_fruit(synth_dir / "citrus-2")
    ah = apple_fruit[:, 0].astype(int)
    ch = citrus_fruit[:, 0].astype(int)
    # apples: red (hue near 0/180) to yellow-green; citrus: orange (hue 8-25) to green-orange
    assert ((ah < 8) | (ah > 165)).mean() > 0.2
    assert ((ch >= 8) & (ch <= 35)).mean() > 0.6


def test_depth_noise_grows_with_distance_and_has_holes(synth_dir: Path) -> None:
    scene = load_scene(synth_dir / "apple-1")
    depth = scene.depth_m()
    assert depth is not None
    holes = np.isnan(depth)
    assert 0.02 < holes[depth.shape[0] // 2 :].mean() < 0.8  # holes at edges, dark and far surfaces
    # ground rows: the plane's depth is known per row; residual spread grows with distance
    cam = scene.camera
    rows = np.arange(cam.height)
    near = depth[-12:, :]
    far = depth[int(cam.cy) + 70 : int(cam.cy) + 82, :]

    def spread(block: np.ndarray, r: np.ndarray) -> float:
        vals = []
        for row in block:
            v = row[np.isfinite(row)]
            if v.size > 20:
                vals.append(np.std(v - np.median(v)))
        return float(np.median(vals))

    assert spread(far, rows) > spread(near, rows)


def test_size_option_scales_intrinsics() -> None:
    cfg = SynthConfig(width=320, height=240, fruits=(3, 4))
    scene, rgb, depth, masks = generate_scene(cfg, 1, 0, "small")
    assert rgb.shape == (240, 320, 3) and depth.shape == (240, 320) and masks.shape == (240, 320)
    assert scene.camera.fx == pytest.approx(300.0) and scene.camera.cx == 160.0


def test_suite_generated_once_and_reused() -> None:
    paths = ensure_suite("synthetic-apple", limit=3)
    assert [p.name for p in paths] == [f"synthetic-apple-{i:04d}" for i in range(3)]
    stamp = [(p / "rgb.png").stat().st_mtime_ns for p in paths]
    again = ensure_suite("synthetic-apple", limit=3)
    assert [(p / "rgb.png").stat().st_mtime_ns for p in again] == stamp
    scenes = load_suite("synthetic-apple", limit=3)
    assert [len(s.fruits) >= FRUIT_GROUPS[i][0] for i, s in enumerate(scenes)] == [True] * 3
    assert SUITES["synthetic-apple"].size == 60
    # a damaged cached scene is regenerated
    (paths[1] / "scene.json").write_text("{")
    assert load_suite("synthetic-apple", limit=3)[1].id == "synthetic-apple-0001"


# sha256 (first 16 hex) of rgb + depth + masks for seed 7, scenes 0-2, as rendered before night-flash
# lighting was added: adding a lighting mode must not change the existing ones.
FROZEN = {
    ("apple", 0): "b30c41fdbe68f873",  # overcast
    ("apple", 1): "30718393154d5909",  # dusk
    ("apple", 2): "8a6700c54c392e7f",  # sun
    ("citrus", 2): "ffe4cd7c5dbbcbd0",  # sun
}


@pytest.mark.parametrize(("crop", "index"), sorted(FROZEN))
def test_existing_lighting_is_byte_identical(crop: str, index: int) -> None:
    import hashlib

    _, rgb, depth, masks = generate_scene(SynthConfig(crop=crop), 7, index, "x")  # type: ignore[arg-type]
    digest = hashlib.sha256(rgb.tobytes() + depth.tobytes() + masks.tobytes()).hexdigest()[:16]
    assert digest == FROZEN[(crop, index)]


@pytest.mark.parametrize("crop", ["apple", "citrus"])
def test_night_flash_is_dark_with_pale_lit_fruit(crop: str) -> None:
    import cv2

    scene, rgb, depth, masks = generate_scene(SynthConfig(crop=crop, lighting=("night-flash",)), 5, 0, "n")  # type: ignore[arg-type]
    assert scene.source["lighting"] == "night-flash" and scene.fruits
    hsv = cv2.cvtColor(rgb, cv2.COLOR_RGB2HSV)
    fruit = masks > 0
    assert float(hsv[..., 2][~fruit].mean()) < 60  # low ambient light: a dark frame
    assert float(np.median(hsv[..., 2][fruit])) > 120  # fruit near the flash are lit
    assert float(np.median(hsv[..., 1][fruit])) < 100  # pale, unsaturated skin
    assert np.isfinite(depth[fruit]).mean() > 0.5
