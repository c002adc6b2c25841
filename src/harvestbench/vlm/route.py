"""From a scene to a model request, and from an outcome to a scored record."""

from __future__ import annotations

import math
from typing import Any

from harvestbench.crops import crop_profile
from harvestbench.metrics import SceneScore, score_plan
from harvestbench.plan import ParseResult, parse_reply
from harvestbench.robot import RobotConfig
from harvestbench.scene import Scene
from harvestbench.vlm.cache import cache_key
from harvestbench.vlm.images import ImageLimits, colorize_depth, encode_image
from harvestbench.vlm.lift import lift_plan
from harvestbench.vlm.prompt import TEMPLATE_VERSION, Priors, PromptSpec, render_text
from harvestbench.vlm.query import Outcome
from harvestbench.vlm.registry import ModelEntry
from harvestbench.vlm.types import ImagePart, ModelRequest


def _range(value: Any) -> tuple[float, float] | None:
    if (
        isinstance(value, list | tuple)
        and len(value) == 2
        and all(isinstance(v, int | float) and not isinstance(v, bool) and math.isfinite(v) for v in value)
        and 0 < value[0] < value[1]
    ):
        return float(value[0]), float(value[1])
    return None


def scene_priors(scene: Scene) -> Priors:
    """The template's numeric priors from the scene's dataset (SPEC 7): `source.depth_prior_m`
    and the crop's diameter range (`source.diameter_prior_m` where the dataset states its own);
    the paper's numbers only where the scene gives none."""
    default = Priors()
    depth = _range(scene.source.get("depth_prior_m")) or default.depth_m
    diameter = _range(scene.source.get("diameter_prior_m")) or crop_profile(scene.crop).diameter_range_m
    width = (round(diameter[0] * 100, 1), round(diameter[1] * 100, 1))
    return Priors(fruit_width_cm=width, workspace_m=default.workspace_m, depth_m=depth)


def prompt_spec(scene: Scene, arms: int, variant: str = "V1", zone: str = "none", depth: str = "none") -> PromptSpec:
    """The prompt options of one sample, with the scene's priors; the depth image's colour scale
    is the same depth range the prompt states."""
    priors = scene_priors(scene)
    return PromptSpec(
        scene.crop,
        arms,
        variant,  # type: ignore[arg-type]
        zone,  # type: ignore[arg-type]
        depth,  # type: ignore[arg-type]
        priors=priors,
    )


def scene_images(scene: Scene, spec: PromptSpec, limits: ImageLimits) -> tuple[ImagePart, ...]:
    """The RGB image, and the colourised depth image when the prompt says one is attached."""
    images = [encode_image(scene.rgb(), limits, "rgb")]
    if spec.depth == "image":
        depth = scene.depth_m()
        if depth is None:
            raise ValueError(f"scene {scene.id} has no depth image for --depth image")
        lo, hi = spec.depth_scale
        images.append(encode_image(colorize_depth(depth, lo, hi), limits, "depth"))
    return tuple(images)


def build_request(
    scene: Scene, entry: ModelEntry, spec: PromptSpec, limits: ImageLimits, timeout_s: float = 120.0, repeat: int = 0
) -> ModelRequest:
    req = ModelRequest(
        model_id=entry.model_id,
        text=render_text(spec),
        images=scene_images(scene, spec, limits),
        params=entry.generation(),
        base_url=entry.base_url,
        timeout_s=timeout_s,
        tag=scene.id,
    )
    key = cache_key(entry.provider, req, TEMPLATE_VERSION, repeat)
    return ModelRequest(req.model_id, req.text, req.images, req.params, req.base_url, req.timeout_s, req.tag, key)


def metrics_record(score: SceneScore) -> dict[str, Any]:
    """SPEC 6 keys, the extended metrics, and the per-fruit errors that aggregation needs."""
    return {
        **score.to_record(),
        "lateral_errors_m": list(score.lateral_errors_m),
        "depth_errors_m": list(score.depth_errors_m),
    }


def ask_record(
    scene: Scene, entry: ModelEntry, outcome: Outcome, robot: RobotConfig, lift_depth: bool = False
) -> dict[str, Any]:
    """The record of one model call, scored once (SPEC 8).

    A call that got a reply is `done`, whatever the reply says (one that does not parse is a
    model failure, counted in the parse-failure rate). A call that got no usable reply is
    `error`: it has no metrics, names the error's kind and reason, and takes part in no
    aggregate. With `lift_depth`, `metrics_depth_lifted` scores the same plan with depth-lifted
    waypoints (its own result, never mixed into `metrics`)."""
    u = outcome.usage
    cost = None if not u.known else entry.price_per_mtok.cost(u.input_tokens or 0, u.output_tokens or 0)
    base: dict[str, Any] = {
        "scene": scene.id,
        "model": entry.name,
        "usage": u.to_json(),
        "latency_s": outcome.latency_s,
        "cost_usd": cost,
        "cached": outcome.cached,
        "attempts": outcome.attempts,
        "template_version": TEMPLATE_VERSION,
    }
    if outcome.reply is None:
        return {
            **base,
            "status": "error",
            "error_kind": outcome.error_kind or "internal",
            "error": outcome.error or "no reply",
            "reply": None,
            "parse_status": None,
            "metrics": None,
            "finish_reason": None,
            "request_id": None,
        }
    reply = outcome.reply.text
    parsed = parse_reply(reply, robot.num_arms)
    score = score_plan(scene, parsed, robot)
    return {
        **base,
        "status": "done",
        "error_kind": None,
        "error": None,
        "reply": reply,
        "parse_status": score.parse_status,
        "metrics": metrics_record(score),
        "finish_reason": outcome.reply.finish_reason,
        "request_id": outcome.reply.request_id,
        **({"metrics_depth_lifted": _lifted(scene, parsed, robot)} if lift_depth else {}),
    }


def _lifted(scene: Scene, parsed: ParseResult, robot: RobotConfig) -> dict[str, Any] | None:
    score = lifted_score(scene, parsed, robot)
    return None if score is None else metrics_record(score)


def lifted_score(scene: Scene, parsed: ParseResult, robot: RobotConfig) -> SceneScore | None:
    """The plan's score with every waypoint lifted onto the depth image (None without depth)."""
    depth = scene.depth_m()
    if depth is None:
        return None
    radius = sum(f.diameter_m for f in scene.fruits) / (2 * len(scene.fruits))
    lifted = ParseResult(
        lift_plan(parsed.plan, depth, scene.camera, radius),
        parsed.status,
        parsed.dropped_waypoints,
        parsed.dropped_arms,
    )
    return score_plan(scene, lifted, robot)
