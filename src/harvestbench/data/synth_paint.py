"""The synthetic renderer's painting: lighting, sky, ground and background, leaves and wood, and
the camera's finish (vignette, gamma, sensor noise) and time-of-flight depth. `synth.py` lays out
a scene and calls these; they know nothing of its layout or config."""

from __future__ import annotations

import functools
import math
from dataclasses import dataclass, field
from typing import Literal

import cv2
import numpy as np

Lighting = Literal["sun", "overcast", "dusk", "night-flash"]
# night-flash (opt-in, not in the built-in suites): night, a flash at the camera, pale bi-colour fruit.
FLASH_REF_M = 2.8  # the flash's brightness is 1 at this distance and falls off with 1 / d^2

# Materials in the material buffer (drive texture and depth dropout).
SKY, GROUND, BACKGROUND, WOOD, LEAF, FRUIT = range(6)


@dataclass
class Light:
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
class Canvas:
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


def noise(rng: np.random.Generator, h: int, w: int, cell: int) -> np.ndarray:
    """Smooth value noise in [0, 1] with features about `cell` pixels wide."""
    small = rng.random((h // cell + 3, w // cell + 3)).astype(np.float32)
    big = cv2.resize(small, (w + 3 * cell, h + 3 * cell), interpolation=cv2.INTER_CUBIC)
    return np.clip(big[cell : cell + h, cell : cell + w], 0.0, 1.0)


def lighting(rng: np.random.Generator, mode: Lighting) -> Light:
    az = rng.uniform(-1.0, 1.0)
    if mode == "sun":
        sun = np.array([az, -rng.uniform(0.3, 0.9), rng.uniform(0.5, 1.2)])
        light = Light(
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
        light = Light(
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
        light = Light(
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
        light = Light(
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


def background(
    rng: np.random.Generator, width: int, height: int, focal_px: float, cam_h: float, light: Light
) -> Canvas:
    """Sky, ground plane and a blurred tree row behind; colour composed at half resolution."""
    w, h, f = width, height, focal_px
    cx, cy = w / 2.0, h / 2.0
    q = 2
    hq, wq = (h + q - 1) // q, (w + q - 1) // q
    rows_q = (np.arange(hq, dtype=np.float32) * q + 0.5)[:, None]
    t = np.clip(rows_q / cy, 0.0, 1.0)[..., None]
    rgb = np.broadcast_to(light.sky_top * (1 - t) + light.sky_bottom * t, (hq, wq, 3)).copy()
    if light.mode not in ("overcast", "night-flash"):
        clouds = noise(rng, hq, wq, 24)[..., None]
        rgb += np.float32(0.25) * np.clip(clouds - 0.55, 0, 1) * (1.0 - t)
    # Ground plane at Z = -cam_h: visible below the horizon row cy.
    below_q = rows_q[:, 0] > cy + 0.5
    if below_q.any():
        yq = cam_h * f / np.maximum(rows_q[below_q, 0] - cy, 0.5)
        grass = np.array([0.25, 0.36, 0.12], np.float32) * np.float32(0.7 + 0.3 * rng.random())
        soil = np.array([0.36, 0.29, 0.20], np.float32)
        nb = int(below_q.sum())
        mix = (noise(rng, nb, wq, 5) * 0.6 + noise(rng, nb, wq, 2) * 0.4)[..., None]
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
    sigma = 1.5 * w / 640
    layer = cv2.GaussianBlur(layer, (0, 0), sigma)
    alpha = cv2.GaussianBlur(alpha, (0, 0), sigma)
    a_q: np.ndarray = cv2.resize(alpha, (wq, hq), interpolation=cv2.INTER_LINEAR)[..., None]
    l_q: np.ndarray = cv2.resize(layer, (wq, hq), interpolation=cv2.INTER_LINEAR)
    rgb = rgb * (1 - a_q) + l_q * np.float32(light.ambient + 0.4 * light.direct)
    full: np.ndarray = cv2.resize(rgb, (wq * q, hq * q), interpolation=cv2.INTER_LINEAR)[:h, :w]
    full = np.ascontiguousarray(full)

    # Exact depth and materials at full resolution.
    depth = np.full((h, w), np.inf, np.float32)
    material = np.full((h, w), SKY, np.uint8)
    first = math.floor(cy + 0.5) + 1
    if first < h:
        depth[first:] = (cam_h * f / np.maximum(np.arange(first, h, dtype=np.float32) - cy, 0.5))[:, None]
        material[first:] = GROUND
    alpha_full: np.ndarray = cv2.resize(alpha, (ws * qb, hs * qb), interpolation=cv2.INTER_LINEAR)[:h, :w]
    bg = (alpha_full > 0.5) & (depth > y_bg)
    depth[bg] = y_bg
    material[bg] = BACKGROUND
    ids = np.zeros((h, w), np.uint16)
    return Canvas(full, depth, ids, material, f, cx, cy)


_LEAF_SHAPE = np.array(
    [
        (math.cos(t), 0.5 * math.sin(t) * (1.0 - 0.55 * math.cos(t)) * 1.6)
        for t in np.linspace(0.0, 2.0 * math.pi, 11)[:-1]
    ]
)


@dataclass
class Leaves:
    polys: np.ndarray  # (n, k, 2) int32 pixel outlines
    key: np.ndarray  # colour group: hue * 16 + brightness level


def leaf_polygons(
    rng: np.random.Generator,
    canvas: Canvas,
    light: Light,
    lx: np.ndarray,
    ly: np.ndarray,
    lz: np.ndarray,
    y_front: float,
    y_back: float,
    n_hues: int,
) -> Leaves:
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
    return Leaves(polys, hue * 16 + level)


def fill_leaves(
    canvas: Canvas,
    leaves: Leaves,
    sel: np.ndarray,
    greens: np.ndarray,
    light: Light,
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
        cv2.fillPoly(canvas.material, polys, LEAF)


def draw_wood(canvas: Canvas, payload: object, color: np.ndarray) -> None:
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
        canvas.material[sl][m] = WOOD
        return
    if kind == "branch":
        _, xa, za, xb, zb, y, th = payload
        pa = tuple(int(c) for c in canvas.project(xa, y, za))
        pb = tuple(int(c) for c in canvas.project(xb, y, zb))
        t = max(1, int(canvas.fx * th / y))
        cv2.line(canvas.rgb, pa, pb, (color * 0.9).tolist(), t, cv2.LINE_AA)
        cv2.line(canvas.depth, pa, pb, float(y), t)
        cv2.line(canvas.ids, pa, pb, 0, t)
        cv2.line(canvas.material, pa, pb, WOOD, t)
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


def finish_rgb(rng: np.random.Generator, canvas: Canvas, light: Light) -> np.ndarray:
    rgb = canvas.rgb
    h, w = canvas.depth.shape
    leaf = canvas.material == LEAF
    gain = np.where(leaf, np.float32(0.88) + np.float32(0.24) * noise(rng, h, w, 2), np.float32(1.0))
    if light.shadow > 0.1:
        dapple = noise(rng, h, w, 18)
        shadowed = (canvas.material >= WOOD) & (dapple < 0.45)
        gain = np.where(shadowed, gain * np.float32(1.0 - light.shadow * 0.6), gain)
    if light.mode == "night-flash":  # the flash falls off with distance; nothing lights the sky
        gain = gain * np.clip((np.float32(FLASH_REF_M) / canvas.depth) ** 2, 0.0, 1.6)
    rgb = rgb * (gain * _vignette(h, w))[..., None]
    rgb = cv2.GaussianBlur(rgb, (0, 0), 0.6)
    rgb += (_white_noise(rng, h, w) * np.float32(0.012))[..., None]
    np.clip(rgb, 0.0, 1.0, out=rgb)
    return cv2.LUT((rgb * 255.0 + 0.5).astype(np.uint8), _GAMMA_LUT)


def tof_depth(
    rng: np.random.Generator, canvas: Canvas, rgb: np.ndarray, max_range_m: tuple[float, float]
) -> np.ndarray:
    """True depth plus ToF-like noise and holes; NaN = no reading."""
    d = canvas.depth.copy()
    valid = np.isfinite(d)
    max_range = rng.uniform(*max_range_m)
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
