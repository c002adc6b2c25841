"""Synthetic RGB-D orchard scenes with exact ground truth.

A scene is rendered from one 3D layout: sky and ground, a blurred background tree row, a
trunk with branches and trellis wires, a canopy of leaves at many depths, and fruit as
shaded spheres among the leaves. Colour, depth and instance masks come from the same
painter's-order rendering, so the ground truth (centres, visible boxes, visibility) is
consistent with the pixels by construction. The depth image gets a time-of-flight-like
noise model: noise growing with distance, holes at depth edges, on dark surfaces and out
of range.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from harvestbench.crops import crop_profile
from harvestbench.data import synth_paint as paint
from harvestbench.data.synth_paint import Lighting
from harvestbench.scene import DEPTH_PRIOR_M, Camera, Fruit, Scene

GENERATOR_VERSION = "synth/1"
Crop = str  # a name of the crop table (crops.py)


@dataclass(frozen=True)
class SynthConfig:
    """Everything the generator varies; defaults follow the paper's prompt priors."""

    crop: Crop = "apple"
    width: int = 640
    height: int = 480
    fruits: tuple[int, int] = (5, 10)
    depth_range_m: tuple[float, float] = DEPTH_PRIOR_M  # the depths fruit are drawn in
    diameter_m: tuple[float, float] = (0.06, 0.10)
    leaf_density: float = 1.0
    min_visible_px: int = 12
    min_visibility: float = 0.1
    max_range_m: tuple[float, float] = (5.5, 7.5)
    lighting: tuple[Lighting, ...] = ("sun", "overcast", "dusk")
    # A taller canopy (ext, for arm arrays of 2-3 rows): the fruit spread over this height in
    # metres (None: 0.9-1.7 m drawn per scene, as before), its bottom at least 0.4 m above the ground;
    # the image's height limits it (a taller image shows a taller canopy)
    canopy_m: float | None = None

    @property
    def focal_px(self) -> float:
        return 0.9375 * self.width  # about 56 degrees horizontal field of view


@dataclass
class _FruitSpec:
    center: np.ndarray
    radius: float
    color_base: np.ndarray
    color_blush: np.ndarray
    blush: float
    blush_dir: np.ndarray
    stripes: float
    gloss: float


def _fruit_colors(
    rng: np.random.Generator, crop: Crop, pale: bool = False
) -> tuple[np.ndarray, np.ndarray, float, float, float]:
    """A fruit's colours from the crop table (`crops.py`)."""
    profile = crop_profile(crop)
    if pale:  # pale, unsaturated bi-colour fruit: cream ground colour, a faint side colour
        base = np.array([0.86, 0.84, 0.66]) * rng.uniform(0.9, 1.05)
        blush = np.array(profile.pale_blush)
        return base, blush * rng.uniform(0.9, 1.05), float(rng.uniform(0.2, 0.7)), float(rng.uniform(0.0, 0.4)), 0.9
    return profile.colors(rng)


def _place_fruit(
    rng: np.random.Generator, cfg: SynthConfig, n: int, cam_h: float, pale: bool = False
) -> list[_FruitSpec]:
    f, w, h = cfg.focal_px, cfg.width, cfg.height
    y0, y1 = cfg.depth_range_m
    spread_x = rng.uniform(0.5, 1.0)
    spread_z = rng.uniform(0.45, 0.85)
    x_c = rng.uniform(-0.25, 0.25)
    z_c = rng.uniform(-0.15, 0.2)
    if cfg.canopy_m is not None:  # the same draws, so a scene without the option is as before
        spread_z = cfg.canopy_m / 2.0
        z_c = max(z_c, -cam_h + 0.4 + spread_z)  # its bottom clear of the ground
    out: list[_FruitSpec] = []
    tries = 0
    while len(out) < n and tries < 4000:
        tries += 1
        y = rng.uniform(y0, y1)
        r = rng.uniform(*cfg.diameter_m) / 2.0
        hx = min(spread_x, (w / 2 - 30) * y / f - r)
        hz = min(spread_z, (h / 2 - 30) * y / f - r)
        x = x_c + rng.uniform(-hx, hx)
        z = max(z_c + rng.uniform(-hz, hz), -cam_h + 0.35)
        c = np.array([x, y, z])
        ok = True
        for o in out:
            if np.linalg.norm(o.center - c) < o.radius + r + 0.01:
                ok = False
                break
            # keep at least part of every fruit clear of the other fruit in the image
            du = f * (x / y - o.center[0] / o.center[1])
            dv = f * (z / y - o.center[2] / o.center[1])
            if math.hypot(du, dv) < 0.7 * f * max(r / y, o.radius / o.center[1]):
                ok = False
                break
        if not ok:
            continue
        base, blush, amount, stripes, gloss = _fruit_colors(rng, cfg.crop, pale)
        bdir = rng.normal(size=3)
        bdir[1] = -abs(bdir[1])
        out.append(_FruitSpec(c, r, base, blush, amount, bdir / np.linalg.norm(bdir), stripes, gloss))
    return out


def _draw_fruit(
    canvas: paint.Canvas,
    k: int,
    fr: _FruitSpec,
    light: paint.Light,
    crop: Crop,
    rng: np.random.Generator,
    shade: float,
) -> None:
    x, y, z = fr.center
    u0, v0 = canvas.project(x, y, z)
    rp = canvas.fx * fr.radius / y
    hgt, wid = canvas.depth.shape
    u_lo, u_hi = max(int(u0 - rp) - 1, 0), min(int(u0 + rp) + 2, wid)
    v_lo, v_hi = max(int(v0 - rp) - 1, 0), min(int(v0 + rp) + 2, hgt)
    full = np.mgrid[int(v0 - rp) - 1 : int(v0 + rp) + 2, int(u0 - rp) - 1 : int(u0 + rp) + 2]
    full_in = ((full[1] + 0.5 - u0) ** 2 + (full[0] + 0.5 - v0) ** 2) <= rp * rp
    canvas.disk_area[k] = int(full_in.sum())
    if u_lo >= u_hi or v_lo >= v_hi:
        return
    vv, uu = np.mgrid[v_lo:v_hi, u_lo:u_hi].astype(np.float32)
    du = (uu + 0.5 - u0) / rp
    dv = (vv + 0.5 - v0) / rp
    rho2 = du * du + dv * dv
    inside = rho2 <= 1.0
    nz = np.sqrt(np.clip(1.0 - rho2, 0.0, 1.0))
    normal = np.stack([du, -nz, -dv], axis=-1)  # X right, Y towards the camera is -Y, Z up
    zpix = (y - fr.radius * nz).astype(np.float32)
    region = canvas.depth[v_lo:v_hi, u_lo:u_hi]
    draw = inside & (zpix < region)
    if not draw.any():
        return
    lam = np.clip(normal @ light.sun, 0.0, 1.0)
    half = light.sun + np.array([0.0, -1.0, 0.0])
    half = half / np.linalg.norm(half)
    spec = np.clip(normal @ half, 0.0, 1.0) ** 28 * light.spec * fr.gloss
    # Colour: ground colour with blush (striped for apples), texture, lenticels or dimples.
    side = np.clip(normal @ fr.blush_dir, -1.0, 1.0)
    ang = np.arctan2(dv, du)
    stripes = 1.0 + fr.stripes * (np.sin(ang * 23.0 + 3.0 * rho2) * 0.5 - 0.25)
    bw = np.clip(fr.blush * 1.4 + 0.45 * side - 0.2, 0.0, 1.0) * np.clip(stripes, 0, 1.3)
    bw = np.clip(bw, 0.0, 1.0)[..., None]
    color = fr.color_base * (1 - bw) + fr.color_blush * bw
    profile = crop_profile(crop)
    grain = rng.normal(0.0, profile.grain, size=inside.shape)[..., None]
    color = color * (1.0 + grain)
    if profile.texture == "lenticels":
        dots = rng.random(inside.shape) < 0.02
        color[dots] = color[dots] * 0.7 + 0.3 * np.array([0.9, 0.85, 0.6])
        stem = ((du - 0.0) ** 2 + (dv + 0.55) ** 2) < 0.012
        color[stem] *= 0.45
    lit = (light.ambient + light.direct * lam * shade)[..., None]
    rim = (0.75 + 0.25 * nz)[..., None]
    out = (color * lit * rim + spec[..., None]) * light.tint
    rgbp = canvas.rgb[v_lo:v_hi, u_lo:u_hi]
    rgbp[draw] = out[draw]
    region[draw] = zpix[draw]
    canvas.ids[v_lo:v_hi, u_lo:u_hi][draw] = k
    canvas.material[v_lo:v_hi, u_lo:u_hi][draw] = paint.FRUIT


def _wood_items(
    rng: np.random.Generator, cam_h: float, x_trunk: float, y_trunk: float, z_lo: float, z_hi: float
) -> list[tuple[float, int, object]]:
    """The trunk, its branches and the trellis wires, as (depth, kind, payload) items."""
    items: list[tuple[float, int, object]] = []
    # Trunk and branches.
    trunk_w = rng.uniform(0.10, 0.18)
    trunk_top = z_hi + 0.2
    items.append((y_trunk, 0, ("trunk", x_trunk, y_trunk, trunk_w, -cam_h, trunk_top)))
    n_branch = int(rng.integers(5, 10))
    for _ in range(n_branch):
        zb = rng.uniform(max(z_lo, -cam_h + 0.4), z_hi)
        side = rng.choice([-1.0, 1.0])
        length = rng.uniform(0.4, 1.0)
        yb = y_trunk - rng.uniform(0.05, 0.5)
        x1 = x_trunk + side * length
        z1 = zb + rng.uniform(0.0, 0.45)
        th = rng.uniform(0.015, 0.04)
        items.append((yb, 0, ("branch", x_trunk, zb, x1, z1, yb, th)))
        for _ in range(int(rng.integers(1, 4))):
            s = rng.uniform(0.3, 0.9)
            xs, zs = x_trunk + (x1 - x_trunk) * s, zb + (z1 - zb) * s
            items.append(
                (
                    yb - 0.02,
                    0,
                    (
                        "branch",
                        xs,
                        zs,
                        xs + side * rng.uniform(0.1, 0.35),
                        zs + rng.uniform(-0.25, 0.3),
                        yb - 0.02,
                        th * 0.5,
                    ),
                )
            )
    # Trellis wires.
    for zw in rng.uniform(-cam_h + 0.5, z_hi, size=int(rng.integers(1, 3))):
        items.append((y_trunk + 0.05, 0, ("wire", float(zw), y_trunk + 0.05)))
    return items


def _render(
    rng: np.random.Generator, cfg: SynthConfig, n_fruit: int
) -> tuple[paint.Canvas, list[_FruitSpec], paint.Light, float]:
    cam_h = rng.uniform(1.2, 1.6)
    light = paint.lighting(rng, cfg.lighting[int(rng.integers(len(cfg.lighting)))])
    canvas = paint.background(rng, cfg.width, cfg.height, cfg.focal_px, cam_h, light)
    fruits = _place_fruit(rng, cfg, n_fruit, cam_h, pale=light.mode == "night-flash")
    y0, y1 = cfg.depth_range_m
    centers = np.array([fr.center for fr in fruits]) if fruits else np.array([[0.0, 3.0, 0.0]])
    x_lo, x_hi = centers[:, 0].min() - 0.45, centers[:, 0].max() + 0.45
    z_lo, z_hi = centers[:, 2].min() - 0.4, centers[:, 2].max() + 0.45
    y_front, y_back = y0 - 0.25, y1 + 0.35
    y_trunk = min(y1 + 0.2, centers[:, 1].max() + 0.15)
    x_trunk = float(np.clip(rng.normal((x_lo + x_hi) / 2, 0.2), x_lo + 0.2, x_hi - 0.2))

    items = _wood_items(rng, cam_h, x_trunk, y_trunk, z_lo, z_hi)  # (depth, kind, payload); far to near
    # Leaves in the canopy volume.
    area = (x_hi - x_lo) * (z_hi - z_lo)
    n_leaf = int(cfg.leaf_density * area * rng.uniform(550, 850))
    lx = rng.uniform(x_lo, x_hi, n_leaf)
    lz = rng.uniform(z_lo, z_hi, n_leaf)
    # Denser towards the canopy centre, sparser at its edges.
    ex = ((lx - (x_lo + x_hi) / 2) / ((x_hi - x_lo) / 2)) ** 2
    ez = ((lz - (z_lo + z_hi) / 2) / ((z_hi - z_lo) / 2)) ** 2
    keep = rng.random(n_leaf) > np.clip(ex + ez - 0.35, 0.0, 1.0)
    lx, lz = lx[keep], lz[keep]
    ly = y_front + (y_back - y_front) * rng.random(lx.size) ** 0.6  # denser at the back
    for k, fr in enumerate(fruits, start=1):
        items.append((float(fr.center[1]), 2, (k, fr)))

    greens = np.array([[0.10, 0.24, 0.06], [0.17, 0.36, 0.09], [0.30, 0.47, 0.12], [0.22, 0.30, 0.08]])
    greens = greens * rng.uniform(0.85, 1.15)
    leaves = paint.leaf_polygons(rng, canvas, light, lx, ly, lz, y_front, y_back, len(greens))
    dapple = paint.noise(rng, cfg.height, cfg.width, 24)
    n_bins = 20
    edges = np.linspace(y_front, max(y_back, y_trunk) + 0.01, n_bins + 1)
    leaf_bin = np.clip(np.searchsorted(edges, ly) - 1, 0, n_bins - 1)
    item_bin = [int(np.clip(np.searchsorted(edges, it[0]) - 1, 0, n_bins - 1)) for it in items]
    bark = np.array([0.30, 0.22, 0.15]) * rng.uniform(0.7, 1.1)
    order = sorted(range(len(items)), key=lambda i: -items[i][0])
    for b in range(n_bins - 1, -1, -1):
        sel = np.nonzero(leaf_bin == b)[0]
        if sel.size:
            paint.fill_leaves(canvas, leaves, sel, greens, light, float(ly[sel].mean()))
        for i in order:
            if item_bin[i] != b:
                continue
            _, kind, payload = items[i]
            if kind == 2:
                k, fr = payload  # type: ignore[misc]
                u0, v0 = canvas.project(*fr.center)
                lit = dapple[int(np.clip(v0, 0, cfg.height - 1)), int(np.clip(u0, 0, cfg.width - 1))]
                shade = 1.0 - light.shadow * float(lit > 0.5)
                _draw_fruit(canvas, k, fr, light, cfg.crop, rng, shade)
            else:
                paint.draw_wood(canvas, payload, bark * (light.ambient + 0.5 * light.direct) * light.tint)
    return canvas, fruits, light, cam_h


def render_scene(
    seed: int | np.random.SeedSequence, cfg: SynthConfig, scene_id: str, n_fruit: int | None = None
) -> tuple[Scene, np.ndarray, np.ndarray, np.ndarray]:
    """Render one scene: (scene metadata, RGB uint8, depth metres with NaN holes, uint16 masks)."""
    rng = np.random.default_rng(seed)
    lo, hi = cfg.fruits
    n = int(rng.integers(lo, hi + 1)) if n_fruit is None else n_fruit
    canvas, fruits, light, _ = _render(rng, cfg, n)
    rgb = paint.finish_rgb(rng, canvas, light)
    depth = paint.tof_depth(rng, canvas, rgb, cfg.max_range_m)

    # Ground truth = the fruit a camera can see: at least min_visibility of the disk and
    # min_visible_px pixels. The slivers of nearly hidden fruit stay in the image, unlabelled.
    from scipy import ndimage

    counts = np.bincount(canvas.ids.ravel(), minlength=len(fruits) + 1)
    slices = ndimage.find_objects(canvas.ids.astype(np.int32), max_label=len(fruits))
    kept: list[tuple[int, _FruitSpec, tuple[int, int, int, int], float]] = []
    for k, fr in enumerate(fruits, start=1):
        count = int(counts[k])
        area = canvas.disk_area.get(k, 0)
        vis = count / area if area else 0.0
        sl = slices[k - 1]
        if count < cfg.min_visible_px or vis < cfg.min_visibility or sl is None:
            continue
        box = (sl[1].start, sl[0].start, sl[1].stop - 1, sl[0].stop - 1)
        kept.append((k, fr, box, min(vis, 1.0)))
    remap = np.zeros(len(fruits) + 1, np.uint16)
    for new_id, (k, *_rest) in enumerate(kept, start=1):
        remap[k] = new_id
    masks = remap[canvas.ids]
    fruit_meta = []
    for new_id, (_k, fr, box, vis) in enumerate(kept, start=1):
        fruit_meta.append(
            Fruit(
                id=f"f{new_id - 1}",
                center=(float(fr.center[0]), float(fr.center[1]), float(fr.center[2])),
                diameter_m=round(2.0 * fr.radius, 5),
                bbox=(float(box[0]), float(box[1]), float(box[2]), float(box[3])),
                visibility=round(vis, 4),
            )
        )
    if not fruit_meta:
        raise _NoVisibleFruit()
    f = cfg.focal_px
    scene = Scene.model_validate(
        {
            "schema": "harvestbench.scene/1",
            "id": scene_id,
            "crop": cfg.crop,
            "camera": Camera(fx=f, fy=f, cx=cfg.width / 2, cy=cfg.height / 2, width=cfg.width, height=cfg.height),
            "fruits": fruit_meta,
            "source": {
                "dataset": "synthetic",
                "generator": GENERATOR_VERSION,
                "lighting": light.mode,
                "license": "CC0-1.0",
                "original": "generated by harvestbench",
            },
        }
    )
    return scene, rgb, depth, masks


class _NoVisibleFruit(Exception):
    pass


def generate_scene(
    cfg: SynthConfig, seed: int, index: int, scene_id: str
) -> tuple[Scene, np.ndarray, np.ndarray, np.ndarray]:
    """A deterministic scene for (seed, index) whose visible fruit count lies in `cfg.fruits`."""
    lo, hi = cfg.fruits
    last: tuple[Scene, np.ndarray, np.ndarray, np.ndarray] | None = None
    for attempt in range(12):
        ss = np.random.SeedSequence([seed, index, attempt])
        try:
            out = render_scene(ss, cfg, scene_id)
        except _NoVisibleFruit:
            continue
        if lo <= len(out[0].fruits) <= hi:
            return out
        last = out
    if last is None:
        raise RuntimeError(f"could not place any visible fruit for scene {scene_id}")
    return last
