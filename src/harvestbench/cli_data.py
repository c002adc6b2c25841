"""`harvestbench data`: synthetic orchards, built-in suites, real-data importers."""

from __future__ import annotations

import re
from pathlib import Path
from typing import Annotated

import typer

from harvestbench.cli_common import fail
from harvestbench.scene import SceneError, load_scene

data_app = typer.Typer(
    help="Scene data: synthetic orchards, built-in suites, real-data importers.", no_args_is_help=True
)


def _parse_range(text: str) -> tuple[int, int]:
    m = re.fullmatch(r"\s*(\d+)\s*(?:-\s*(\d+))?\s*", text)
    if not m:
        raise typer.BadParameter(f"expected MIN-MAX such as 5-10, got {text!r}")
    lo = int(m.group(1))
    hi = int(m.group(2)) if m.group(2) else lo
    if lo < 1 or hi < lo:
        raise typer.BadParameter(f"expected 1 <= MIN <= MAX, got {text!r}")
    return lo, hi


def _parse_size(text: str) -> tuple[int, int]:
    m = re.fullmatch(r"\s*(\d+)\s*[xX]\s*(\d+)\s*", text)
    if not m or not (64 <= int(m.group(1)) <= 8192 and 64 <= int(m.group(2)) <= 8192):
        raise typer.BadParameter(f"expected WIDTHxHEIGHT between 64 and 8192, such as 640x480, got {text!r}")
    return int(m.group(1)), int(m.group(2))


@data_app.command("synth")
def data_synth(
    out: Annotated[Path, typer.Argument(help="Folder to write scene folders into.")],
    crop: Annotated[str, typer.Option(help="apple or citrus.")] = "apple",
    n: Annotated[int, typer.Option("--n", min=1, help="Number of scenes.")] = 10,
    seed: Annotated[int, typer.Option(help="Random seed (output is deterministic per seed).")] = 0,
    fruits: Annotated[str, typer.Option(help="Visible fruit per scene, MIN-MAX.")] = "2-16",
    size: Annotated[str, typer.Option(help="Image size WIDTHxHEIGHT.")] = "640x480",
    canopy: Annotated[
        float | None,
        typer.Option(min=0.2, max=4.0, help="Canopy height in metres, for arm arrays (a taller --size shows more)."),
    ] = None,
) -> None:
    """Write synthetic RGB-D orchard scenes with exact ground truth."""
    from rich.progress import Progress

    from harvestbench.crops import CROPS
    from harvestbench.data.suites import write_synthetic_scene
    from harvestbench.data.synth import SynthConfig

    if crop not in CROPS:
        raise typer.BadParameter(f"crop must be one of {', '.join(CROPS)}, got {crop!r}", param_hint="--crop")
    lo, hi = _parse_range(fruits)
    w, h = _parse_size(size)
    cfg = SynthConfig(crop=crop, fruits=(lo, hi), width=w, height=h, canopy_m=canopy)
    with Progress(transient=True) as progress:
        task = progress.add_task(f"rendering {crop} scenes", total=n)
        for i in range(n):
            sid = f"synthetic-{crop}-s{seed}-{i:04d}"
            write_synthetic_scene(cfg, seed, i, sid, out / sid)
            progress.advance(task)
    typer.echo(f"wrote {n} scenes to {out}")


@data_app.command("suite")
def data_suite(
    name: Annotated[str, typer.Argument(help="synthetic-apple, synthetic-citrus or synthetic-apple-tall.")],
    limit: Annotated[int | None, typer.Option(min=1, help="Only the first N scenes.")] = None,
) -> None:
    """Generate (once) a built-in suite and print its folder."""
    from harvestbench.data.suites import SUITES, ensure_suite, suite_dir

    if name not in SUITES:
        raise fail(f"unknown suite {name!r}; built-in suites: {', '.join(SUITES)}")
    paths = ensure_suite(name, limit)
    typer.echo(f"{len(paths)} scenes in {suite_dir(name)}")


@data_app.command("import")
def data_import(
    kind: Annotated[str, typer.Argument(help="ak-fuji, voc or coco.")],
    src: Annotated[Path, typer.Argument(help="The dataset folder.")],
    out: Annotated[Path, typer.Argument(help="Folder to write scene folders into.")],
    crop: Annotated[str, typer.Option(help="apple or citrus (voc, coco).")] = "apple",
    fruit_labels: Annotated[
        str | None, typer.Option(help="Comma-separated labels that are fruit; others become distractors.")
    ] = None,
) -> None:
    """Turn a real RGB-D dataset into scene folders (centres lifted from depth inside each box)."""
    from harvestbench.data import importers
    from harvestbench.data.akfuji import import_ak_fuji

    labels = None if fruit_labels is None else {x.strip() for x in fruit_labels.split(",") if x.strip()}
    try:
        if kind == "ak-fuji":
            paths = import_ak_fuji(src, out)
        elif kind == "voc":
            paths = importers.import_voc(src, out, crop, labels)
        elif kind == "coco":
            paths = importers.import_coco(src, out, crop, labels)
        else:
            raise fail(f"unknown dataset kind {kind!r}; choose ak-fuji, voc or coco")
    except SceneError as exc:
        raise fail(str(exc)) from None
    for p in paths:
        scene = load_scene(p)
        typer.echo(f"{p}: {len(scene.fruits)} fruit, {len(scene.distractors)} distractors")
    typer.echo(f"wrote {len(paths)} scenes to {out}")
