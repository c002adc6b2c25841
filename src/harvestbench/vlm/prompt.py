"""The paper's prompt (Fig. 3) as a versioned template: placeholders, zones, depth, variants.

The template text is the paper's, verbatim apart from the placeholders `{FRUIT}`, `{N}`,
`{DEPTH}`, `{ZONE}` and the dataset priors (fruit width, workspace range, depth range),
whose defaults are the paper's numbers. It is stored as named blocks so that each ablation
variant removes exactly its block. `TEMPLATE_VERSION` is a hash of every template text
(blocks, zone and depth texts): any edit changes it, and it enters every cache key and record.

Arm arrays (docs/spec.md section 3.1, rows > 1) have their own template: the same blocks with the
robot block replaced by `ARRAY_ROBOT` (each arm by row and position, with its Z band and X extent),
versioned apart as `ARRAY_TEMPLATE_VERSION`; the one-row template and its version are unchanged.
"""

from __future__ import annotations

import hashlib
import json
import math
from dataclasses import dataclass
from typing import Literal

from harvestbench.scene import DEPTH_PRIOR_M

Zone = Literal["none", "x", "z", "grid"]
DepthMode = Literal["none", "image"]
Variant = Literal["V1", "V2", "V3", "V4", "V5", "V6"]
VARIANTS: tuple[Variant, ...] = ("V1", "V2", "V3", "V4", "V5", "V6")
ZONES: tuple[Zone, ...] = ("none", "x", "z", "grid")
DEPTH_MODES: tuple[DepthMode, ...] = ("none", "image")

# (block name, text). Joined with newlines in this order.
BLOCKS: tuple[tuple[str, str], ...] = (
    (
        "role",
        "ROLE: You are an expert Agricultural Robotics Vision System specialized in 3D\n"
        "fruit localization and path planning. Your goal is to identify ripe fruit and\n"
        "generate collision-free robotic picking waypoints with millimeter-level \n"
        "precision.",
    ),
    (
        "scale",
        "### PHYSICAL SCALE REFERENCE:\n"
        "- A ripe {FRUIT} in this image is {SIZE_CM} cm ({SIZE_M} m) wide.\n"
        "- Use this to calibrate the workspace (likely {WORKSPACE}).",
    ),
    (
        "coordinates",
        "### COORDINATE ALIGNMENT:\n"
        "- CAMERA CENTER is (0.0, 0.0, 0.0).\n"
        "- Coordinates X (Horizontal) and Z (Vertical) are relative to center 0.0.",
    ),
    ("depth_line", "- Depth (Y) is absolute meters from camera (approx {DEPTH_RANGE})."),
    ("depth", "{DEPTH}"),
    (
        "robot",
        "### ROBOT: {N} Cartesian arms on a shared rail, ordered left to right along X.\n"
        "Arms cannot pass each other: every fruit on Arm_k must have a smaller X than\n"
        "every fruit on Arm_k+1, or they collide.",
    ),
    ("task_header", "### TASK:"),
    ("task_1", '1. Define "Harvesting Zone" boundaries based on visible {FRUIT}.'),
    ("task_2", "2. {ZONE}"),
    ("task_3", "3. Generate picking waypoints [x, y, z] in METERS for each assigned volume."),
    (
        "output",
        "Output ONLY a JSON object:\n"
        "{\n"
        '  "workspace_metadata": { "detected_width_m": float, "num_arms": {N} },\n'
        '  "picking_order": { "Arm_1": [], ..., "Arm_{N}": [] },\n'
        '  "trajectory_steps_meters": { "Arm_1": [[x,y,z]], ..., "Arm_{N}": [] },\n'
        '  "reasoning": "Explain the scaling and partitioning logic."\n'
        "}",
    ),
)

# Which blocks each ablation variant removes (docs/spec.md section 7).
REMOVED: dict[Variant, frozenset[str]] = {
    "V1": frozenset(),
    "V2": frozenset({"scale"}),
    "V3": frozenset({"role"}),
    "V4": frozenset({"role", "scale", "coordinates", "depth_line", "depth", "robot"}),
    "V5": frozenset({"depth_line", "depth"}),
    "V6": frozenset({"task_2"}),
}

ZONE_TEXT: dict[Zone, str] = {
    "none": "Split the workspace among the {N} arms as you judge best.",
    "x": "Split the workspace into {N} equal segments along X; Arm_k takes segment k from the left.",
    "z": "Split the workspace into {N} equal bands along Z; Arm_k takes band k from the bottom.",
    "grid": (
        "Split the workspace into a grid of {COLS} columns along X by {ROWS} rows along Z, one cell "
        "per arm; Arm_k takes cell k, counting columns from the left and, within a column, rows "
        "from the bottom."
    ),
}

DEPTH_TEXT: dict[DepthMode, str] = {
    "none": "- Depth input: none (RGB image only).",
    "image": (
        "- Depth input: a second image, aligned pixel for pixel with the RGB image, colour-codes "
        "depth from {DEPTH_MIN} m (blue) to {DEPTH_MAX} m (red); black means no reading."
    ),
}


def _version() -> str:
    payload = json.dumps(
        [
            BLOCKS,
            sorted(ZONE_TEXT.items()),
            sorted(DEPTH_TEXT.items()),
            sorted((k, sorted(v)) for k, v in REMOVED.items()),
        ]
    )
    return "fig3-" + hashlib.sha256(payload.encode()).hexdigest()[:12]


TEMPLATE_VERSION = _version()

ARRAY_ROBOT = (
    "### ROBOT: {N} Cartesian arms in {ROWS_R} rows of {COLS_C}: each row is its own rail at its own\n"
    "height and reaches only its band of Z. Within a row the arms are ordered left to right along X\n"
    "and cannot pass each other: every fruit on an arm must have a smaller X than every fruit on\n"
    "the next arm of the same row, or they collide. A fruit outside an arm's Z band is out of its reach.\n"
    "Arms are numbered row by row, bottom row first, left to right:\n"
    "{ARMS}"
)
ARRAY_ARM_LINE = (
    "- Arm_{K}: row {R} of {ROWS_R}, position {C} of {COLS_C}; Z {Z_LO} m to {Z_HI} m; X {X_LO} m to {X_HI} m."
)
ARRAY_TEMPLATE_VERSION = (
    "fig3-array-"
    + hashlib.sha256(json.dumps([TEMPLATE_VERSION, ARRAY_ROBOT, ARRAY_ARM_LINE]).encode()).hexdigest()[:12]
)


@dataclass(frozen=True)
class ArmPlace:
    """Where one arm of an array works: its row and position (1-based) and its Z band and X extent (m)."""

    row: int
    col: int
    z_band: tuple[float, float]
    x_extent: tuple[float, float]


@dataclass(frozen=True)
class Priors:
    """The template's numeric priors: dataset parameters, the paper's numbers by default."""

    fruit_width_cm: tuple[float, float] = (6.0, 10.0)
    workspace_m: tuple[float, float] = (1.0, 5.0)
    depth_m: tuple[float, float] = DEPTH_PRIOR_M


@dataclass(frozen=True)
class PromptSpec:
    crop: str
    arms: int
    variant: Variant = "V1"
    zone: Zone = "none"
    depth: DepthMode = "none"
    priors: Priors = Priors()
    depth_scale_m: tuple[float, float] | None = None  # colour scale of the depth image; None: priors.depth_m
    rows: int = 1  # arm arrays (docs/spec.md section 3.1): the array template when > 1
    places: tuple[ArmPlace, ...] = ()  # one per arm, numbered row by row (rows > 1)

    @property
    def template_version(self) -> str:
        """The version of the template this prompt is rendered from."""
        return TEMPLATE_VERSION if self.rows == 1 else ARRAY_TEMPLATE_VERSION

    @property
    def depth_scale(self) -> tuple[float, float]:
        """The depth image's colour scale, in metres: the prompt's depth range unless set apart."""
        return self.depth_scale_m or self.priors.depth_m


def grid_shape(arms: int) -> tuple[int, int]:
    """(columns, rows) with columns x rows = arms, rows the largest divisor <= sqrt(arms)."""
    rows = max(r for r in range(1, math.isqrt(arms) + 1) if arms % r == 0)
    return arms // rows, rows


def _fmt(x: float, digits: int) -> str:
    return f"{x:.{digits}f}"


def render_text(spec: PromptSpec) -> str:
    """The exact prompt text that is sent."""
    if spec.arms < 1:
        raise ValueError("arms must be at least 1")
    p = spec.priors
    cols, rows = grid_shape(spec.arms)
    values = {
        "{FRUIT}": spec.crop,
        "{N}": str(spec.arms),
        "{SIZE_CM}": f"{p.fruit_width_cm[0]:g}-{p.fruit_width_cm[1]:g}",
        "{SIZE_M}": f"{_fmt(p.fruit_width_cm[0] / 100, 2)}-{_fmt(p.fruit_width_cm[1] / 100, 2)}",
        "{WORKSPACE}": f"{_fmt(p.workspace_m[0], 1)}m to {_fmt(p.workspace_m[1], 1)}m",
        "{DEPTH_RANGE}": f"{_fmt(p.depth_m[0], 1)}m-{_fmt(p.depth_m[1], 1)}m",
        "{COLS}": str(cols),
        "{ROWS}": str(rows),
        "{DEPTH_MIN}": _fmt(spec.depth_scale[0], 1),
        "{DEPTH_MAX}": _fmt(spec.depth_scale[1], 1),
    }
    removed = REMOVED[spec.variant]
    parts = []
    for name, block in BLOCKS:
        if name in removed:
            continue
        text = _array_robot(spec) if name == "robot" and spec.rows > 1 else block
        text = text.replace("{ZONE}", ZONE_TEXT[spec.zone]).replace("{DEPTH}", DEPTH_TEXT[spec.depth])
        for key, val in values.items():
            text = text.replace(key, val)
        parts.append(text)
    return "\n".join(parts)


def _array_robot(spec: PromptSpec) -> str:
    """The robot block of an arm array: the rows, the rule within a row, and one line per arm."""
    if len(spec.places) != spec.arms or spec.arms % spec.rows:
        raise ValueError(f"an array prompt needs one place per arm ({spec.arms} arms in {spec.rows} rows)")
    cols = spec.arms // spec.rows
    lines = []
    for k, p in enumerate(spec.places, start=1):
        line = ARRAY_ARM_LINE.replace("{ROWS_R}", str(spec.rows)).replace("{COLS_C}", str(cols))
        for key, val in (
            ("{K}", str(k)), ("{R}", str(p.row)), ("{C}", str(p.col)),
            ("{Z_LO}", _fmt(p.z_band[0], 2)), ("{Z_HI}", _fmt(p.z_band[1], 2)),
            ("{X_LO}", _fmt(p.x_extent[0], 2)), ("{X_HI}", _fmt(p.x_extent[1], 2)),
        ):  # fmt: skip
            line = line.replace(key, val)
        lines.append(line)
    return (
        ARRAY_ROBOT.replace("{ARMS}", "\n".join(lines))
        .replace("{ROWS_R}", str(spec.rows))
        .replace("{COLS_C}", str(cols))
    )
