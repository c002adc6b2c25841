"""From a scene to a model request: the prompt with the scene's priors, the images, the cache key."""

from __future__ import annotations

import os
from collections import OrderedDict
from typing import Any

from harvestbench.crops import crop_profile
from harvestbench.scene import Scene, metres_range
from harvestbench.vlm.cache import cache_key
from harvestbench.vlm.images import ImageLimits, colorize_depth, encode_image
from harvestbench.vlm.prompt import TEMPLATE_VERSION, Priors, PromptSpec, render_text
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
    identity: str | None = None,
) -> ModelRequest:
    """`identity`: the provider's (its weights fingerprint), part of the cache key."""
    req = ModelRequest(
        model_id=entry.model_id,
        text=render_text(spec),
        images=scene_images(scene, spec, limits),
        params=entry.generation(),
        base_url=entry.base_url,
        timeout_s=timeout_s,
        tag=scene.id,
    )
    key = cache_key(entry.provider, req, TEMPLATE_VERSION, repeat, identity)
    return ModelRequest(req.model_id, req.text, req.images, req.params, req.base_url, req.timeout_s, req.tag, key)
