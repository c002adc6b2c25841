"""The arm-array prompt (docs/spec.md sections 3.1 and 7): its own versioned template, each arm by
row and position with its Z band and X extent; the one-row prompt and version untouched."""

import re
from pathlib import Path

from typer.testing import CliRunner

from harvestbench.cli import app
from harvestbench.robot import RobotConfig, band_bounds
from harvestbench.scene import load_scene
from harvestbench.vlm.prompt import ARRAY_TEMPLATE_VERSION, TEMPLATE_VERSION, render_text
from harvestbench.vlm.route import prompt_spec

runner = CliRunner()
LINE = re.compile(
    r"- Arm_(\d+): row (\d) of 2, position (\d) of 3; Z (-?[\d.]+) m to (-?[\d.]+) m; X (-?[\d.]+) m to (-?[\d.]+) m\."
)


def test_array_prompt_describes_each_arm_by_row_band_and_extent(synth_dir: Path) -> None:
    scene = load_scene(synth_dir / "apple-2")
    spec = prompt_spec(scene, 6, rows=2, partition="equal_height")
    text = render_text(spec)
    arms = [m.groups() for m in LINE.finditer(text)]
    assert [(int(k), int(r), int(c)) for k, r, c, *_ in arms] == [
        (k, (k - 1) // 3 + 1, (k - 1) % 3 + 1) for k in range(1, 7)
    ]
    ws = scene.workspace(0.1)
    bands = band_bounds(ws, RobotConfig.uniform(6, rows=2, partition="equal_height"), [c[2] for c in scene.centers])
    for _k, r, c, z_lo, z_hi, x_lo, x_hi in arms:
        assert (z_lo, z_hi) == (f"{bands[int(r) - 1][0]:.2f}", f"{bands[int(r) - 1][1]:.2f}")
        assert (x_lo, x_hi) == (
            f"{ws.x_min + (int(c) - 1) * ws.width / 3:.2f}",
            f"{ws.x_min + int(c) * ws.width / 3:.2f}",
        )
    assert '"num_arms": 6' in text and '"Arm_6": []' in text  # the plan schema is the one-row template's
    assert spec.template_version == ARRAY_TEMPLATE_VERSION != TEMPLATE_VERSION
    one_row = render_text(prompt_spec(scene, 6))
    assert "Cartesian arms on a shared rail" in one_row and "row 1 of" not in one_row
    assert prompt_spec(scene, 6).template_version == TEMPLATE_VERSION
    # equal load bands differ from equal height ones on this scene, and the prompt says so
    assert render_text(prompt_spec(scene, 6, rows=2)) != text


def test_prompt_command_with_rows(synth_dir: Path) -> None:
    res = runner.invoke(app, ["prompt", str(synth_dir / "apple-2"), "--arms", "4", "--rows", "2"])
    assert res.exit_code == 0, res.output
    assert "4 Cartesian arms in 2 rows of 2" in res.stdout and "- Arm_4: row 2 of 2, position 2 of 2" in res.stdout
    assert f"template version: {ARRAY_TEMPLATE_VERSION}" in res.stderr
    res = runner.invoke(app, ["prompt", str(synth_dir / "apple-2"), "--arms", "4"])
    assert f"template version: {TEMPLATE_VERSION}" in res.stderr and "rows of" not in res.stdout
    bad = runner.invoke(app, ["prompt", str(synth_dir / "apple-2"), "--arms", "5", "--rows", "2"])
    assert bad.exit_code == 2 and "do not make 2 equal rows" in bad.output
    bad = runner.invoke(app, ["prompt", str(synth_dir / "apple-2"), "--arms", "4", "--rows", "2", "--partition", "x"])
    assert bad.exit_code == 2 and "equal_load" in bad.output
