"""The `harvestbench` command. Thin: parses flags and calls the library."""

from __future__ import annotations

import json
import re
import sys
from pathlib import Path
from typing import TYPE_CHECKING, Annotated

import typer

from harvestbench import cli_data, cli_runs
from harvestbench import robot as robot_defaults
from harvestbench.cli_common import (
    AccelOpt,
    ArmsOpt,
    DetachOpt,
    GapOpt,
    PadOpt,
    PartitionOpt,
    RowsOpt,
    SpeedOpt,
    check_layout,
    fail,
)
from harvestbench.cli_perceive import perceive_output
from harvestbench.perception.pipeline import DEFAULT_DETECTOR
from harvestbench.robot import RobotConfig
from harvestbench.scene import Scene, SceneError, load_scene

if TYPE_CHECKING:
    from harvestbench.vlm.prompt import PromptSpec

app = typer.Typer(
    help="HarvestBench: can a vision-language model plan a multi-arm fruit harvester?",
    no_args_is_help=True,
    add_completion=False,
    pretty_exceptions_enable=False,
)
app.add_typer(cli_data.data_app, name="data")


@app.command()
def score(
    scene_dir: Annotated[Path, typer.Argument(help="Scene folder (with scene.json).")],
    reply_file: Annotated[Path, typer.Argument(help="Raw model reply (any text), or - for stdin.")],
    arms: ArmsOpt,
    as_json: Annotated[bool, typer.Option("--json", help="Print the docs/spec.md section 6 JSON object.")] = False,
    speed: SpeedOpt = robot_defaults.SPEED,
    accel: AccelOpt = robot_defaults.ACCEL,
    detach_time: DetachOpt = robot_defaults.DETACH_TIME_S,
    min_gap: GapOpt = robot_defaults.MIN_GAP_M,
    padding: PadOpt = robot_defaults.PADDING_M,
    rows: RowsOpt = 1,
    partition: PartitionOpt = "equal_load",
) -> None:
    """Score one reply on one scene (exit 0 for any reply content)."""
    from harvestbench.metrics import score_reply

    check_layout(arms, rows, partition)
    try:
        scene = load_scene(scene_dir)
        scene.check_images()  # every file of the scene, decoded: a broken one is exit 2, never a traceback
    except SceneError as exc:
        raise fail(str(exc)) from None
    if str(reply_file) == "-":
        text = sys.stdin.buffer.read().decode("utf-8", errors="replace")
    else:
        try:
            text = reply_file.read_bytes().decode("utf-8", errors="replace")
        except OSError as exc:
            raise fail(f"{reply_file}: cannot read reply file ({exc.strerror})") from None
    robot = RobotConfig.uniform(arms, speed, accel, detach_time, min_gap, padding, rows, partition)  # type: ignore[arg-type]
    result = score_reply(scene, text, robot)
    out = result.to_score_json()
    if as_json:
        typer.echo(json.dumps(out, allow_nan=False))  # strict JSON (docs/spec.md section 6): every metric is finite
        return
    from rich.console import Console
    from rich.table import Table

    t = Table(title=f"{scene.id} ({arms} arms{f' in {rows} rows' if rows > 1 else ''})", show_header=False)
    for k, v in out.items():
        t.add_row(k, json.dumps(v))
    if result.first_conflict is not None:
        c = result.first_conflict
        t.add_row("first conflict", f"arms {c.left}-{c.right} at t={c.time_s:.3f} s, gap {c.gap_m:.3f} m")
    if result.violation is not None:
        v = result.violation
        t.add_row("order violation", f"{robot.arm_name(v.left - 1)} reaches X={v.left_x:.3f} m, right of "
                  f"{robot.arm_name(v.right - 1)} at X={v.right_x:.3f} m")  # fmt: skip
    for r in result.reach[:5]:
        t.add_row("out of reach", f"{robot.arm_name(r.arm - 1)} waypoint {r.index + 1} at Z={r.z:.3f} m, "
                  f"band {r.band[0]:.3f} to {r.band[1]:.3f} m")  # fmt: skip
    Console().print(t)


@app.command()
def plan(
    scene_dir: Annotated[Path, typer.Argument(help="Scene folder (with scene.json).")],
    planner: Annotated[
        str, typer.Option(help="A planner of the planner table: optimal, zone, greedy, xzone-bottom-up, traditional.")
    ] = "optimal",
    arms: ArmsOpt = 3,
    out: Annotated[Path, typer.Option(help="Where to write the plan JSON.")] = Path("plan.json"),
    time_limit: Annotated[
        float, typer.Option("--time-limit", min=0.01, help="Deterministic work budget (units of about 1 s of a core).")
    ] = 10.0,
    wall_limit: Annotated[
        float | None, typer.Option("--wall-limit", min=0.01, help="Wall-clock safety stop, s (default 10x the budget).")
    ] = None,
    threads: Annotated[int, typer.Option(min=1, max=64, help="CP-SAT workers (part of the budget).")] = 1,
    plot: Annotated[Path | None, typer.Option(help="Also draw the plan (PNG or PDF).")] = None,
    speed: SpeedOpt = robot_defaults.SPEED,
    accel: AccelOpt = robot_defaults.ACCEL,
    detach_time: DetachOpt = robot_defaults.DETACH_TIME_S,
    min_gap: GapOpt = robot_defaults.MIN_GAP_M,
    padding: PadOpt = robot_defaults.PADDING_M,
    rows: RowsOpt = 1,
    partition: PartitionOpt = "equal_load",
) -> None:
    """Plan a scene with a planner that needs no model (the planner table); write the plan JSON."""
    from harvestbench.methods import PLANNERS, PlanOptions
    from harvestbench.metrics import detach_times_for, score_plan

    check_layout(arms, rows, partition)
    if planner not in PLANNERS:
        raise typer.BadParameter(f"expected one of {', '.join(PLANNERS)}", param_hint="--planner")
    try:
        scene = load_scene(scene_dir)
        scene.check_images()
    except SceneError as exc:
        raise fail(str(exc)) from None
    robot = RobotConfig.uniform(arms, speed, accel, detach_time, min_gap, padding, rows, partition)  # type: ignore[arg-type]
    opts = PlanOptions(time_limit_s=time_limit, threads=threads, wall_limit_s=wall_limit)
    try:
        planned = PLANNERS[planner].plan(scene, robot, opts)
    except SceneError as exc:  # e.g. a perceiving planner on a scene without depth
        raise fail(str(exc)) from None
    result = planned.result
    doc = result.plan.to_json()
    doc["solver"] = result.report.to_json()
    doc.update({k: v for k, v in planned.extra.items() if k not in doc})  # e.g. the Traditional perception
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(json.dumps(doc, indent=1) + "\n", encoding="utf-8")
    s = score_plan(scene, result.plan, robot)
    r = result.report
    # a gap is printed only where a proven bound exists (not for heuristics that prove nothing)
    proof = f", gap {r.gap:.1%} to a proven bound" if r.bound_valid else ""
    if r.proof_time_s is not None:
        proof += f", makespan proven in {r.proof_time_s:.2f} s"
    typer.echo(
        f"{planner}: {r.status}, makespan {s.makespan_s:.2f} s, distance {s.trajectory_distance_m:.2f} m, "
        f"picked {r.n_picked}/{r.n_fruit}, collision {s.kinematic_collision}{proof}, "
        f"{r.solve_time_s:.2f} s, {r.work_units:.2f} work units, stopped by {r.stopped_by} -> {out}"
    )
    if r.note:
        typer.echo(f"note: {r.note}")
    if plot is not None:
        from harvestbench.planners import Instance
        from harvestbench.report.plan_plot import plot_plan

        inst = Instance.from_scene(scene, robot)
        plot_plan(
            result.plan,
            scene.centers,
            list(inst.homes),
            robot,
            inst.workspace.y_retract,
            plot,
            f"{scene.id}: {planner}, {arms} arms" + (f" in {rows} rows ({partition})" if rows > 1 else ""),
            detach_times_for(result.plan, scene, robot),
        )
        typer.echo(f"plot: {plot}")


VariantOpt = Annotated[str, typer.Option(help="Prompt variant V1..V6 (V1 = the full prompt).")]
ZoneOpt = Annotated[str, typer.Option(help="Zone strategy: none, x, z or grid.")]
DepthModeOpt = Annotated[str, typer.Option(help="Depth given to the model: none or image.")]


def _scene_and_spec(
    scene_dir: Path, arms: int, variant: str, zone: str, depth: str, rows: int = 1, partition: str = "equal_load",
    padding: float = robot_defaults.PADDING_M,
) -> tuple[Scene, PromptSpec]:  # fmt: skip
    """The scene and the prompt options of `prompt` and `ask`, checked (bad flags, bad scene: exit 2)."""
    check_layout(arms, rows, partition)
    from harvestbench.vlm.prompt import DEPTH_MODES, VARIANTS, ZONES
    from harvestbench.vlm.route import prompt_spec

    try:  # every file the command will use is checked before anything is printed or sent
        scene = load_scene(scene_dir)
        scene.check_images()
        if depth == "image" and scene.depth is None:
            raise SceneError(f"{scene.path('scene.json')}: depth: the scene has no depth file for --depth image")
    except SceneError as exc:
        raise fail(str(exc)) from None
    if variant not in VARIANTS:
        raise typer.BadParameter(f"expected one of {', '.join(VARIANTS)}", param_hint="--variant")
    if zone not in ZONES:
        raise typer.BadParameter(f"expected one of {', '.join(ZONES)}", param_hint="--zone")
    if depth not in DEPTH_MODES:
        raise typer.BadParameter(f"expected one of {', '.join(DEPTH_MODES)}", param_hint="--depth")
    try:
        return scene, prompt_spec(scene, arms, variant, zone, depth, rows, partition, padding)
    except ValueError as exc:  # an unknown crop
        raise fail(f"{scene_dir / 'scene.json'}: crop: {exc}") from None


@app.command()
def prompt(
    scene_dir: Annotated[Path, typer.Argument(help="Scene folder (with scene.json).")],
    arms: ArmsOpt = 3,
    variant: VariantOpt = "V1",
    zone: ZoneOpt = "none",
    depth: DepthModeOpt = "none",
    save_images: Annotated[Path | None, typer.Option(help="Save the exact images that would be sent.")] = None,
    rows: RowsOpt = 1,
    partition: PartitionOpt = "equal_load",
    padding: PadOpt = robot_defaults.PADDING_M,
) -> None:
    """Print the exact prompt text that would be sent (no model is called)."""
    from harvestbench.vlm.images import ImageLimits
    from harvestbench.vlm.prompt import render_text
    from harvestbench.vlm.route import scene_images

    scene, spec = _scene_and_spec(scene_dir, arms, variant, zone, depth, rows, partition, padding)
    try:  # the images are built before anything is printed
        images = scene_images(scene, spec, ImageLimits()) if save_images is not None else ()
    except SceneError as exc:
        raise fail(str(exc)) from None
    typer.echo(render_text(spec))
    if save_images is not None:
        save_images.mkdir(parents=True, exist_ok=True)
        for img in images:
            ext = "png" if img.mime == "image/png" else "jpg"
            path = save_images / f"{img.role}.{ext}"
            path.write_bytes(img.data)
            typer.echo(f"image: {path} ({img.width}x{img.height}, sha256 {img.sha256[:16]})", err=True)
    typer.echo(f"template version: {spec.template_version}", err=True)


@app.command()
def ask(
    scene_dir: Annotated[Path, typer.Argument(help="Scene folder (with scene.json).")],
    model: Annotated[str, typer.Option(help="Registry name, or openai-compatible:<model-id>.")],
    arms: ArmsOpt = 3,
    variant: VariantOpt = "V1",
    zone: ZoneOpt = "none",
    depth: DepthModeOpt = "none",
    base_url: Annotated[str | None, typer.Option(help="Server base URL (any provider).")] = None,
    as_json: Annotated[bool, typer.Option("--json", help="Print the record as one JSON line.")] = False,
    no_cache: Annotated[bool, typer.Option("--no-cache", help="Always call the model.")] = False,
    cache: Annotated[Path | None, typer.Option(help="Response cache (SQLite) path.")] = None,
    registry: Annotated[Path | None, typer.Option(help="Model registry YAML, merged over the shipped one.")] = None,
    weights: Annotated[Path | None, typer.Option(help="Weights folder of a transformers model.")] = None,
    max_attempts: Annotated[int, typer.Option(min=1, max=20, help="Attempts before an error record.")] = 5,
    timeout: Annotated[
        float, typer.Option(min=0.1, help="Wall-clock deadline per call (connect, wait, body), s.")
    ] = 120.0,
    lift_depth: Annotated[
        bool, typer.Option("--lift-depth", help="Also score the plan with waypoints lifted onto the depth image.")
    ] = False,
    speed: SpeedOpt = robot_defaults.SPEED,
    accel: AccelOpt = robot_defaults.ACCEL,
    detach_time: DetachOpt = robot_defaults.DETACH_TIME_S,
    min_gap: GapOpt = robot_defaults.MIN_GAP_M,
    padding: PadOpt = robot_defaults.PADDING_M,
    rows: RowsOpt = 1,
    partition: PartitionOpt = "equal_load",
) -> None:
    """One model call (or cache hit) for one scene, through the run's executor; prints its record.

    Exit status 3 when no usable reply came (the record has status error, its kind and reason)."""
    import asyncio

    from harvestbench.data.samples import Sample
    from harvestbench.data.suites import fruit_group
    from harvestbench.experiments.config import EXIT_ERRORS, RunConfig
    from harvestbench.experiments.executors.local import RunContext, SceneCache, model_samples
    from harvestbench.records import Record, RobotParams
    from harvestbench.vlm.registry import load_registry, resolve_model

    scene, _ = _scene_and_spec(scene_dir, arms, variant, zone, depth, rows, partition, padding)
    try:
        entry = resolve_model(model, load_registry(registry), base_url)
        entry = entry.model_copy(update={"weights": str(weights)}) if weights is not None else entry
    except (KeyError, ValueError) as exc:
        raise fail(str(exc).strip('"')) from None
    if (why := entry.unavailable()) is not None:
        raise fail(f"{model}: {why}")
    robot = RobotParams(speed=speed, accel=accel, detach_time_s=detach_time, min_gap_m=min_gap, padding_m=padding)
    cfg = RunConfig(name="ask", datasets=[str(scene_dir)], max_attempts=max_attempts, timeout_s=timeout,
                    lift_depth=lift_depth, robot=robot)  # fmt: skip
    sample = Sample.of("ask", str(scene_dir), scene.id, fruit_group(len(scene.fruits)), entry.name, "model",
                    variant, zone, depth, arms, 0, rows, partition,  # type: ignore[arg-type]
                    entry.response_format)  # fmt: skip
    out: list[Record] = []
    ctx = RunContext(cfg, {entry.name: entry}, use_cache=not no_cache, cache_path=cache)
    asyncio.run(model_samples([sample], ctx, out.append, SceneCache()))
    typer.echo(json.dumps(out[0].to_json(), indent=None if as_json else 1))
    if out[0].status == "error":
        typer.echo(f"error: no usable reply ({out[0].error_kind}): {out[0].error}", err=True)
        raise typer.Exit(EXIT_ERRORS)


def _parse_float_range(text: str) -> tuple[float, float]:
    m = re.fullmatch(r"\s*([0-9.]+)\s*-\s*([0-9.]+)\s*", text)
    if not m or not 0 <= float(m.group(1)) < float(m.group(2)):
        raise ValueError(f"expected a range LOW-HIGH such as 0.25-6.0, got {text!r}")
    return float(m.group(1)), float(m.group(2))


@app.command()
def perceive(
    scene_dir: Annotated[
        Path, typer.Argument(help="Scene folder (needs a depth image), or a folder of scene folders (pooled).")
    ],
    detector: Annotated[
        str,
        typer.Option(
            help="A detector of the detector table: shape+color (the default: no weights; shape + depth, plus "
            "depth-gated colour detections), shape, color, or an open-vocabulary detector: grounding-dino, owlv2, "
            "owlvit, open-vocab (any zero-shot detection checkpoint)."
        ),
    ] = DEFAULT_DETECTOR,
    segmenter: Annotated[str, typer.Option(help="A segmenter of the segmenter table: box or sam2.")] = "box",
    weights: Annotated[
        str | None, typer.Option(help="Detector weights folder or cached model id (open-vocabulary detectors).")
    ] = None,
    sam2_weights: Annotated[str | None, typer.Option(help="SAM2 weights folder or cached model id.")] = None,
    box_threshold: Annotated[float, typer.Option(min=0, max=1, help="Open-vocabulary box confidence.")] = 0.3,
    text_threshold: Annotated[float, typer.Option(min=0, max=1, help="GroundingDINO text threshold.")] = 0.25,
    nms_iou: Annotated[float, typer.Option(min=0, max=1, help="Open-vocabulary NMS IoU.")] = 0.789,
    as_json: Annotated[bool, typer.Option("--json", help="Print one JSON object.")] = False,
    plot: Annotated[Path | None, typer.Option(help="Draw detections and ground truth to this PNG.")] = None,
    eps: Annotated[float, typer.Option(min=1e-4, help="DBSCAN neighbourhood radius, m.")] = 0.04,
    min_points: Annotated[int, typer.Option(min=1, help="DBSCAN minimum points.")] = 10,
    depth_range: Annotated[str, typer.Option(help="Valid depth d_min-d_max, m.")] = "0.25-6.0",
) -> None:
    """Detect, segment and lift the scene's fruit to 3D; with ground truth, report accuracy."""
    from pydantic import ValidationError

    from harvestbench.perception.config import PerceptionConfig
    from harvestbench.perception.lift import LiftParams
    from harvestbench.perception.pipeline import accuracy, region_precision
    from harvestbench.perception.pipeline import perceive as run_perception
    from harvestbench.perception.traditional import load_pipeline
    from harvestbench.perception.weights import WeightsError

    single = (scene_dir / "scene.json").is_file() or not scene_dir.is_dir()
    folders = [scene_dir] if single else sorted(p.parent for p in scene_dir.glob("*/scene.json"))
    if not folders:
        raise fail(f"{scene_dir}: no scene.json here, and no scene folders (*/scene.json) inside")
    outs, accs, regions = [], [], []
    try:
        cfg = PerceptionConfig(
            detector=detector, segmenter=segmenter, weights=weights, sam2_weights=sam2_weights,
            box_threshold=box_threshold, text_threshold=text_threshold, nms_iou=nms_iou,
        )  # fmt: skip
        d_min, d_max = _parse_float_range(depth_range)
        for folder in folders:
            scene = load_scene(folder)
            scene.check_images()
            det, seg = load_pipeline(cfg, scene)
            params = LiftParams.for_crop(scene.crop, eps_m=eps, min_points=min_points, d_min_m=d_min, d_max_m=d_max)
            result = run_perception(scene, det, seg, params)
            acc, region = accuracy(result, scene), region_precision(result, scene)
            accs.append(acc)
            regions.append(region)
            outs.append((scene, result, acc, region))
    except ValidationError as exc:
        raise fail("; ".join(str(e["msg"]).removeprefix("Value error, ") for e in exc.errors())) from None
    except (SceneError, WeightsError, ValueError) as exc:
        raise fail(str(exc)) from None
    if plot is not None and single:
        from harvestbench.report.perception_plot import plot_perception

        plot_perception(outs[0][0], outs[0][1], plot)
    perceive_output(outs, accs, regions, cfg.label, detector, segmenter, scene_dir, single, as_json)


app.command("run")(cli_runs.run_cmd)
app.command("report")(cli_runs.report_cmd)
app.command("rescore")(cli_runs.rescore_cmd)
app.command("demo")(cli_runs.demo)
app.command("env")(cli_runs.env_cmd)


def main() -> None:
    app()


if __name__ == "__main__":
    main()
