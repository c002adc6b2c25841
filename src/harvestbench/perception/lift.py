"""Stage 2 of the oracle route: masked depth pixels -> one 3D fruit centre per mask.

Pinhole back-projection (docs/spec.md section 1), depth outside [d_min, d_max] dropped, DBSCAN with the
paper's eps 0.04 m and min 10 points, the largest cluster kept. The camera sees the fruit's
front surface: the surface point on the cluster's mean viewing ray is estimated from the
cluster's mean depth (for a sphere seen as a disc, the mean depth of the visible surface lies
r/3 behind its nearest point), then pushed back by the fruit radius along that ray. The radius
comes from the cluster's lateral extent, clamped to the crop's range.
"""

from __future__ import annotations

import functools
from dataclasses import dataclass, field

import numpy as np

from harvestbench.robot import Point
from harvestbench.scene import Camera

# Why a mask yields no fruit (counted per scene).
REASONS = ("too_few_depth_pixels", "no_cluster")


@dataclass(frozen=True)
class LiftParams:
    """Every lifting parameter, with the paper's values (DBSCAN) and sensor-range defaults."""

    d_min_m: float = 0.25
    d_max_m: float = 6.0
    eps_m: float = 0.04
    min_points: int = 10
    max_points: int = 400  # masks with more valid pixels are subsampled on a regular pixel grid
    diameter_range_m: tuple[float, float] = (0.06, 0.10)
    extent_percentiles: tuple[float, float] = (5.0, 95.0)

    @classmethod
    def for_crop(cls, crop: str, **overrides: object) -> LiftParams:
        from harvestbench.crops import crop_profile

        # the crop's diameter range: the radius estimate is clamped to half of it
        rng = crop_profile(crop).diameter_range_m
        return cls(**{"diameter_range_m": rng, **overrides})  # type: ignore[arg-type]


@dataclass(frozen=True)
class Lifted:
    center: Point
    radius_m: float
    n_points: int


@dataclass
class LiftStats:
    """Per-scene counts: fruit lifted and masks dropped, by reason."""

    lifted: int = 0
    dropped: dict[str, int] = field(default_factory=lambda: dict.fromkeys(REASONS, 0))

    def to_json(self) -> dict[str, object]:
        return {"lifted": self.lifted, "dropped": dict(self.dropped)}


# Each mask's points are moved this far apart in X before one DBSCAN call clusters every mask
# of a scene: no two masks' points can be neighbours, so the result equals one call per mask,
# without paying scikit-learn's fixed per-call cost (about 2 ms) for every fruit.
_MASK_SPACING_M = 1000.0


@functools.cache
def warm_up() -> None:
    """Pay the once-per-process cost of clustering now: importing scikit-learn's DBSCAN (1-3 s,
    nearly all of it the import of sklearn.cluster and what it pulls in) and one tiny first call.
    Callers that time lifting call this before their clock starts; later calls do nothing."""
    from sklearn.cluster import DBSCAN

    DBSCAN(eps=0.04, min_samples=10).fit_predict(np.random.default_rng(0).random((50, 3)))


def _dbscan_labels(clouds: list[np.ndarray], eps: float, min_points: int) -> list[np.ndarray]:
    """DBSCAN labels of each point cloud, computed in one call (clusters never span two clouds)."""
    from sklearn.cluster import DBSCAN

    if not clouds:
        return []
    shifted = [c + np.array([k * _MASK_SPACING_M, 0.0, 0.0]) for k, c in enumerate(clouds)]
    labels = DBSCAN(eps=eps, min_samples=min_points).fit_predict(np.concatenate(shifted))
    return np.split(labels, np.cumsum([len(c) for c in clouds])[:-1])


def _largest(labels: np.ndarray) -> np.ndarray | None:
    """Boolean selector of the largest cluster, or None when every point is noise."""
    good = labels[labels >= 0]
    if good.size == 0:
        return None
    sel: np.ndarray = labels == int(np.bincount(good).argmax())
    return sel


def mask_points(
    mask: np.ndarray, depth: np.ndarray, cam: Camera, params: LiftParams, offset: tuple[int, int] = (0, 0)
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Valid (u, v, depth) of a mask's pixels; `offset` is the mask's (row, col) origin in `depth`."""
    r0, c0 = offset
    h, w = mask.shape
    d = depth[r0 : r0 + h, c0 : c0 + w]
    ok = mask & np.isfinite(d) & (d >= params.d_min_m) & (d <= params.d_max_m)
    n = int(np.count_nonzero(ok))
    if n > params.max_points:
        stride = int(np.ceil(np.sqrt(n / params.max_points)))
        grid = np.zeros_like(ok)
        grid[::stride, ::stride] = True
        ok &= grid
    vv, uu = np.nonzero(ok)
    return uu.astype(np.float64) + c0, vv.astype(np.float64) + r0, d[vv, uu].astype(np.float64)


def lift_mask(
    mask: np.ndarray,
    depth: np.ndarray,
    cam: Camera,
    params: LiftParams,
    offset: tuple[int, int] = (0, 0),
) -> Lifted | str:
    """The fruit centre seen through `mask`, or the reason there is none."""
    return lift_masks([(mask, offset)], depth, cam, params)[0]


def lift_masks(
    masks: list[tuple[np.ndarray, tuple[int, int]]], depth: np.ndarray, cam: Camera, params: LiftParams
) -> list[Lifted | str]:
    """`lift_mask` for every (mask, offset) of a scene, with one DBSCAN call for all of them."""
    out: list[Lifted | str | None] = []
    todo: list[tuple[int, np.ndarray, np.ndarray, np.ndarray]] = []
    for mask, offset in masks:
        u, v, d = mask_points(mask, depth, cam, params, offset)
        if d.size < params.min_points:
            out.append("too_few_depth_pixels")
            continue
        # Pinhole back-projection into the benchmark frame (docs/spec.md section 1): X right, Y depth, Z up.
        pts = np.column_stack([(u - cam.cx) * d / cam.fx, d, -(v - cam.cy) * d / cam.fy])
        todo.append((len(out), pts, u, v))
        out.append(None)
    labels = _dbscan_labels([t[1] for t in todo], params.eps_m, params.min_points)
    for (i, pts, u, v), lab in zip(todo, labels, strict=True):
        sel = _largest(lab)
        out[i] = "no_cluster" if sel is None else _centre(pts[sel], u[sel], v[sel], cam, params)
    return [o for o in out if o is not None]


def _centre(cl: np.ndarray, u: np.ndarray, v: np.ndarray, cam: Camera, params: LiftParams) -> Lifted:
    lo, hi = params.extent_percentiles
    ext_x = np.percentile(cl[:, 0], hi) - np.percentile(cl[:, 0], lo)
    ext_z = np.percentile(cl[:, 2], hi) - np.percentile(cl[:, 2], lo)
    # The central 90 % of a disc's chord spans about 0.9 of its diameter in the wider axis.
    r_min, r_max = params.diameter_range_m[0] / 2, params.diameter_range_m[1] / 2
    radius = float(np.clip(max(ext_x, ext_z) / 1.8, r_min, r_max))
    surface = float(cl[:, 1].mean()) - radius / 3.0
    center = cam.back_project(float(u.mean()), float(v.mean()), surface + radius)
    return Lifted(center, radius, int(cl.shape[0]))
