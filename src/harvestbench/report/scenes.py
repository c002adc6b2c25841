"""The report's scene browser (`scene_payload`) and the scenes a report shows images of (its
thumbnails, the qualitative figure), each folder loaded at most once per report. Nothing else in
a report reads a scene folder: the tables and the failure analysis come from the records alone,
so a run folder copied without its scenes reports everything but the images. The browser reads
again, from the records file, only the records it shows (one per table row and scene)."""

from __future__ import annotations

import base64
import hashlib
from collections.abc import Iterator, Sequence
from contextlib import contextmanager, suppress
from functools import cache
from pathlib import Path
from typing import Any

from harvestbench.report.compact import Row, full_records
from harvestbench.report.rows import label
from harvestbench.scene import Scene, SceneError

THUMB_W = 480
REPLY_CHARS = 20000

_OPEN: list[dict[str, Scene | None]] = []  # the scenes of the report being built (innermost last)


@contextmanager
def one_load_each() -> Iterator[None]:
    """While the block runs, `shown_scene` loads each folder once (the report's build)."""
    _OPEN.append({})
    try:
        yield
    finally:
        _OPEN.pop()


def shown_scene(folder: str | None) -> Scene | None:
    """The scene of `folder` for the images a report shows; None where there is no folder or it
    cannot be read (the report then shows no image of it)."""
    from harvestbench import scene as scene_module

    if folder is None:
        return None
    cache = _OPEN[-1] if _OPEN else {}
    if folder not in cache:
        try:
            cache[folder] = scene_module.load_scene(folder)
        except SceneError:
            cache[folder] = None
    return cache[folder]


THUMB_QUALITY = 80
THUMB_MAGIC = b"HBTHUMB1"  # then the SHA-256 of the JPEG bytes, then the JPEG bytes


def thumb_path(image_sha256: str) -> Path:
    """The cache entry of the thumbnail of an image with this SHA-256 (and these thumbnail
    settings and encoder version): `$HARVESTBENCH_CACHE/thumbs/`."""
    from harvestbench.data.suites import cache_root

    return cache_root() / "thumbs" / f"{image_sha256}-w{THUMB_W}-q{THUMB_QUALITY}-cv{_encoder()}.thumb"


@cache
def _encoder() -> str:
    from importlib import metadata

    try:
        return metadata.version("opencv-python-headless")
    except metadata.PackageNotFoundError:
        import cv2

        return str(cv2.__version__)


def _cached_jpeg(entry: Path) -> bytes | None:
    """The JPEG bytes of a cache entry; None where it is absent, unreadable or damaged."""
    try:
        data = entry.read_bytes()
    except OSError:
        return None
    head, digest, jpeg = data[: len(THUMB_MAGIC)], data[len(THUMB_MAGIC) : len(THUMB_MAGIC) + 32], data[40:]
    if head != THUMB_MAGIC or hashlib.sha256(jpeg).digest() != digest:
        return None
    return jpeg


def _encode_thumb(scene: Scene) -> tuple[bytes, float]:
    import cv2

    rgb = scene.rgb()
    scale = min(1.0, THUMB_W / rgb.shape[1])
    small = cv2.resize(rgb, (round(rgb.shape[1] * scale), round(rgb.shape[0] * scale)), interpolation=cv2.INTER_AREA)
    _, buf = cv2.imencode(".jpg", small[:, :, ::-1], [cv2.IMWRITE_JPEG_QUALITY, THUMB_QUALITY])
    return buf.tobytes(), scale


def _thumb(scene: Scene) -> tuple[str, float]:
    """The scene image's thumbnail as a data URL, and its scale: made once per image (by its
    SHA-256) and cached; a damaged or unreadable cache entry is made again and rewritten."""
    from harvestbench.atomic import write_bytes_atomic
    from harvestbench.scene_files import check_file

    path = scene.path(scene.image)
    try:
        entry: Path | None = thumb_path(hashlib.sha256(path.read_bytes()).hexdigest())
    except OSError:
        entry = None  # the image cannot be read: rgb() below says why
    jpeg = _cached_jpeg(entry) if entry is not None else None
    if jpeg is not None:
        check_file(path, "image", scene.camera, full=False)  # what rgb() checks that is not in the bytes
        scale = min(1.0, THUMB_W / scene.camera.width)
    else:
        jpeg, scale = _encode_thumb(scene)
        if entry is not None:
            with suppress(OSError):  # a cache that cannot be written: the report goes on without it
                entry.parent.mkdir(parents=True, exist_ok=True)
                write_bytes_atomic(entry, THUMB_MAGIC + hashlib.sha256(jpeg).digest() + jpeg)
    return "data:image/jpeg;base64," + base64.b64encode(jpeg).decode(), scale


def _proj(cam: Any, p: Sequence[float], scale: float) -> dict[str, Any]:
    uv = cam.project(tuple(p)) if cam is not None else None
    return {
        "x": round(float(p[0]), 4),
        "y": round(float(p[1]), 4),
        "z": round(float(p[2]), 4),
        "u": None if uv is None else round(uv[0] * scale, 1),
        "v": None if uv is None else round(uv[1] * scale, 1),
    }


SHOWN_METRICS = ("detection_ratio", "harvested_ratio", "order_violation", "kinematic_collision",
                 "trajectory_distance_m", "makespan_s")  # fmt: skip


def _shown(name: str, value: Any) -> str:
    """A scene card's value: ratios in percent to 1 decimal, metres to 3, seconds to 2."""
    if value is None:
        return "–"
    if isinstance(value, bool):
        return "yes" if value else "no"
    if name.endswith("_ratio"):
        return f"{100 * float(value):.1f} %"
    if name.endswith("_m"):
        return f"{float(value):.3f} m"
    if name.endswith("_s"):
        return f"{float(value):.2f} s"
    return str(value)


def card_metrics(m: Any) -> list[tuple[str, str]]:
    """(name, value) of the metrics a scene card shows, formatted; harvested by δ, tightest last."""
    out: list[tuple[str, str]] = []
    for k in SHOWN_METRICS:
        v = m.get(k) if m else None
        if isinstance(v, dict):
            out += [(f"{k} δ={d}", _shown(k, x)) for d, x in sorted(v.items(), key=lambda kv: -float(kv[0]))]
        else:
            out.append((k, _shown(k, v)))
    return out


def scene_list(records: Sequence[Row]) -> str:
    """The scene browser's list: one button per scene, in the order of `scene_payload`."""
    import html

    counts: dict[tuple[str, str], int] = {}
    for r in records:
        counts[(r.sample.dataset, r.sample.scene)] = counts.get((r.sample.dataset, r.sample.scene), 0) + 1
    items = "".join(f'<li><button type="button">{html.escape(f"{ds} / {sid} ({n})")}</button></li>'
                    for (ds, sid), n in sorted(counts.items()))  # fmt: skip
    return f'<ul id="scenes" aria-label="scenes">{items}</ul>'


def _shown_samples(recs: Sequence[Row]) -> list[tuple[Row, int]]:
    """One record per row of the tables (method, variant, zone, depth, arms, layout) of one scene,
    with how many repeats that row has there: the lowest repeat that is `done`, else the lowest
    repeat. The browser's size then grows with the rows and scenes, not with the repeats."""
    groups: dict[tuple[Any, ...], list[Row]] = {}
    for r in recs:
        s = r.sample
        key = (label(r), s.variant, s.zone, s.depth, s.arms, s.rows, s.partition if s.rows > 1 else "")
        groups.setdefault(key, []).append(r)
    return [(min(g, key=lambda r: (not r.ok, r.sample.repeat)), len(g)) for g in groups.values()]


def scene_payload(records: Sequence[Row]) -> list[dict[str, Any]]:
    """The scene browser's data: per scene its image and fruit (where its folder can be read) and,
    per row of the tables, one sample's metrics, paths and stored failure categories
    (`_shown_samples`)."""
    by_scene: dict[tuple[str, str], list[Row]] = {}
    for one in records:
        by_scene.setdefault((one.sample.dataset, one.sample.scene), []).append(one)
    out = []
    for (ds, sid), recs in sorted(by_scene.items()):
        scene = shown_scene(recs[0].scene_dir)
        item: dict[str, Any] = {"dataset": ds, "scene": sid, "samples": []}
        try:
            thumb = _thumb(scene) if scene is not None else None
        except SceneError:
            thumb = None  # an unreadable image: the browser shows the top view only
        cam, scale = (scene.camera, thumb[1]) if scene is not None and thumb is not None else (None, 1.0)
        if scene is not None:
            item["fruit"] = [_proj(cam, f.center, scale) for f in scene.fruits]
        if thumb is not None and scene is not None:
            item.update(image=thumb[0], w=round(scene.camera.width * scale), h=round(scene.camera.height * scale))
        shown = _shown_samples(recs)
        for (row, repeats), r in zip(shown, full_records([row for row, _ in shown]), strict=True):
            m = r.metrics
            b = r.breakdown if r.ok else None
            arms = r.plan.arm_waypoints() if r.plan else []
            item["samples"].append(
                {
                    "method": label(row), "variant": r.sample.variant, "zone": r.sample.zone, "depth": r.sample.depth,
                    "arms": r.sample.arms, "status": r.status, "parse_status": r.parse_status,
                    "repeat": r.sample.repeat, "repeats": repeats,
                    "reply": (r.reply or "")[:REPLY_CHARS], "error": r.error,
                    "metrics": card_metrics(m),
                    "paths": [[_proj(cam, p, scale) for p in arm if len(p) == 3] for arm in arms],
                    "fruit_cat": b.fruit if b else None,
                    "wp_cat": b.waypoints if b else None,
                    **({"layout": f"{r.sample.rows}x{r.sample.arms // r.sample.rows} {r.sample.partition}"}
                       if r.sample.rows > 1 else {}),
                }
            )  # fmt: skip
        out.append(item)
    return out
