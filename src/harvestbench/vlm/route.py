"""From a scene to a model request: the prompt with the scene's priors, the images, the cache key."""

from __future__ import annotations

import dataclasses
import os
from collections import OrderedDict
from typing import Any

from harvestbench.crops import crop_profile
from harvestbench.robot import PADDING_M, RobotConfig, band_bounds
from harvestbench.scene import Scene, metres_range
from harvestbench.vlm.cache import cache_key
from harvestbench.vlm.images import ImageLimits, colorize_depth, encode_image
from harvestbench.vlm.plan_schema import plan_schema
from harvestbench.vlm.prompt import ArmPlace, Priors, PromptSpec, render_text
from harvestbench.vlm.registry import ModelEntry
from harvestbench.vlm.types import ImagePart, ModelRequest


def scene_priors(scene: Scene) -> Priors:
    """The template's numeric priors from the scene's dataset (docs/spec.md section 7): `source.depth_prior_m`
    and the crop's diameter range (`source.diameter_prior_m` where the dataset states its own);
    the paper's numbers only where the scene gives none."""
    default = Priors()
    depth = scene.depth_prior()
    diameter = metres_range(scene.source.get("diameter_prior_m")) or crop_profile(scene.crop).diameter_range_m
    width = (round(diameter[0] * 100, 1), round(diameter[1] * 100, 1))
    return Priors(fruit_width_cm=width, workspace_m=default.workspace_m, depth_m=depth)


def prompt_spec(
    scene: Scene, arms: int, variant: str = "V1", zone: str = "none", depth: str = "none", rows: int = 1,
    partition: str = "equal_load", padding_m: float = PADDING_M,
) -> PromptSpec:  # fmt: skip
    """The prompt options of one sample, with the scene's priors; the depth image's colour scale
    is the same depth range the prompt states. An arm array (`rows` > 1) gets each arm's place:
    its row's Z band (docs/spec.md section 3.1) and its equal share of the workspace's X extent."""
    priors = scene_priors(scene)
    places: tuple[ArmPlace, ...] = ()
    if rows > 1:
        robot = RobotConfig(arms, rows=rows, partition=partition, padding_m=padding_m)  # type: ignore[arg-type]
        ws = scene.workspace(padding_m)
        bands = band_bounds(ws, robot, [c[2] for c in scene.centers])
        w = ws.width / robot.cols
        places = tuple(
            ArmPlace(r + 1, c + 1, bands[r], (ws.x_min + c * w, ws.x_min + (c + 1) * w))
            for r in range(rows)
            for c in range(robot.cols)
        )
    return PromptSpec(
        scene.crop,
        arms,
        variant,  # type: ignore[arg-type]
        zone,  # type: ignore[arg-type]
        depth,  # type: ignore[arg-type]
        priors=priors,
        rows=rows,
        places=places,
    )


def scene_images(scene: Scene, spec: PromptSpec, limits: ImageLimits) -> tuple[ImagePart, ...]:
    """The RGB image, and the colourised depth image when the prompt says one is attached.

    Encoded images are kept for the most recently used scenes (`ENCODED`), so the variants,
    repeats and models of one scene encode its images once; a scene not loaded from a folder is
    encoded each time."""
    scale = spec.depth_scale if spec.depth == "image" else None
    if scene.root is None:
        return _encode(scene, scale, limits)
    key = (str(scene.root), scene.image, scene.depth, scale, limits)
    hit = ENCODED.get(key)
    if hit is None:
        hit = ENCODED.put(key, _encode(scene, scale, limits))
    return hit


class EncodedImages:
    """A least-recently-used cache of encoded images per (scene, image settings), of `size`
    entries (`HARVESTBENCH_ENCODED_SCENES` in the environment, default 32: a few hundred MB
    even for large real images, and every model, variant and repeat of the scenes in flight)."""

    def __init__(self, size: int) -> None:
        self.size = size
        self._items: OrderedDict[tuple[Any, ...], tuple[ImagePart, ...]] = OrderedDict()

    def get(self, key: tuple[Any, ...]) -> tuple[ImagePart, ...] | None:
        hit = self._items.get(key)
        if hit is not None:
            self._items.move_to_end(key)
        return hit

    def put(self, key: tuple[Any, ...], images: tuple[ImagePart, ...]) -> tuple[ImagePart, ...]:
        self._items[key] = images
        while len(self._items) > max(1, self.size):
            self._items.popitem(last=False)
        return images

    def __len__(self) -> int:
        return len(self._items)


ENCODED = EncodedImages(int(os.environ.get("HARVESTBENCH_ENCODED_SCENES", "32")))


def _encode(scene: Scene, scale: tuple[float, float] | None, limits: ImageLimits) -> tuple[ImagePart, ...]:
    images = [encode_image(scene.rgb(), limits, "rgb")]
    if scale is not None:
        depth = scene.depth_m()
        if depth is None:
            raise ValueError(f"scene {scene.id} has no depth image for --depth image")
        images.append(encode_image(colorize_depth(depth, *scale), limits, "depth"))
    return tuple(images)


def build_request(
    scene: Scene,
    entry: ModelEntry,
    spec: PromptSpec,
    limits: ImageLimits,
    timeout_s: float = 120.0,
    repeat: int = 0,
    response_format: str = "free",
    identity: str | None = None,
) -> ModelRequest:
    """A sample's request; with `response_format` `json_schema` the reply is constrained to the
    plan schema of the prompt's arm count (`vlm.plan_schema`), which enters the cache key;
    `identity`: the provider's (its weights fingerprint), part of the cache key."""
    req = ModelRequest(
        model_id=entry.model_id,
        text=render_text(spec),
        images=scene_images(scene, spec, limits),
        params=entry.generation(),
        base_url=entry.base_url,
        timeout_s=timeout_s,
        tag=scene.id,
        response_schema=plan_schema(spec.arms) if response_format == "json_schema" else None,
    )
    key = cache_key(entry.provider, req, spec.template_version, repeat, identity)
    return dataclasses.replace(req, cache_key=key)
