"""The classical route: lifting, the colour baseline, importers, and the perceive command."""

from __future__ import annotations

import json
import xml.etree.ElementTree as ET
from pathlib import Path

import numpy as np
import pytest
from scipy import ndimage
from typer.testing import CliRunner

from harvestbench.cli import app
from harvestbench.data.akfuji import import_ak_fuji
from harvestbench.data.importers import import_coco, import_voc
from harvestbench.data.suites import PACKAGED_AK_FUJI, ak_fuji_source, ensure_suite
from harvestbench.perception.lift import LiftParams, LiftStats, lift_mask, lift_masks
from harvestbench.perception.pipeline import (
    Accuracy,
    PerceptionResult,
    RegionPrecision,
    accuracy,
    lift_detections,
    make_detector,
    make_segmenter,
    perceive,
    region_precision,
)
from harvestbench.perception.types import Detection, iou, nms
from harvestbench.scene import Scene, load_scene

runner = CliRunner()


def _gt_mask_errors(scene: Scene, depth: np.ndarray) -> tuple[list[float], dict[str, int]]:
    masks = scene.instance_masks()
    assert masks is not None
    slices = ndimage.find_objects(masks.astype(np.int32))
    params = LiftParams.for_crop(scene.crop)
    errors, reasons = [], {}
    for k, fruit in enumerate(scene.fruits, start=1):
        sl = slices[k - 1]
        out = lift_mask(masks[sl] == k, depth, scene.camera, params, (sl[0].start, sl[1].start))
        if isinstance(out, str):
            reasons[out] = reasons.get(out, 0) + 1
        elif (fruit.visibility or 0) > 0.6:
            errors.append(float(np.linalg.norm(np.subtract(out.center, fruit.center))))
    return errors, reasons


def test_lifting_synthetic_median_error_under_2cm(synth_dir: Path) -> None:
    errors: list[float] = []
    for folder in sorted(synth_dir.iterdir()):
        scene = load_scene(folder)
        depth = scene.depth_m()
        assert depth is not None
        errors += _gt_mask_errors(scene, depth)[0]
    assert len(errors) >= 15
    assert float(np.median(errors)) < 0.02


def test_one_dbscan_call_per_scene_equals_one_per_mask(synth_dir: Path) -> None:
    scene = load_scene(sorted(synth_dir.iterdir())[5])  # a >10-fruit scene: neighbouring masks
    depth, masks = scene.depth_m(), scene.instance_masks()
    assert depth is not None and masks is not None
    params = LiftParams.for_crop(scene.crop)
    slices = ndimage.find_objects(masks.astype(np.int32))
    items = [(masks[sl] == k, (sl[0].start, sl[1].start)) for k, sl in enumerate(slices, start=1)]
    one_each = [lift_mask(m, depth, scene.camera, params, off) for m, off in items]
    # a full-box mask around two touching fruit also sees its neighbours: still no mixing across masks
    items.append((np.ones((200, 200), bool), (100, 200)))
    one_each.append(lift_mask(*items[-1][:1], depth, scene.camera, params, items[-1][1]))
    assert lift_masks(items, depth, scene.camera, params) == one_each
    assert sum(not isinstance(o, str) for o in one_each) >= 10


def test_lifting_survives_holes_and_noise(synth_dir: Path) -> None:
    scene = load_scene(sorted(synth_dir.iterdir())[1])
    depth = scene.depth_m()
    assert depth is not None
    rng = np.random.default_rng(0)
    bad = depth + rng.normal(0, 0.05, depth.shape).astype(np.float32)  # 5 cm noise
    bad[rng.random(depth.shape) < 0.6] = np.nan  # 60 % holes
    bad[rng.random(depth.shape) < 0.01] = 40.0  # far outliers, outside d_max
    errors, _ = _gt_mask_errors(scene, bad)
    assert all(np.isfinite(errors))


def test_mask_with_too_few_depth_pixels_is_counted_not_lifted(synth_dir: Path) -> None:
    scene = load_scene(sorted(synth_dir.iterdir())[0])
    depth = np.full((scene.camera.height, scene.camera.width), np.nan, np.float32)
    depth[100, 100:105] = 2.9  # 5 readings < min_points (10)
    dets = [Detection((90.0, 90.0, 120.0, 120.0), 0.9), Detection((300.0, 200.0, 330.0, 230.0), 0.8)]
    out, stats = lift_detections(dets, depth, scene)
    assert [d.center for d in out] == [None, None]
    assert stats.lifted == 0 and stats.dropped["too_few_depth_pixels"] == 2
    # one good fruit-sized patch lifts to its depth plus the radius
    depth[200:231, 300:331] = 2.9
    out, stats = lift_detections(dets, depth, scene)
    assert stats.lifted == 1 and out[1].center is not None
    assert out[1].center[1] == pytest.approx(2.9 + (out[1].radius_m or 0) * 2 / 3, abs=1e-6)


def test_nms_keeps_best_and_suppresses_overlaps() -> None:
    boxes = np.array([[0, 0, 10, 10], [1, 1, 11, 11], [50, 50, 60, 60], [0, 0, 10, 9]], float)
    scores = np.array([0.5, 0.9, 0.4, 0.3])
    keep = nms(boxes, scores, 0.5)
    assert keep == [1, 2]  # box 0 and 3 overlap box 1 by more than 0.5
    assert nms(boxes, scores, 0.99) == [1, 0, 2, 3]
    assert iou((0, 0, 9, 9), (10, 10, 19, 19)) == 0.0


# Floors measured on these exact scenes (docs/perception.md), a margin below the measurement.
COLOR_FLOORS = {"synthetic-apple": (0.60, 0.63), "synthetic-citrus": (0.83, 0.72)}


@pytest.mark.parametrize("suite", sorted(COLOR_FLOORS))
def test_color_baseline_precision_recall_synthetic(suite: str) -> None:
    accs, errors = [], []
    for folder in ensure_suite(suite, 20):
        scene = load_scene(folder)
        result = perceive(scene, make_detector("color", scene), make_segmenter("box"))
        accs.append(accuracy(result, scene))
    pooled = Accuracy.pooled(accs)
    errors = list(pooled.errors_m)
    p_floor, r_floor = COLOR_FLOORS[suite]
    assert pooled.precision >= p_floor and pooled.recall >= r_floor, pooled.to_json()
    assert float(np.median(errors)) < 0.02


@pytest.fixture(scope="module")
def ak_scenes(tmp_path_factory: pytest.TempPathFactory) -> list[Path]:
    return import_ak_fuji(ak_fuji_source(), tmp_path_factory.mktemp("ak"))


@pytest.mark.real_data
def test_ak_fuji_import_counts_and_centres(ak_scenes: list[Path]) -> None:
    assert len(ak_scenes) == 4
    for folder in ak_scenes:
        scene = load_scene(folder)
        assert len(scene.fruits) == 26 and len(scene.distractors) == 2
        assert {d.id for d in scene.distractors} == {"BALL_060", "BALL_120"}
        assert scene.camera.fx == pytest.approx(917.122986) and (scene.camera.width, scene.camera.height) == (
            1920,
            1080,
        )
        assert all(0.055 <= f.diameter_m <= 0.09 for f in scene.fruits)  # calipers: 58-83 mm
        depth = scene.depth_m()
        assert depth is not None
        errs = []
        for f in scene.fruits + scene.distractors:
            # independent estimate: the depth at the box centre (smallest window with readings) + the radius
            assert f.bbox is not None
            u, v = (f.bbox[0] + f.bbox[2]) / 2, (f.bbox[1] + f.bbox[3]) / 2
            for k in (3, 6, 12, 24):
                win = depth[int(v) - k : int(v) + k + 1, int(u) - k : int(u) + k + 1]
                vals = win[np.isfinite(win)]
                if vals.size >= 3:
                    break
            est = scene.camera.back_project(u, v, float(np.median(vals)) + f.diameter_m / 2)
            errs.append(float(np.linalg.norm(np.subtract(est, f.center))))
        assert np.median(errs) < 0.025 and max(errs) < 0.10, errs


@pytest.mark.real_data
def test_color_baseline_precision_recall_real(ak_scenes: list[Path]) -> None:
    accs = []
    for folder in ak_scenes:
        scene = load_scene(folder)
        accs.append(accuracy(perceive(scene, make_detector("color", scene), make_segmenter("box")), scene))
    pooled = Accuracy.pooled(accs)
    # Only 26 apples per scene are labelled, so precision is a lower bound (docs/perception.md).
    assert pooled.recall >= 0.40 and pooled.precision >= 0.11, pooled.to_json()
    assert float(np.median(pooled.errors_m)) < 0.03


def test_ak_fuji_source_is_the_packaged_copy_unless_the_environment_names_another(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]
) -> None:
    import harvestbench
    from harvestbench.data.suites import ak_fuji_available
    from harvestbench.demo import demo_config

    monkeypatch.delenv("HARVESTBENCH_AK_FUJI", raising=False)
    monkeypatch.setenv("HARVESTBENCH_CACHE", str(tmp_path / "cache"))  # nothing imported yet
    assert ak_fuji_source() == Path(harvestbench.__file__).parent / "data" / "ak-fuji-rgbd" == PACKAGED_AK_FUJI
    assert ak_fuji_available() and "ak-fuji" in demo_config(None, None).datasets
    monkeypatch.setenv("HARVESTBENCH_AK_FUJI", str(tmp_path / "elsewhere"))
    assert ak_fuji_source() == tmp_path / "elsewhere" and not ak_fuji_available()
    assert "ak-fuji" not in demo_config(None, None).datasets  # a wrong folder: the demo says so, runs without
    said = "".join(capsys.readouterr().err.split())  # rich may wrap the line anywhere
    assert "ak-fuji-rgbdnotfoundat" + "".join(str(tmp_path / "elsewhere").split()) in said


@pytest.mark.real_data
def test_packaged_ak_fuji_depth_png_is_the_documented_uint16_mm_and_reads_as_metres() -> None:
    import cv2

    from harvestbench.data.importers import read_any_depth

    pre = PACKAGED_AK_FUJI / "preprocessed_data"  # the copy in the repository, whatever $HARVESTBENCH_AK_FUJI says
    stems = (pre / "sets_all.txt").read_text(encoding="utf-8").split()
    assert len(stems) == 4 and not list((pre / "images").glob("*.mat"))  # the packaged copy holds PNG depth only
    for stem in stems:
        path = pre / "images" / f"{stem.removesuffix('_C')}_D.png"
        raw = cv2.imread(str(path), cv2.IMREAD_UNCHANGED)
        assert raw.dtype == np.uint16 and raw.shape == (1080, 1920)  # as the data README says
        depth = read_any_depth(path)
        hole = raw == 0
        assert depth.dtype == np.float32 and np.array_equal(np.isnan(depth), hole)
        assert np.array_equal(depth[~hole], raw[~hole].astype(np.float32) / 1000.0)  # mm -> m, nothing else
        assert 0.25 <= 1 - hole.mean() <= 0.45 and 1.0 <= float(np.median(depth[~hole])) <= 1.7


@pytest.mark.real_data
def test_ak_fuji_importer_still_reads_the_original_mat_depth(tmp_path: Path) -> None:
    """A copy of one packaged scene with its depth as the original download's MATLAB file
    (`transformed_depth`, uint16 mm) imports to exactly the scene the packaged PNG gives."""
    import shutil

    import cv2
    from scipy.io import savemat

    one = tmp_path / "one"
    shutil.copytree(PACKAGED_AK_FUJI, one)
    pre = one / "preprocessed_data"
    stem = (pre / "sets_all.txt").read_text(encoding="utf-8").split()[0]
    (pre / "sets_all.txt").write_text(stem + "\n", encoding="utf-8")
    (from_png,) = import_ak_fuji(one, tmp_path / "from-png")
    png = pre / "images" / f"{stem.removesuffix('_C')}_D.png"
    savemat(png.with_suffix(".mat"), {"transformed_depth": cv2.imread(str(png), cv2.IMREAD_UNCHANGED)})
    png.unlink()
    (from_mat,) = import_ak_fuji(one, tmp_path / "from-mat")
    assert json.loads((from_mat / "scene.json").read_text())["id"] == f"ak-fuji-{stem.split('_')[1]}"
    for name in ("scene.json", "depth.png", "rgb.png"):
        assert (from_mat / name).read_bytes() == (from_png / name).read_bytes(), name


def _write_voc_dataset(scene: Scene, root: Path) -> None:
    import cv2

    for sub in ("images", "annotations", "depth"):
        (root / sub).mkdir(parents=True)
    cv2.imwrite(str(root / "images" / "s0.png"), scene.rgb()[:, :, ::-1])
    depth = scene.depth_m()
    assert depth is not None
    np.save(root / "depth" / "s0.npy", depth)
    cam = scene.camera
    (root / "intrinsics.json").write_text(json.dumps({"fx": cam.fx, "fy": cam.fy, "cx": cam.cx, "cy": cam.cy}))
    ann = ET.Element("annotation")
    for f in scene.fruits:
        assert f.bbox is not None
        obj = ET.SubElement(ann, "object")
        ET.SubElement(obj, "name").text = "apple"
        bb = ET.SubElement(obj, "bndbox")
        for key, val in zip(("xmin", "ymin", "xmax", "ymax"), f.bbox, strict=True):
            ET.SubElement(bb, key).text = str(int(val))
    ET.ElementTree(ann).write(root / "annotations" / "s0.xml")


def test_voc_and_coco_importers_lift_close_to_truth(synth_dir: Path, tmp_path: Path) -> None:
    scene = load_scene(sorted(synth_dir.iterdir())[1])
    _write_voc_dataset(scene, tmp_path / "voc")
    (voc_scene,) = import_voc(tmp_path / "voc", tmp_path / "out-voc", "apple")
    coco = {
        "images": [{"id": 1, "file_name": "s0.png"}],
        "categories": [{"id": 1, "name": "apple"}],
        "annotations": [
            {
                "id": i,
                "image_id": 1,
                "category_id": 1,
                "bbox": [f.bbox[0], f.bbox[1], f.bbox[2] - f.bbox[0] + 1, f.bbox[3] - f.bbox[1] + 1],
            }  # type: ignore[index]
            for i, f in enumerate(scene.fruits)
        ],
    }
    (tmp_path / "voc" / "annotations.json").write_text(json.dumps(coco))
    (coco_scene,) = import_coco(tmp_path / "voc", tmp_path / "out-coco", "apple")
    for folder in (voc_scene, coco_scene):
        imported = load_scene(folder)
        errs = []
        for f in imported.fruits:
            gt = min(scene.fruits, key=lambda g: -iou(g.bbox, f.bbox))  # type: ignore[arg-type]
            errs.append(float(np.linalg.norm(np.subtract(gt.center, f.center))))
        assert len(imported.fruits) >= len(scene.fruits) - 1
        assert np.median(errs) < 0.04  # whole-box lifting (no masks): leaves in the box pull it forward


def test_importer_errors_name_the_file(tmp_path: Path) -> None:
    (tmp_path / "annotations").mkdir()
    (tmp_path / "annotations" / "x.xml").write_text("<annotation><object>")
    (tmp_path / "intrinsics.json").write_text('{"fx": 1}')
    result = runner.invoke(app, ["data", "import", "voc", str(tmp_path), str(tmp_path / "out")])
    assert result.exit_code == 2 and "intrinsics.json" in result.output
    result = runner.invoke(app, ["data", "import", "nope", str(tmp_path), str(tmp_path / "out")])
    assert result.exit_code == 2 and "unknown dataset kind" in result.output


def test_perceive_cli_reports_accuracy(synth_dir: Path, tmp_path: Path) -> None:
    folder = sorted(synth_dir.iterdir())[4]
    result = runner.invoke(app, ["perceive", str(folder), "--json", "--plot", str(tmp_path / "p.png")])
    assert result.exit_code == 0, result.output
    out = json.loads(result.output)
    acc = out["accuracy"]
    assert acc["n_gt"] == len(load_scene(folder).fruits)
    assert 0 < acc["recall"] <= 1 and acc["center_error_m_median"] < 0.03
    assert out["lifting"]["lifted"] + sum(out["lifting"]["dropped"].values()) == len(out["detections"])
    assert (tmp_path / "p.png").stat().st_size > 10_000


def test_perceive_cli_lifting_parameters_take_effect(synth_dir: Path) -> None:
    folder = str(sorted(synth_dir.iterdir())[4])
    base = json.loads(runner.invoke(app, ["perceive", folder, "--json"]).output)
    # a depth window that excludes the whole scene leaves every mask without valid readings
    none = json.loads(runner.invoke(app, ["perceive", folder, "--json", "--depth-range", "0.3-1.0"]).output)
    assert base["lifting"]["lifted"] > 0 and none["lifting"]["lifted"] == 0
    assert none["lifting"]["dropped"]["too_few_depth_pixels"] == len(none["detections"])
    bad = runner.invoke(app, ["perceive", folder, "--depth-range", "6-1"])
    assert bad.exit_code == 2 and "LOW-HIGH" in bad.output


def test_perceive_cli_missing_weights_is_one_line(synth_dir: Path, tmp_path: Path) -> None:
    folder = sorted(synth_dir.iterdir())[0]
    result = runner.invoke(
        app, ["perceive", str(folder), "--detector", "grounding-dino", "--weights", str(tmp_path / "none")]
    )
    assert result.exit_code == 2
    lines = [ln for ln in result.output.splitlines() if ln.strip()]
    assert len(lines) == 1 and "GroundingDINO weights folder" in lines[0] and "not found" in lines[0]
    assert "--weights" in lines[0] and "Traceback" not in result.output


def test_perceive_cli_missing_sam2_weights_names_its_flag(synth_dir: Path, tmp_path: Path) -> None:
    folder = sorted(synth_dir.iterdir())[0]
    missing = str(tmp_path / "no" / "such" / "sam2")
    result = runner.invoke(app, ["perceive", str(folder), "--segmenter", "sam2", "--sam2-weights", missing])
    assert result.exit_code == 2
    lines = [ln for ln in result.output.splitlines() if ln.strip()]
    assert len(lines) == 1 and "SAM2 weights folder" in lines[0] and "--sam2-weights" in lines[0], lines
    # an absolute path that does not exist is a missing folder, not an unknown hub id
    result = runner.invoke(app, ["perceive", str(folder), "--detector", "owlv2", "--weights", "/nonexistent/owl"])
    assert result.exit_code == 2 and "folder /nonexistent/owl not found" in result.output
    assert "Hugging Face cache" not in result.output and "Traceback" not in result.output


# The shape + depth detector (no weights, no hue rule): floors a margin below the measured values
# (docs/perception.md: ak-fuji R 0.779, labelled-region P 0.757, P 0.618; synthetic-apple P 0.860
# R 0.685; synthetic-citrus P 0.934 R 0.722).
SHAPE_FLOORS = {"synthetic-apple": (0.84, 0.66), "synthetic-citrus": (0.91, 0.70)}


@pytest.mark.parametrize("suite", sorted(SHAPE_FLOORS))
def test_shape_detector_precision_recall_synthetic(suite: str) -> None:
    accs = []
    for folder in ensure_suite(suite, 20):
        scene = load_scene(folder)
        accs.append(accuracy(perceive(scene, make_detector("shape", scene), make_segmenter("box")), scene))
    pooled = Accuracy.pooled(accs)
    p_floor, r_floor = SHAPE_FLOORS[suite]
    assert pooled.precision >= p_floor and pooled.recall >= r_floor, pooled.to_json()
    assert float(np.median(pooled.errors_m)) < 0.02


def test_shape_detector_keeps_one_detection_per_fruit() -> None:
    from harvestbench.perception.shape import drop_contained

    big = Detection((100, 100, 119, 119), 5.0)
    part = Detection((104, 104, 113, 113), 3.0)  # a disc on a highlight, wholly inside the fruit's box
    strong = Detection((104, 104, 113, 113), 8.0)  # ... scoring over 1.5x the box around it
    edge = Detection((112, 100, 131, 119), 4.0)  # a neighbour: 40 % of it inside the first box
    assert drop_contained([big, part, edge], 0.8, 1.5) == [big, edge]
    assert drop_contained([part, big], 0.8, 1.5) == [big]
    assert drop_contained([big, strong], 0.8, 1.5) == [strong]
    assert drop_contained([big, part], 1.0, 1.5) == [big, part]  # share 1: off


def test_shape_detector_refines_a_disc_inside_the_fruit_to_its_rim() -> None:
    from harvestbench.perception.shape import ShapeParams, _refine

    h = w = 80
    yy, xx = np.mgrid[0:h, 0:w]
    lab = np.zeros((h, w, 3), np.float32)
    lab[...] = (40.0, -20.0, 30.0)  # leaves
    lab[(xx - 40) ** 2 + (yy - 38) ** 2 <= 10**2] = (55.0, 40.0, 35.0)  # a fruit of radius 10 px at (40, 38)
    radii = [6.6 * 1.15**k for k in range(6)]  # 6.6 7.59 8.73 10.04 11.54 13.27
    size = (np.full((h, w), np.log(9.0), np.float32), np.full((h, w), 1.0, np.float32))  # every radius fits
    p = ShapeParams()
    # a disc of radius 7.6 off-centre inside the fruit: its ring still holds the rim; moved to the centre
    # and to a radius whose ring starts outside the fruit (8.73: ring from 10 px; 10.04: from 11 px)
    (_, x, y, r) = _refine([(5.0, 41.0, 39.0, radii[1])], radii, lab, size, p)[0]
    assert (x, y) == (40.0, 38.0) and r == radii[2]
    assert _refine([(5.0, 41.0, 39.0, radii[3])], radii, lab, size, p)[0][1:] == (40.0, 38.0, radii[3])  # never shrinks
    # one step at most: 6.6 -> 7.59, whose ring (from 8 px) still holds the rim, is as far as it goes
    assert _refine([(5.0, 40.0, 38.0, radii[0])], radii, lab, size, ShapeParams(refine_steps=1))[0][3] == radii[1]
    # the score is kept
    assert _refine([(5.0, 41.0, 39.0, radii[1])], radii, lab, size, p)[0][0] == 5.0


@pytest.mark.real_data
def test_shape_detector_on_real_scenes_beats_colour(ak_scenes: list[Path]) -> None:
    accs, regions, colour = [], [], []
    for folder in ak_scenes:
        scene = load_scene(folder)
        result = perceive(scene, make_detector("shape", scene), make_segmenter("box"))
        accs.append(accuracy(result, scene))
        regions.append(region_precision(result, scene))
        colour.append(region_precision(perceive(scene, make_detector("color", scene), make_segmenter("box")), scene))
    pooled, region = Accuracy.pooled(accs), RegionPrecision.pooled(regions)
    assert pooled.recall >= 0.76 and region.precision >= 0.73, (pooled.to_json(), region.to_json())
    assert pooled.precision >= 0.60, pooled.to_json()  # no candidate beyond the depth sensor's range
    assert float(np.median(pooled.errors_m)) <= 0.02
    assert region.precision > RegionPrecision.pooled(colour).precision


def test_region_precision_counts_only_the_labelled_region(synth_dir: Path) -> None:
    scene = load_scene(sorted(synth_dir.iterdir())[4])
    f = scene.fruits[0]
    assert f.bbox is not None
    far = (f.center[0], f.center[1] + 5.0, f.center[2])  # a real but unlabelled fruit, rows behind
    dets = [
        Detection(f.bbox, 0.9, center=f.center),
        Detection((0, 0, 5, 5), 0.5, center=far),
        Detection((10, 0, 15, 5), 0.5, center=f.center),  # inside the region, not matched
        Detection((20, 0, 25, 5), 0.5),  # not lifted, not matched: outside
    ]
    rp = region_precision(PerceptionResult(scene.id, dets, LiftStats()), scene)
    assert (rp.matched, rp.in_region) == (1, 2) and rp.precision == 0.5


@pytest.fixture(scope="module")
def night_scenes(tmp_path_factory: pytest.TempPathFactory) -> list[Scene]:
    from harvestbench.data.suites import write_synthetic_scene
    from harvestbench.data.synth import SynthConfig

    root = tmp_path_factory.mktemp("night")
    out = []
    for i, crop in enumerate(("apple", "citrus", "apple", "citrus")):
        cfg = SynthConfig(crop=crop, lighting=("night-flash",))  # type: ignore[arg-type]
        out.append(load_scene(write_synthetic_scene(cfg, 5, i, f"night-{i}", root / f"n{i}")))
    return out


def test_shape_detector_finds_pale_fruit_at_night_without_depth(night_scenes: list[Scene]) -> None:
    for depth_kind in ("none", "empty"):
        accs, colour = [], 0
        for scene in night_scenes:
            rgb = scene.rgb()
            depth = None if depth_kind == "none" else np.full(rgb.shape[:2], np.nan, np.float32)
            dets = make_detector("shape", scene).detect(rgb, scene.crop, depth)
            accs.append(accuracy(PerceptionResult(scene.id, dets, LiftStats()), scene))
            colour += len(make_detector("color", scene).detect(rgb, scene.crop))
        pooled = Accuracy.pooled(accs)
        # measured 12 of 31 pale fruit at IoU 0.5 from shape cues alone; the colour rule finds none
        assert pooled.matched >= 10 and pooled.n_gt == 31, pooled.to_json()
        assert colour == 0


def test_perceive_cli_pools_a_dataset_folder(synth_dir: Path) -> None:
    result = runner.invoke(app, ["perceive", str(synth_dir), "--detector", "shape", "--json"])
    assert result.exit_code == 0, result.output
    out = json.loads(result.output)
    assert out["pipeline"] == "Traditional (shape + depth + box)" and len(out["scenes"]) == 6
    assert out["accuracy"]["n_gt"] == sum(s["accuracy"]["n_gt"] for s in out["scenes"])
    assert out["labelled_region"]["matched"] == out["accuracy"]["matched_iou50"]
    text = runner.invoke(app, ["perceive", str(synth_dir)])
    assert text.exit_code == 0 and "(6 scenes, pooled): precision" in text.output
    bad = runner.invoke(app, ["perceive", str(synth_dir), "--detector", "yolo"])
    assert bad.exit_code == 2 and "unknown detector 'yolo'" in bad.output and "Traceback" not in bad.output
