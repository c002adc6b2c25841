"""The real data `ak-fuji-rgbd` (Azure Kinect, Fuji apples; GRAP-UdL-AT, MIT) as scenes.

Reads the original download or the copy packaged with harvestbench (`ak-fuji-rgbd/` beside
this module; its README says what was kept): the registered depth is `<stem>_D.png` (16-bit mm,
the packaged copy) where present, else the original `<stem>_D.mat` (MATLAB, uint16 mm).

Per scene: the colour image, the registered depth written as a 16-bit mm PNG, the factory
intrinsics from the dataset README, every labelled apple as a fruit with its caliper diameter
and a centre lifted from the depth inside its box (the labelled-object mask within the box) by
the perception route's lifting code, and the two white reference spheres as distractors.
"""

from __future__ import annotations

import csv
from pathlib import Path

from harvestbench.data.importers import (
    BoxLabel,
    binary_mask,
    build_scene,
    find_with_suffix,
    read_any_depth,
    read_voc_boxes,
)
from harvestbench.scene import SceneError, read_rgb

INTRINSICS = {"fx": 917.122986, "fy": 916.965271, "cx": 957.721497, "cy": 550.789368}
DISTRACTORS = {"BALL_060": 0.060, "BALL_120": 0.120}
LICENSE = "MIT (copyright 2022 GRAP-UdL-AT)"
DEPTH_SUFFIXES = (".png", ".mat")  # the packaged copy first, then the original download
ORIGIN = "GRAP-UdL-AT/ak_sw_benchmarker, data/AK_Story_RGB_IR_DEPTH_hour_5f_mask"


def read_calipers(src: Path) -> dict[str, float]:
    """fruit id -> caliper diameter in metres, from the fruit-measures CSV."""
    files = sorted((src / "fruit_measures").glob("*.csv"))
    if not files:
        raise SceneError(f"{src / 'fruit_measures'}: no fruit-measures CSV")
    out: dict[str, float] = {}
    with files[0].open(encoding="utf-8") as fh:
        for i, row in enumerate(csv.DictReader(fh, delimiter=";"), start=2):
            try:
                out[row["fruit_id"].strip()] = float(row["lab.o_caliber_mm"]) / 1000.0
            except (KeyError, ValueError) as exc:
                raise SceneError(f"{files[0]}: line {i}: fruit_id / lab.o_caliber_mm ({exc})") from exc
    return out


def _depth_file(images: Path, base: str) -> Path:
    """`<base>_D.png` (the packaged copy) where present, else the original `<base>_D.mat`."""
    found = find_with_suffix(images, f"{base}_D", DEPTH_SUFFIXES)
    if found is None:
        raise SceneError(f"{images}: no depth file {base}_D.png or {base}_D.mat")
    return found


def import_ak_fuji(src: Path, out: Path) -> list[Path]:
    """Import every scene of `sets_all.txt`; returns the scene folders written."""
    pre = src / "preprocessed_data"
    sets = pre / "sets_all.txt"
    if not sets.is_file():
        raise SceneError(f"{sets}: file not found (is {src} the ak-fuji-rgbd folder?)")
    calipers = read_calipers(src)
    written = []
    for stem in [s.strip() for s in sets.read_text(encoding="utf-8").splitlines() if s.strip()]:
        base = stem.removesuffix("_C")
        rgb = read_rgb(pre / "images" / f"{base}_C.png")
        depth = read_any_depth(_depth_file(pre / "images", base))
        mask = binary_mask(pre / "masks" / f"{base}_C.png", rgb.shape[:2])
        labels = []
        for name, box in read_voc_boxes(pre / "square_annotations1" / f"{base}_C.xml"):
            diameter = DISTRACTORS.get(name, calipers.get(name))
            if diameter is None:
                raise SceneError(f"{base}_C.xml: object {name!r} has no caliper measure")
            labels.append(BoxLabel(name, box, diameter, mask))
        time = base.split("_")[1]
        path, _ = build_scene(
            f"ak-fuji-{time}",
            "apple",
            rgb,
            depth,
            INTRINSICS,
            labels,
            lambda n: n not in DISTRACTORS,
            {
                "dataset": "ak-fuji-rgbd",
                "license": LICENSE,
                "original": f"{ORIGIN}/{base}",
                "sensor": "Azure Kinect (colour 1920x1080, registered ToF depth)",
                "depth_prior_m": [0.9, 2.0],
            },
            out / f"ak-fuji-{time}",
        )
        written.append(path)
    return written
