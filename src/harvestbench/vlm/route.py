"""From a scene to a model request, and from an outcome to a scored record."""

from __future__ import annotations

from typing import Any

from harvestbench.metrics import SceneScore, score_plan
from harvestbench.plan import ParseResult, parse_reply
from harvestbench.robot import RobotConfig
from harvestbench.scene import Scene
from harvestbench.vlm.cache import cache_key
from harvestbench.vlm.images import ImageLimits, colorize_depth, encode_image
from harvestbench.vlm.lift import lift_plan
from harvestbench.vlm.prompt import TEMPLATE_VERSION, PromptSpec, render_text
from harvestbench.vlm.query import Outcome
from harvestbench.vlm.registry import ModelEntry
from harvestbench.vlm.types import ImagePart, ModelRequest


def scene_images(scene: Scene, spec: PromptSpec, limits: ImageLimits) -> tuple[ImagePart, ...]:
    """The RGB image, and the colourised depth image when the prompt says one is attached."""
    images = [encode_image(scene.rgb(), limits, "rgb")]
    if spec.depth == "image":
        depth = scene.depth_m()
        if depth is None:
            raise ValueError(f"scene {scene.id} has no depth image for --depth image")
        lo, hi = spec.depth_scale_m
        images.append(encode_image(colorize_depth(depth, lo, hi), limits, "depth"))
    return tuple(images)


def build_request(
    scene: Scene, entry: ModelEntry, spec: PromptSpec, limits: ImageLimits, timeout_s: float = 120.0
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
    key = cache_key(entry.provider, req, TEMPLATE_VERSION)
    return ModelRequest(req.model_id, req.text, req.images, req.params, req.base_url, req.timeout_s, req.tag, key)


def ask_record(
    scene: Scene, entry: ModelEntry, outcome: Outcome, robot: RobotConfig, lift_depth: bool = False
) -> dict[str, Any]:
    """The `harvestbench ask` record: reply, parse status, SPEC 6 metrics, usage, latency, cost.

    With `lift_depth`, `metrics_depth_lifted` scores the same plan with depth-lifted waypoints
    (its own result, never mixed into `metrics`)."""
    reply = outcome.reply.text if outcome.reply is not None else ""
    parsed = parse_reply(reply, robot.num_arms)
    score = score_plan(scene, parsed, robot)
    u = outcome.usage
    cost = entry.price_per_mtok.cost(u.input_tokens, u.output_tokens)
    return {
        "scene": scene.id,
        "model": entry.name,
        "reply": reply,
        "parse_status": score.parse_status,
        "metrics": score.to_score_json(),
        "usage": {
            "input_tokens": u.input_tokens,
            "output_tokens": u.output_tokens,
            "reasoning_tokens": u.reasoning_tokens,
            "total_tokens": u.total_tokens,
        },
        "latency_s": outcome.latency_s,
        "cost_usd": cost,
        "cached": outcome.cached,
        "attempts": outcome.attempts,
        "finish_reason": outcome.reply.finish_reason if outcome.reply is not None else None,
        "request_id": outcome.reply.request_id if outcome.reply is not None else None,
        "error": outcome.error,
        "template_version": TEMPLATE_VERSION,
        **({"metrics_depth_lifted": _lifted(scene, parsed, robot)} if lift_depth else {}),
    }


def _lifted(scene: Scene, parsed: ParseResult, robot: RobotConfig) -> dict[str, Any] | None:
    score = lifted_score(scene, parsed, robot)
    return None if score is None else score.to_score_json()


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
