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

import functools
import math
from dataclasses import dataclass, field, replace
from typing import Literal

import cv2
import numpy as np

from harvestbench.scene import Camera, Fruit, Scene

GENERATOR_VERSION = "synth/1"
Crop = Literal["apple", "citrus"]
Lighting = Literal["sun", "overcast", "dusk", "night-flash"]
# night-flash (opt-in, not in the built-in suites): night, a flash at the camera, pale bi-colour fruit.
FLASH_REF_M = 2.8  # the flash's brightness is 1 at this distance and falls off with 1 / d^2

# Materials in the material buffer (drive texture and depth dropout).
_SKY, _GROUND, _BACKGROUND, _WOOD, _LEAF, _FRUIT = range(6)


@dataclass(frozen=True)
class SynthConfig:
    """Everything the generator varies; defaults follow the paper's prompt priors."""

    crop: Crop = "apple"
    width: int = 640
    height: int = 480
    fruits: tuple[int, int] = (5, 10)
    depth_range_m: tuple[float, float] = (2.5, 3.5)
    diameter_m: tuple[float, float] = (0.06, 0.10)
    leaf_density: float = 1.0
    min_visible_px: int = 12
    min_visibility: float = 0.1
    max_range_m: tuple[float, float] = (5.5, 7.5)
    lighting: tuple[Lighting, ...] = ("sun", "overcast", "dusk")

    @property
    def focal_px(self) -> float:
        return 0.9375 * self.width  # about 56 degrees horizontal field of view


@dataclass
class _Light:
    mode: Lighting
    sun: np.ndarray  # unit vector towards the light, benchmark frame
    ambient: float
    direct: float
    tint: np.ndarray
    sky_top: np.ndarray
    sky_bottom: np.ndarray
    shadow: float
    spec: float


@dataclass
class _Canvas:
    rgb: np.ndarray
    depth: np.ndarray
    ids: np.ndarray
    material: np.ndarray
    fx: float
    cx: float
    cy: float
    disk_area: dict[int, int] = field(default_factory=dict)

    def project(self, x: float, y: float, z: float) -> tuple[float, float]:
        return self.fx * x / y + self.cx, -self.fx * z / y + self.cy


@functools.lru_cache(maxsize=4)
def _gaussian_field(h: int, w: int) -> np.ndarray:
    """A fixed field of standard normals, twice the image size; scenes read shifted windows of it."""
    field_: np.ndarray = np.random.default_rng(0x5EED).standard_normal((2 * h, 2 * w), dtype=np.float32)
    field_.setflags(write=False)
    return field_


def _white_noise(rng: np.random.Generator, h: int, w: int) -> np.ndarray:
    """Per-pixel standard normal noise: a random window of a cached field (fast, deterministic)."""
    big = _gaussian_field(h, w)
    y0, x0 = int(rng.integers(0, h)), int(rng.integers(0, w))
    return big[y0 : y0 + h, x0 : x0 + w]


def _noise(rng: np.random.Generator, h: int, w: int, cell: int) -> np.ndarray:
    """Smooth value noise in [0, 1] with features about `cell` pixels wide."""
    small = rng.random((h // cell + 3, w // cell + 3)).astype(np.float32)
    big = cv2.resize(small, (w + 3 * cell, h + 3 * cell), interpolation=cv2.INTER_CUBIC)
    return np.clip(big[cell : cell + h, cell : cell + w], 0.0, 1.0)


def _lighting(rng: np.random.Generator, mode: Lighting) -> _Light:
    az = rng.uniform(-1.0, 1.0)
    if mode == "sun":
        sun = np.array([az, -rng.uniform(0.3, 0.9), rng.uniform(0.5, 1.2)])
        light = _Light(
            mode,
            sun,
            0.35,
            0.95,
            np.array([1.0, 0.98, 0.92]),
            np.array([0.30, 0.52, 0.88]),
            np.array([0.70, 0.82, 0.95]),
            0.45,
            0.55,
        )
    elif mode == "overcast":
        sun = np.array([az * 0.3, -0.6, 1.0])
        light = _Light(
            mode,
            sun,
            0.62,
            0.35,
            np.array([0.94, 0.97, 1.0]),
            np.array([0.68, 0.70, 0.74]),
            np.array([0.84, 0.85, 0.87]),
            0.08,
            0.12,
        )
    elif mode == "night-flash":  # light from the camera; the sky is black
        sun = np.array([az * 0.08, -1.0, 0.05])
        light = _Light(
            mode,
            sun,
            0.05,
            1.0,
            np.array([1.0, 1.0, 0.97]),
            np.array([0.01, 0.01, 0.02]),
            np.array([0.02, 0.02, 0.03]),
            0.0,
            0.8,
        )
    else:
        sun = np.array([az * 2.0, -0.4, rng.uniform(0.05, 0.3)])
        light = _Light(
            mode,
            sun,
            0.32,
            0.6,
            np.array([1.0, 0.78, 0.55]),
            np.array([0.22, 0.24, 0.42]),
            np.array([0.95, 0.55, 0.30]),
            0.25,
            0.25,
        )
    light.sun = light.sun / np.linalg.norm(light.sun)
    for name in ("tint", "sky_top", "sky_bottom"):
        setattr(light, name, getattr(light, name).astype(np.float32))
    return light


def _background(rng: np.random.Generator, cfg: SynthConfig, cam_h: float, light: _Light) -> _Canvas:
    """Sky, ground plane and a blurred tree row behind; colour composed at half resolution."""
    w, h, f = cfg.width, cfg.height, cfg.focal_px
    cx, cy = w / 2.0, h / 2.0
    q = 2
    hq, wq = (h + q - 1) // q, (w + q - 1) // q
    rows_q = (np.arange(hq, dtype=np.float32) * q + 0.5)[:, None]
    t = np.clip(rows_q / cy, 0.0, 1.0)[..., None]
    rgb = np.broadcast_to(light.sky_top * (1 - t) + light.sky_bottom * t, (hq, wq, 3)).copy()
    if light.mode not in ("overcast", "night-flash"):
        clouds = _noise(rng, hq, wq, 24)[..., None]
        rgb += np.float32(0.25) * np.clip(clouds - 0.55, 0, 1) * (1.0 - t)
    # Ground plane at Z = -cam_h: visible below the horizon row cy.
    below_q = rows_q[:, 0] > cy + 0.5
    if below_q.any():
        yq = cam_h * f / np.maximum(rows_q[below_q, 0] - cy, 0.5)
        grass = np.array([0.25, 0.36, 0.12], np.float32) * np.float32(0.7 + 0.3 * rng.random())
        soil = np.array([0.36, 0.29, 0.20], np.float32)
        nb = int(below_q.sum())
        mix = (_noise(rng, nb, wq, 5) * 0.6 + _noise(rng, nb, wq, 2) * 0.4)[..., None]
        ground = np.where(mix > 0.35, grass * (0.6 + 0.6 * mix), soil * (0.7 + 0.5 * mix))
        fade = np.clip((yq[:, None, None] - 3.0) / 20.0, 0.0, 0.6).astype(np.float32)
        rgb[below_q] = ground * (1 - fade) + light.sky_bottom * np.float32(0.6) * fade

    # A blurred row of trees behind: clumps of foliage at 6-8 m, drawn at quarter resolution.
    y_bg = rng.uniform(6.0, 8.0)
    qb = 4
    hs, ws = h // qb + 1, w // qb + 1
    layer: np.ndarray = np.zeros((hs, ws, 3), np.float32)
    alpha: np.ndarray = np.zeros((hs, ws), np.float32)
    top = rng.uniform(1.4, 2.2)
    fs = f / qb
    n_clumps = 160
    xs = rng.uniform(-1.2, 1.2, n_clumps) * y_bg * cx / f
    zs = rng.uniform(-cam_h + 0.3, top, n_clumps) * rng.uniform(0.7, 1.0, n_clumps)
    us = (fs * xs / y_bg + cx / qb).astype(int)
    vs = (-fs * zs / y_bg + cy / qb).astype(int)
    rs = np.maximum(2, (fs * rng.uniform(0.18, 0.42, n_clumps) / y_bg).astype(int))
    shades = rng.uniform(0.55, 1.25, n_clumps)
    for u, v, r, sh in zip(us.tolist(), vs.tolist(), rs.tolist(), shades.tolist(), strict=True):
        cv2.circle(layer, (u, v), r, (0.16 * sh, 0.30 * sh, 0.10 * sh), -1)
        cv2.circle(alpha, (u, v), r, 1.0, -1)
    for _ in range(rng.integers(2, 5)):
        x = rng.uniform(-1.0, 1.0) * y_bg * cx / f
        u = int(fs * x / y_bg + cx / qb)
        v0, v1 = int((cy + f * cam_h / y_bg) / qb), int((cy - f * 0.5 / y_bg) / qb)
        thick = max(1, int(fs * 0.12 / y_bg))
        cv2.line(layer, (u, v0), (u, v1), (0.20, 0.15, 0.10), thick)
        cv2.line(alpha, (u, v0), (u, v1), 1.0, thick)
    sigma = 1.5 * cfg.width / 640
    layer = cv2.GaussianBlur(layer, (0, 0), sigma)
    alpha = cv2.GaussianBlur(alpha, (0, 0), sigma)
    a_q: np.ndarray = cv2.resize(alpha, (wq, hq), interpolation=cv2.INTER_LINEAR)[..., None]
    l_q: np.ndarray = cv2.resize(layer, (wq, hq), interpolation=cv2.INTER_LINEAR)
    rgb = rgb * (1 - a_q) + l_q * np.float32(light.ambient + 0.4 * light.direct)
    full: np.ndarray = cv2.resize(rgb, (wq * q, hq * q), interpolation=cv2.INTER_LINEAR)[:h, :w]
    full = np.ascontiguousarray(full)

    # Exact depth and materials at full resolution.
    depth = np.full((h, w), np.inf, np.float32)
    material = np.full((h, w), _SKY, np.uint8)
    first = math.floor(cy + 0.5) + 1
    if first < h:
        depth[first:] = (cam_h * f / np.maximum(np.arange(first, h, dtype=np.float32) - cy, 0.5))[:, None]
        material[first:] = _GROUND
    alpha_full: np.ndarray = cv2.resize(alpha, (ws * qb, hs * qb), interpolation=cv2.INTER_LINEAR)[:h, :w]
    bg = (alpha_full > 0.5) & (depth > y_bg)
    depth[bg] = y_bg
    material[bg] = _BACKGROUND
    ids = np.zeros((h, w), np.uint16)
    return _Canvas(full, depth, ids, material, f, cx, cy)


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
    if pale:  # pale, unsaturated bi-colour fruit: cream ground colour, a faint pink (apple) or lemon (citrus) side
        base = np.array([0.86, 0.84, 0.66]) * rng.uniform(0.9, 1.05)
        blush = np.array([0.88, 0.66, 0.62]) if crop == "apple" else np.array([0.92, 0.86, 0.52])
        return base, blush * rng.uniform(0.9, 1.05), float(rng.uniform(0.2, 0.7)), float(rng.uniform(0.0, 0.4)), 0.9
    if crop == "apple":
        base = np.array([0.72, 0.74, 0.28]) * rng.uniform(0.85, 1.05)  # yellow-green ground colour
        blush = np.array([0.62, 0.07, 0.07]) * rng.uniform(0.75, 1.1)
        return base, blush, float(rng.uniform(0.05, 1.0)), float(rng.uniform(0.0, 0.6)), 0.9
    ripeness = rng.uniform(0.0, 1.0)  # 0 green-orange, 1 orange
    base = np.array([0.55, 0.55, 0.10]) * (1 - ripeness) + np.array([0.95, 0.52, 0.06]) * ripeness
    blush = np.array([0.98, 0.45, 0.04])
    return base * rng.uniform(0.9, 1.05), blush, float(ripeness * 0.3), 0.0, 0.45


def _place_fruit(
    rng: np.random.Generator, cfg: SynthConfig, n: int, cam_h: float, pale: bool = False
) -> list[_FruitSpec]:
    f, w, h = cfg.focal_px, cfg.width, cfg.height
    y0, y1 = cfg.depth_range_m
    spread_x = rng.uniform(0.5, 1.0)
    spread_z = rng.uniform(0.45, 0.85)
    x_c = rng.uniform(-0.25, 0.25)
    z_c = rng.uniform(-0.15, 0.2)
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
    canvas: _Canvas,
    k: int,
    fr: _FruitSpec,
    light: _Light,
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
    grain = rng.normal(0.0, 0.035 if crop == "citrus" else 0.02, size=inside.shape)[..., None]
    color = color * (1.0 + grain)
    if crop == "apple":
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
    canvas.material[v_lo:v_hi, u_lo:u_hi][draw] = _FRUIT


_LEAF_SHAPE = np.array(
    [
        (math.cos(t), 0.5 * math.sin(t) * (1.0 - 0.55 * math.cos(t)) * 1.6)
        for t in np.linspace(0.0, 2.0 * math.pi, 11)[:-1]
    ]
)


def _render(
    rng: np.random.Generator, cfg: SynthConfig, n_fruit: int
) -> tuple[_Canvas, list[_FruitSpec], _Light, float]:
    cam_h = rng.uniform(1.2, 1.6)
    light = _lighting(rng, cfg.lighting[int(rng.integers(len(cfg.lighting)))])
    canvas = _background(rng, cfg, cam_h, light)
    fruits = _place_fruit(rng, cfg, n_fruit, cam_h, pale=light.mode == "night-flash")
    y0, y1 = cfg.depth_range_m
    centers = np.array([fr.center for fr in fruits]) if fruits else np.array([[0.0, 3.0, 0.0]])
    x_lo, x_hi = centers[:, 0].min() - 0.45, centers[:, 0].max() + 0.45
    z_lo, z_hi = centers[:, 2].min() - 0.4, centers[:, 2].max() + 0.45
    y_front, y_back = y0 - 0.25, y1 + 0.35
    y_trunk = min(y1 + 0.2, centers[:, 1].max() + 0.15)
    x_trunk = float(np.clip(rng.normal((x_lo + x_hi) / 2, 0.2), x_lo + 0.2, x_hi - 0.2))

    items: list[tuple[float, int, object]] = []  # (depth, kind, payload); drawn far to near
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
    leaves = _leaf_polygons(rng, canvas, light, lx, ly, lz, y_front, y_back, len(greens))
    dapple = _noise(rng, cfg.height, cfg.width, 24)
    n_bins = 20
    edges = np.linspace(y_front, max(y_back, y_trunk) + 0.01, n_bins + 1)
    leaf_bin = np.clip(np.searchsorted(edges, ly) - 1, 0, n_bins - 1)
    item_bin = [int(np.clip(np.searchsorted(edges, it[0]) - 1, 0, n_bins - 1)) for it in items]
    bark = np.array([0.30, 0.22, 0.15]) * rng.uniform(0.7, 1.1)
    order = sorted(range(len(items)), key=lambda i: -items[i][0])
    for b in range(n_bins - 1, -1, -1):
        sel = np.nonzero(leaf_bin == b)[0]
        if sel.size:
            _fill_leaves(canvas, leaves, sel, greens, light, float(ly[sel].mean()))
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
                _draw_wood(canvas, payload, bark * (light.ambient + 0.5 * light.direct) * light.tint)
    return canvas, fruits, light, cam_h


@dataclass
class _Leaves:
    polys: np.ndarray  # (n, k, 2) int32 pixel outlines
    key: np.ndarray  # colour group: hue * 16 + brightness level


def _leaf_polygons(
    rng: np.random.Generator,
    canvas: _Canvas,
    light: _Light,
    lx: np.ndarray,
    ly: np.ndarray,
    lz: np.ndarray,
    y_front: float,
    y_back: float,
    n_hues: int,
) -> _Leaves:
    n = lx.size
    u = canvas.fx * lx / ly + canvas.cx
    v = -canvas.fx * lz / ly + canvas.cy
    normal = rng.normal(size=(n, 3))
    normal[:, 1] = -np.abs(normal[:, 1]) - 0.3
    normal /= np.linalg.norm(normal, axis=1, keepdims=True)
    shade = light.ambient + light.direct * np.clip(normal @ light.sun, 0.0, None)
    shade *= 1.0 - 0.55 * (ly - y_front) / (y_back - y_front)  # inner canopy gets less light
    level = np.clip(shade * 5.0, 0, 6).astype(np.int64)
    hue = rng.integers(n_hues, size=n)
    length = canvas.fx * rng.uniform(0.05, 0.08) * rng.uniform(0.7, 1.3, n) / ly
    ang = rng.uniform(0.0, math.pi, n)
    squash = 0.45 + 0.55 * np.abs(normal[:, 1])
    sx = _LEAF_SHAPE[None, :, 0] * (length / 2)[:, None]
    sy = _LEAF_SHAPE[None, :, 1] * (length / 2 * squash)[:, None]
    c, s = np.cos(ang)[:, None], np.sin(ang)[:, None]
    px = sx * c - sy * s + u[:, None]
    py = sx * s + sy * c + v[:, None]
    polys = np.stack([px, py], axis=2).astype(np.int32)
    return _Leaves(polys, hue * 16 + level)


def _fill_leaves(
    canvas: _Canvas,
    leaves: _Leaves,
    sel: np.ndarray,
    greens: np.ndarray,
    light: _Light,
    depth: float,
) -> None:
    keys = leaves.key[sel]
    for key in np.unique(keys):
        polys = list(leaves.polys[sel[keys == key]])
        col = greens[int(key) // 16] * ((int(key) % 16 + 0.5) / 5.0 + 0.1) * light.tint
        cv2.fillPoly(canvas.rgb, polys, col.tolist(), cv2.LINE_8)
        cv2.polylines(canvas.rgb, polys, True, (col * 0.7).tolist(), 1, cv2.LINE_8)
        cv2.fillPoly(canvas.depth, polys, depth)
        cv2.fillPoly(canvas.ids, polys, 0)
        cv2.fillPoly(canvas.material, polys, _LEAF)


def _draw_wood(canvas: _Canvas, payload: object, color: np.ndarray) -> None:
    assert isinstance(payload, tuple)
    kind = payload[0]
    h, w = canvas.depth.shape
    if kind == "trunk":
        _, x, y, tw, z0, z1 = payload
        u0, v0 = canvas.project(x - tw / 2, y, z0)
        u1, v1 = canvas.project(x - tw * 0.35, y, z1)
        u2, _ = canvas.project(x + tw * 0.35, y, z1)
        u3, _ = canvas.project(x + tw / 2, y, z0)
        quad = np.array([[u0, v0], [u1, v1], [u2, v1], [u3, v0]])
        lo = np.clip(np.floor(quad.min(axis=0)).astype(int), 0, [w, h])
        hi = np.clip(np.ceil(quad.max(axis=0)).astype(int) + 1, 0, [w, h])
        if (hi <= lo).any():
            return
        patch = np.zeros((hi[1] - lo[1], hi[0] - lo[0]), np.uint8)
        cv2.fillPoly(patch, [(quad - lo).astype(np.int32)], 1)
        m = patch.astype(bool)
        rows, cols = np.mgrid[lo[1] : hi[1], lo[0] : hi[0]].astype(np.float32)
        stripe = 0.8 + 0.2 * np.sin(cols * 0.9 + np.cos(rows * 0.05) * 3)
        sl = (slice(lo[1], hi[1]), slice(lo[0], hi[0]))
        canvas.rgb[sl][m] = color[None, :] * stripe[m][:, None]
        canvas.depth[sl][m] = y
        canvas.ids[sl][m] = 0
        canvas.material[sl][m] = _WOOD
        return
    if kind == "branch":
        _, xa, za, xb, zb, y, th = payload
        pa = tuple(int(c) for c in canvas.project(xa, y, za))
        pb = tuple(int(c) for c in canvas.project(xb, y, zb))
        t = max(1, int(canvas.fx * th / y))
        cv2.line(canvas.rgb, pa, pb, (color * 0.9).tolist(), t, cv2.LINE_AA)
        cv2.line(canvas.depth, pa, pb, float(y), t)
        cv2.line(canvas.ids, pa, pb, 0, t)
        cv2.line(canvas.material, pa, pb, _WOOD, t)
        return
    _, zw, y = payload
    v = int(-canvas.fx * zw / y + canvas.cy)
    cv2.line(canvas.rgb, (0, v), (w - 1, v + 2), (0.55, 0.55, 0.55), 1, cv2.LINE_AA)


_GAMMA_LUT = np.clip((np.arange(256) / 255.0) ** (1 / 1.25) * 255.0 + 0.5, 0, 255).astype(np.uint8)


@functools.lru_cache(maxsize=8)
def _vignette(h: int, w: int) -> np.ndarray:
    yy, xx = np.mgrid[0:h, 0:w].astype(np.float32)
    out: np.ndarray = (1.0 - 0.5 * (((xx - w / 2) / w) ** 2 + ((yy - h / 2) / h) ** 2)).astype(np.float32)
    return out


def _finish_rgb(rng: np.random.Generator, canvas: _Canvas, light: _Light, cfg: SynthConfig) -> np.ndarray:
    rgb = canvas.rgb
    h, w = canvas.depth.shape
    leaf = canvas.material == _LEAF
    gain = np.where(leaf, np.float32(0.88) + np.float32(0.24) * _noise(rng, h, w, 2), np.float32(1.0))
    if light.shadow > 0.1:
        dapple = _noise(rng, h, w, 18)
        shadowed = (canvas.material >= _WOOD) & (dapple < 0.45)
        gain = np.where(shadowed, gain * np.float32(1.0 - light.shadow * 0.6), gain)
    if light.mode == "night-flash":  # the flash falls off with distance; nothing lights the sky
        gain = gain * np.clip((np.float32(FLASH_REF_M) / canvas.depth) ** 2, 0.0, 1.6)
    rgb = rgb * (gain * _vignette(h, w))[..., None]
    rgb = cv2.GaussianBlur(rgb, (0, 0), 0.6)
    rgb += (_white_noise(rng, h, w) * np.float32(0.012))[..., None]
    np.clip(rgb, 0.0, 1.0, out=rgb)
    return cv2.LUT((rgb * 255.0 + 0.5).astype(np.uint8), _GAMMA_LUT)


def _tof_depth(rng: np.random.Generator, canvas: _Canvas, rgb: np.ndarray, cfg: SynthConfig) -> np.ndarray:
    """True depth plus ToF-like noise and holes; NaN = no reading."""
    d = canvas.depth.copy()
    valid = np.isfinite(d)
    max_range = rng.uniform(*cfg.max_range_m)
    valid &= d < max_range
    dz = np.where(np.isfinite(d), d, 50.0)
    edge = np.zeros_like(valid)
    jump = 0.12
    edge[:, 1:] |= np.abs(np.diff(dz, axis=1)) > jump
    edge[1:, :] |= np.abs(np.diff(dz, axis=0)) > jump
    edge = cv2.dilate(edge.astype(np.uint8), np.ones((2, 2), np.uint8)).astype(bool)
    lum = cv2.cvtColor(rgb, cv2.COLOR_RGB2GRAY).astype(np.float32) / np.float32(255.0)
    p_drop = 0.01 + 0.75 * edge + np.clip((0.13 - lum) / 0.13, 0.0, 1.0) * 0.9
    valid &= rng.random(d.shape, dtype=np.float32) >= p_drop
    sigma = 0.0015 + 0.0012 * dz * dz
    h, w = d.shape
    noisy = d + _white_noise(rng, h, w) * sigma
    return np.where(valid, noisy, np.nan).astype(np.float32)


def render_scene(
    seed: int | np.random.SeedSequence, cfg: SynthConfig, scene_id: str, n_fruit: int | None = None
) -> tuple[Scene, np.ndarray, np.ndarray, np.ndarray]:
    """Render one scene: (scene metadata, RGB uint8, depth metres with NaN holes, uint16 masks)."""
    rng = np.random.default_rng(seed)
    lo, hi = cfg.fruits
    n = int(rng.integers(lo, hi + 1)) if n_fruit is None else n_fruit
    canvas, fruits, light, _ = _render(rng, cfg, n)
    rgb = _finish_rgb(rng, canvas, light, cfg)
    depth = _tof_depth(rng, canvas, rgb, cfg)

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


def with_size(cfg: SynthConfig, width: int, height: int) -> SynthConfig:
    return replace(cfg, width=width, height=height)
