"""Detection recall by visible-fraction class (issue #30): the classes, `perceive`'s output, the study
report's perception section, and the held-out floors of the default (shape+color) detector."""

from __future__ import annotations

import json
from pathlib import Path

import pytest
import yaml
from typer.testing import CliRunner

from harvestbench.cli import app
from harvestbench.data.suites import ensure_suite
from harvestbench.perception.lift import LiftStats
from harvestbench.perception.pipeline import (
    DEFAULT_DETECTOR,
    Accuracy,
    PerceptionResult,
    accuracy,
    make_detector,
    make_segmenter,
    perceive,
    visibility_class,
)
from harvestbench.perception.types import Detection
from harvestbench.scene import Scene, load_scene


def visibility_scene(visibility: list[float | None]) -> Scene:
    """A scene with no files: one fruit per entry, side by side, with that visibility (None: not given)."""
    fruits = []
    for i, v in enumerate(visibility):
        f: dict[str, object] = {"id": f"f{i}", "center": [0.1 * i, 2.0, 0.0], "diameter_m": 0.08,
                                "bbox": [50.0 * i + 20, 100.0, 50.0 * i + 40, 120.0]}  # fmt: skip
        if v is not None:
            f["visibility"] = v
        fruits.append(f)
    camera = {"fx": 600.0, "fy": 600.0, "cx": 320.0, "cy": 240.0, "width": 640, "height": 480}
    return Scene.model_validate(
        {"schema": "harvestbench.scene/1", "id": "vis", "crop": "apple", "camera": camera, "fruits": fruits}
    )


def test_visibility_classes_have_closed_lower_bounds() -> None:
    assert [visibility_class(v) for v in (1.0, 0.8, 0.79, 0.5, 0.49, 0.3, 0.29, 0.1, 0.0)] == [
        ">=80%", ">=80%", "50-80%", "50-80%", "30-50%", "30-50%", "<30%", "<30%", "<30%"
    ]  # fmt: skip
    assert visibility_class(None) == "unknown"


def test_recall_is_counted_per_visibility_class_and_pooled() -> None:
    scene = visibility_scene([0.95, 0.9, 0.6, 0.4, 0.2, None])
    boxes = [f.bbox for f in scene.fruits]
    # found: the first 0.9x fruit, the 0.6 one and the unlabelled one; a false detection far away
    dets = [Detection(boxes[0], 1.0), Detection(boxes[2], 1.0), Detection(boxes[5], 1.0), Detection((0, 0, 4, 4), 1.0)]
    acc = accuracy(PerceptionResult(scene.id, dets, LiftStats()), scene)  # type: ignore[arg-type]
    assert (acc.n_gt, acc.n_det, acc.matched) == (6, 4, 3)
    by = acc.recall_by_visibility()
    assert list(by) == [">=80%", "50-80%", "30-50%", "<30%", "unknown"]
    assert by[">=80%"] == {"n_gt": 2, "matched": 1, "recall": 0.5}
    assert by["50-80%"] == {"n_gt": 1, "matched": 1, "recall": 1.0}
    assert by["30-50%"] == {"n_gt": 1, "matched": 0, "recall": 0.0}
    assert by["unknown"] == {"n_gt": 1, "matched": 1, "recall": 1.0}
    assert acc.to_json()["recall_by_visibility"] == by
    pooled = Accuracy.pooled([acc, acc])
    assert pooled.recall_by_visibility()[">=80%"] == {"n_gt": 4, "matched": 2, "recall": 0.5}
    # a class without fruit has no recall (unknown, never 0); "unknown" only where some fruit lack one
    only = visibility_scene([0.9])
    one = accuracy(PerceptionResult(only.id, [], LiftStats()), only).recall_by_visibility()
    assert one["50-80%"] == {"n_gt": 0, "matched": 0, "recall": None} and "unknown" not in one


def test_perceive_reports_recall_by_visibility(synth_dir: Path) -> None:
    res = CliRunner().invoke(app, ["perceive", str(synth_dir), "--json"])
    assert res.exit_code == 0, res.output
    out = json.loads(res.output)
    assert out["pipeline"] == "Traditional (shape + depth + colour + box)"  # the default detector
    pooled = out["accuracy"]["recall_by_visibility"]
    for c in (">=80%", "50-80%", "30-50%", "<30%"):
        per_scene = [s["accuracy"]["recall_by_visibility"][c] for s in out["scenes"]]
        assert pooled[c]["n_gt"] == sum(v["n_gt"] for v in per_scene)
        assert pooled[c]["matched"] == sum(v["matched"] for v in per_scene)
    assert sum(v["n_gt"] for v in pooled.values()) == out["accuracy"]["n_gt"]
    assert sum(v["matched"] for v in pooled.values()) == out["accuracy"]["matched_iou50"]
    text = CliRunner().invoke(app, ["perceive", str(synth_dir)])
    assert text.exit_code == 0 and "recall by visible fraction: >=80% " in text.output


def test_study_report_has_a_perception_section(tmp_path: Path, synth_dir: Path) -> None:
    cfg = {"name": "perc", "datasets": [str(synth_dir)], "limit": 3, "planners": ["traditional"], "models": [],
           "figures": [], "arms": [2, 3]}  # fmt: skip
    (tmp_path / "c.yaml").write_text(yaml.safe_dump(cfg))
    res = CliRunner().invoke(app, ["run", str(tmp_path / "c.yaml"), "--out", str(tmp_path / "run")])
    assert res.exit_code == 0, res.output
    md = (tmp_path / "run" / "tables" / "perception.md").read_text()
    row = next(ln for ln in md.splitlines() if ln.startswith("| Traditional (shape + depth + colour + box) |"))
    cells = [c.strip() for c in row.strip("|").split("|")]
    # the same pooled numbers as `perceive` over the same three scenes (each once, though run at 2 arms
    # and at 3)
    scenes = [load_scene(p) for p in sorted(synth_dir.iterdir())[:3]]
    accs = [accuracy(perceive(s, make_detector(DEFAULT_DETECTOR, s), make_segmenter("box")), s) for s in scenes]
    pooled = Accuracy.pooled(accs)
    assert cells[2:5] == ["3", str(pooled.n_gt), str(pooled.n_det)]
    by = pooled.recall_by_visibility()
    for cell, c in zip(cells[7:11], (">=80%", "50-80%", "30-50%", "<30%"), strict=True):
        v = by[c]
        assert cell == ("-" if not v["n_gt"] else f"{v['matched'] / v['n_gt']:.3f} ({v['matched']}/{v['n_gt']})")
    html = (tmp_path / "run" / "report.html").read_text()
    assert '<section id="perception">' in html and "Recall &gt;=80% visible" in html


# Held out: scenes 20-59 of each synthetic suite, on which no parameter was set (issue #30). Floors just
# under the values measured with `benchmarks/perception_heldout.py` (docs/perception.md) for the default
# detector (the gated shape + colour combination, with the blend and the pale blobs, rules 4 and 5 of
# `perception/combined.py`): recall of fruit at least 80 % visible (apple 0.965, 136 of 141; citrus 0.992,
# 131 of 132), 50-80 % visible (apple 0.817, 85 of 104; citrus 0.988, 83 of 84) and precision (apple
# 0.786, citrus 0.870). The targets (0.95 and 0.85) hold except apple at 50-80 %; they are not
# tuned for on these scenes.
HELD_OUT_FLOORS = {"synthetic-apple": (0.96, 0.81, 0.78), "synthetic-citrus": (0.99, 0.98, 0.86)}


@pytest.mark.parametrize("suite", sorted(HELD_OUT_FLOORS))
def test_default_detector_held_out_recall_by_visibility(suite: str) -> None:
    accs = []
    for folder in ensure_suite(suite, 60)[20:60]:
        scene = load_scene(folder)
        accs.append(accuracy(perceive(scene, make_detector(DEFAULT_DETECTOR, scene), make_segmenter("box")), scene))
    pooled = Accuracy.pooled(accs)
    by = pooled.recall_by_visibility()
    r80, r50, precision = HELD_OUT_FLOORS[suite]
    assert by[">=80%"]["recall"] >= r80 and by["50-80%"]["recall"] >= r50, by
    assert pooled.precision >= precision, pooled.to_json()
