from pathlib import Path

import numpy as np
import pytest
from typer.testing import CliRunner

from harvestbench.cli import app
from harvestbench.vlm import prompt as P
from harvestbench.vlm.prompt import PromptSpec, render_text

# The paper's Fig. 3 with {FRUIT}=apple, {N}=3 and the default priors, placeholders aside.
PAPER_V1_HEAD = """ROLE: You are an expert Agricultural Robotics Vision System specialized in 3D
fruit localization and path planning. Your goal is to identify ripe fruit and
generate collision-free robotic picking waypoints with millimeter-level\x20
precision.
### PHYSICAL SCALE REFERENCE:
- A ripe apple in this image is 6-10 cm (0.06-0.10 m) wide.
- Use this to calibrate the workspace (likely 1.0m to 5.0m).
### COORDINATE ALIGNMENT:
- CAMERA CENTER is (0.0, 0.0, 0.0).
- Coordinates X (Horizontal) and Z (Vertical) are relative to center 0.0.
- Depth (Y) is absolute meters from camera (approx 2.5m-3.5m).
"""

PAPER_TAIL = """### ROBOT: {N} Cartesian arms on a shared rail, ordered left to right along X.
Arms cannot pass each other: every fruit on Arm_k must have a smaller X than
every fruit on Arm_k+1, or they collide.
### TASK:
1. Define "Harvesting Zone" boundaries based on visible apple.
2. {ZONE}
3. Generate picking waypoints [x, y, z] in METERS for each assigned volume.
Output ONLY a JSON object:
{
  "workspace_metadata": { "detected_width_m": float, "num_arms": {N} },
  "picking_order": { "Arm_1": [], ..., "Arm_{N}": [] },
  "trajectory_steps_meters": { "Arm_1": [[x,y,z]], ..., "Arm_{N}": [] },
  "reasoning": "Explain the scaling and partitioning logic."
}"""

ZONES = {
    "none": "Split the workspace among the {N} arms as you judge best.",
    "x": "Split the workspace into {N} equal segments along X; Arm_k takes segment k from the left.",
    "z": "Split the workspace into {N} equal bands along Z; Arm_k takes band k from the bottom.",
    "grid": "Split the workspace into a grid of {C} columns along X by {R} rows along Z, one cell per arm; "
    "Arm_k takes cell k, counting columns from the left and, within a column, rows from the bottom.",
}


@pytest.mark.parametrize("arms", [2, 4])
@pytest.mark.parametrize("zone", ["none", "x", "z", "grid"])
def test_golden_v1(arms: int, zone: str) -> None:
    cols, rows = {2: (2, 1), 4: (2, 2)}[arms]
    zone_text = ZONES[zone].replace("{N}", str(arms)).replace("{C}", str(cols)).replace("{R}", str(rows))
    expected = (
        PAPER_V1_HEAD
        + "- Depth input: none (RGB image only).\n"
        + PAPER_TAIL.replace("{ZONE}", zone_text).replace("{N}", str(arms))
    )
    assert render_text(PromptSpec("apple", arms, "V1", zone)) == expected  # type: ignore[arg-type]


def _lines(text: str) -> list[str]:
    return text.split("\n")


@pytest.mark.parametrize(
    ("variant", "removed"),
    [
        (
            "V2",
            [
                "### PHYSICAL SCALE REFERENCE:",
                "- A ripe apple in this image is 6-10 cm (0.06-0.10 m) wide.",
                "- Use this to calibrate the workspace (likely 1.0m to 5.0m).",
            ],
        ),
        ("V3", _lines(PAPER_V1_HEAD)[:4]),
        (
            "V5",
            ["- Depth (Y) is absolute meters from camera (approx 2.5m-3.5m).", "- Depth input: none (RGB image only)."],
        ),
        ("V6", ["2. Split the workspace among the 3 arms as you judge best."]),
    ],
)
def test_each_variant_removes_exactly_its_block(variant: str, removed: list[str]) -> None:
    full = _lines(render_text(PromptSpec("apple", 3)))
    ablated = _lines(render_text(PromptSpec("apple", 3, variant)))  # type: ignore[arg-type]
    assert [line for line in full if line not in removed] == ablated
    assert all(line in full for line in removed)


def test_v4_is_task_and_schema_only() -> None:
    text = render_text(PromptSpec("citrus", 3, "V4"))
    assert text.startswith('### TASK:\n1. Define "Harvesting Zone" boundaries based on visible citrus.')
    assert "ROLE:" not in text and "SCALE" not in text and "ROBOT" not in text and "Depth" not in text
    assert text.split("\n")[2] == "2. Split the workspace among the 3 arms as you judge best."
    assert '"trajectory_steps_meters": { "Arm_1": [[x,y,z]], ..., "Arm_3": [] },' in text


def test_depth_image_statement_and_priors_from_configuration() -> None:
    spec = PromptSpec(
        "apple", 2, depth="image", priors=P.Priors((7.0, 9.0), (1.5, 4.0), (1.0, 1.8)), depth_scale_m=(0.5, 3.0)
    )
    text = render_text(spec)
    assert "colour-codes depth from 0.5 m (blue) to 3.0 m (red); black means no reading." in text
    assert "7-9 cm (0.07-0.09 m)" in text and "likely 1.5m to 4.0m" in text and "approx 1.0m-1.8m" in text


def test_template_version_changes_with_any_template_text(monkeypatch: pytest.MonkeyPatch) -> None:
    before = P._version()
    monkeypatch.setitem(P.ZONE_TEXT, "x", P.ZONE_TEXT["x"] + " ")
    assert P._version() != before
    monkeypatch.undo()
    blocks = list(P.BLOCKS)
    blocks[0] = (blocks[0][0], blocks[0][1].replace("expert", "Expert"))
    monkeypatch.setattr(P, "BLOCKS", tuple(blocks))
    assert P._version() != before


def test_prompt_command_prints_text_and_saves_images(synth_dir: Path, tmp_path: Path) -> None:
    res = CliRunner().invoke(
        app, ["prompt", str(synth_dir / "apple-1"), "--arms", "2", "--depth", "image", "--save-images", str(tmp_path)]
    )
    assert res.exit_code == 0, res.output
    assert render_text(PromptSpec("apple", 2, depth="image")) in res.stdout
    import cv2

    rgb = cv2.imread(str(tmp_path / "rgb.png"))
    depth = cv2.imread(str(tmp_path / "depth.png"))
    assert rgb.shape == (480, 640, 3) and depth.shape == (480, 640, 3)
    assert (depth.sum(axis=2) == 0).any()  # holes are black
    for v in ("V1", "V2", "V3", "V4", "V5", "V6"):
        r = CliRunner().invoke(app, ["prompt", str(synth_dir / "apple-1"), "--variant", v])
        assert r.exit_code == 0 and r.stdout.strip() == render_text(PromptSpec("apple", 3, v)).strip()  # type: ignore[arg-type]
    bad = CliRunner().invoke(app, ["prompt", str(synth_dir / "apple-1"), "--variant", "V9"])
    assert bad.exit_code == 2


@pytest.mark.real_data  # counts or reads the packaged ak-fuji scenes
def test_prompt_states_each_ak_fuji_scenes_depth_range_and_the_depth_image_spans_it(tmp_path: Path) -> None:
    import cv2

    from harvestbench.data.suites import ensure_ak_fuji
    from harvestbench.scene import load_scene
    from harvestbench.vlm.images import colorize_depth

    folders = ensure_ak_fuji()
    assert len(folders) == 4
    for folder in folders:
        scene = load_scene(folder)
        near, far = scene.source["depth_prior_m"]
        assert (near, far) == (0.9, 2.0)
        out = tmp_path / folder.name
        res = CliRunner().invoke(
            app, ["prompt", str(folder), "--arms", "3", "--depth", "image", "--save-images", str(out)]
        )
        assert res.exit_code == 0, res.output
        assert "approx 0.9m-2.0m" in res.stdout and "approx 2.5m-3.5m" not in res.stdout
        assert "from 0.9 m (blue) to 2.0 m (red)" in res.stdout
        sent = cv2.imread(str(out / "depth.png"))[:, :, ::-1]
        assert np.array_equal(sent, colorize_depth(scene.depth_m(), near, far))  # the stated scale, exactly
        depth = scene.depth_m()
        fruit = np.isfinite(depth) & (depth > near) & (depth < far)
        hues = cv2.cvtColor(np.ascontiguousarray(sent), cv2.COLOR_RGB2HSV)[..., 0][fruit]
        assert np.ptp(hues) > 90  # the fruit's depths span the colour scale, not one colour


def test_synthetic_priors_stay_the_papers_numbers(synth_dir: Path) -> None:
    from harvestbench.scene import load_scene
    from harvestbench.vlm.route import prompt_spec

    spec = prompt_spec(load_scene(synth_dir / "apple-1"), 3)
    text = render_text(spec)
    assert "approx 2.5m-3.5m" in text and "6-10 cm (0.06-0.10 m)" in text
    assert spec.depth_scale == (2.5, 3.5)
