"""Scenes tall enough for arm arrays of 2-3 rows: the canopy option of the generator and
`data synth`, and the `synthetic-apple-tall` suite. (Today's suites stay byte for byte as they
were: tests/test_one_row_compat.py compares the images their scenes send with those of 080cf01.)"""

from pathlib import Path

from typer.testing import CliRunner

from harvestbench.cli import app
from harvestbench.data.suites import SUITES, ensure_suite
from harvestbench.data.synth import SynthConfig
from harvestbench.robot import RobotConfig, band_bounds
from harvestbench.scene import load_scene

runner = CliRunner()


def test_the_tall_suite_spreads_fruit_over_three_rows() -> None:
    spec = SUITES["synthetic-apple-tall"]
    assert spec.config(0).canopy_m == 1.8 and spec.config(0).height == 800
    assert SUITES["synthetic-apple"].config(0) == SynthConfig(crop="apple", fruits=(2, 4))  # as before
    for folder in ensure_suite("synthetic-apple-tall", 3):
        scene = load_scene(folder)
        scene.check_images()
        zs = [c[2] for c in scene.centers]
        assert scene.camera.height == 800 and 6 <= len(zs) <= 18
        assert max(zs) - min(zs) > 1.0, (folder.name, zs)
        # every row of a 3 x 2 array by equal load gets fruit
        bands = band_bounds(scene.workspace(0.1), RobotConfig.uniform(6, rows=3), zs)
        assert all(any(lo < z <= hi or (r == 0 and z == lo) for z in zs) for r, (lo, hi) in enumerate(bands))


def test_data_synth_canopy_option(tmp_path: Path) -> None:
    args = ["data", "synth", str(tmp_path), "--n", "1", "--fruits", "10-12", "--size", "640x800", "--seed", "3"]
    res = runner.invoke(app, [*args, "--canopy", "1.8"])
    assert res.exit_code == 0, res.output
    tall = load_scene(next(tmp_path.iterdir()))
    zs = [c[2] for c in tall.centers]
    res = runner.invoke(app, ["data", "synth", str(tmp_path / "plain"), *args[3:]])
    plain = load_scene(next((tmp_path / "plain").iterdir()))
    pz = [c[2] for c in plain.centers]
    assert max(zs) - min(zs) > max(pz) - min(pz)
