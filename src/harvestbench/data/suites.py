"""Built-in scene suites, generated on first use into a cache folder and reused."""

from __future__ import annotations

import os
import shutil
import tempfile
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from harvestbench.data.synth import GENERATOR_VERSION, Crop, SynthConfig, generate_scene
from harvestbench.scene import Scene, SceneError, load_scene, save_scene

# The paper's fruit-count groups: <5, 5-10, >10 fruits; suites cycle through them.
FRUIT_GROUPS: tuple[tuple[int, int], ...] = ((2, 4), (5, 10), (11, 16))


@dataclass(frozen=True)
class SuiteSpec:
    name: str
    crop: Crop
    seed: int
    size: int = 60
    canopy_m: float | None = None  # a tall canopy (arm arrays), in a taller image
    height: int = 480
    groups: tuple[tuple[int, int], ...] = FRUIT_GROUPS

    def config(self, index: int) -> SynthConfig:
        group = self.groups[index % len(self.groups)]
        if self.canopy_m is None:
            return SynthConfig(crop=self.crop, fruits=group)
        return SynthConfig(crop=self.crop, fruits=group, canopy_m=self.canopy_m, height=self.height)

    def scene_id(self, index: int) -> str:
        return f"{self.name}-{index:04d}"


SUITES: dict[str, SuiteSpec] = {
    "synthetic-apple": SuiteSpec("synthetic-apple", "apple", seed=20260101),
    "synthetic-citrus": SuiteSpec("synthetic-citrus", "citrus", seed=20260202),
    # tall canopies for arm arrays of 2-3 rows (docs/spec.md section 3.1): 1.8 m of fruit in a
    # 640 x 800 image, 6-18 fruit (the groups' counts, larger)
    "synthetic-apple-tall": SuiteSpec(
        "synthetic-apple-tall",
        "apple",
        seed=20260303,
        size=30,
        canopy_m=1.8,
        height=800,
        groups=((6, 9), (10, 13), (14, 18)),
    ),
}


def cache_root() -> Path:
    """`$HARVESTBENCH_CACHE`, else `$XDG_CACHE_HOME/harvestbench`, else `~/.cache/harvestbench`."""
    env = os.environ.get("HARVESTBENCH_CACHE")
    if env:
        return Path(env)
    xdg = os.environ.get("XDG_CACHE_HOME")
    return (Path(xdg) if xdg else Path.home() / ".cache") / "harvestbench"


def suite_dir(name: str) -> Path:
    return cache_root() / "suites" / f"{name}--{GENERATOR_VERSION.replace('/', '-')}"


def fruit_group(n: int) -> str:
    """The paper's fruit-count group of a scene with n fruits."""
    return "<5" if n < 5 else ("5-10" if n <= 10 else ">10")


def write_synthetic_scene(cfg: SynthConfig, seed: int, index: int, scene_id: str, dest: Path) -> Path:
    """Render one scene and write it atomically to `dest` (a half-written folder never appears)."""
    scene, rgb, depth, masks = generate_scene(cfg, seed, index, scene_id)
    return write_atomically(dest, lambda tmp: save_scene(scene, tmp, rgb, depth, masks))


def write_atomically(dest: Path, fill: Callable[[Path], object]) -> Path:
    """Fill a fresh temporary folder beside `dest`, then swap it into place (never half-written)."""
    dest.parent.mkdir(parents=True, exist_ok=True)
    tmp = Path(tempfile.mkdtemp(prefix=f".{dest.name}.", dir=dest.parent))
    try:
        fill(tmp)
        if dest.exists():
            shutil.rmtree(dest)
        os.replace(tmp, dest)
    finally:
        if tmp.exists():
            shutil.rmtree(tmp, ignore_errors=True)
    return dest


def ensure_suite(
    name: str,
    limit: int | None = None,
    progress: Callable[[int, int], None] | None = None,
) -> list[Path]:
    """Scene folders of a built-in suite (the first `limit`), generating the missing ones."""
    if name not in SUITES:
        raise KeyError(f"unknown suite {name!r}; built-in suites: {', '.join(SUITES)}")
    spec = SUITES[name]
    n = spec.size if limit is None else max(0, min(limit, spec.size))
    root = suite_dir(name)
    out = [root / spec.scene_id(i) for i in range(n)]
    missing = [i for i in range(n) if not (out[i] / "scene.json").is_file()]
    for k, i in enumerate(missing, start=1):
        write_synthetic_scene(spec.config(i), spec.seed, i, spec.scene_id(i), out[i])
        if progress is not None:
            progress(k, len(missing))
    return out


def console_progress(what: str) -> Callable[[int, int], None]:
    """A progress callback that shows a rich bar on stderr once work starts (nothing when no work)."""
    state: dict[str, Any] = {}

    def update(done: int, total: int) -> None:
        if "bar" not in state:
            from rich.console import Console
            from rich.progress import Progress

            state["bar"] = Progress(console=Console(stderr=True), transient=True)
            state["bar"].start()
            state["task"] = state["bar"].add_task(what, total=total)
        state["bar"].update(state["task"], completed=done)
        if done >= total:
            state.pop("bar").stop()

    return update


def load_suite(name: str, limit: int | None = None) -> list[Scene]:
    """Load a built-in suite; a cached scene that fails validation is regenerated once."""
    scenes = []
    spec = SUITES.get(name)
    for path in ensure_suite(name, limit):
        try:
            scenes.append(load_scene(path))
        except SceneError:
            if spec is None:
                raise
            i = int(path.name.rsplit("-", 1)[1])
            write_synthetic_scene(spec.config(i), spec.seed, i, spec.scene_id(i), path)
            scenes.append(load_scene(path))
    return scenes


# ---------------------------------------------------------------- real data

AK_FUJI = "ak-fuji"
AK_FUJI_VERSION = "akfuji-1"
PACKAGED_AK_FUJI = Path(__file__).resolve().parent / "ak-fuji-rgbd"  # package data (its README.md)


def ak_fuji_source() -> Path:
    """The ak-fuji-rgbd folder to import: `$HARVESTBENCH_AK_FUJI` when set (e.g. the original
    download), else the copy packaged with harvestbench."""
    env = os.environ.get("HARVESTBENCH_AK_FUJI")
    return Path(env) if env else PACKAGED_AK_FUJI


def _ak_fuji_dest() -> Path:
    return cache_root() / "suites" / f"{AK_FUJI}--{AK_FUJI_VERSION}"


def ak_fuji_available() -> bool:
    """Whether the ak-fuji scenes can be had: imported already, or `ak_fuji_source()` holds the
    dataset (False only when `$HARVESTBENCH_AK_FUJI` names a folder without it, or an install
    lost its package data)."""
    sets = ak_fuji_source() / "preprocessed_data" / "sets_all.txt"
    return (_ak_fuji_dest() / "COMPLETE").is_file() or sets.is_file()


def ensure_ak_fuji(src: Path | None = None) -> list[Path]:
    """The four real ak-fuji scenes, imported once into the cache (atomically)."""
    from harvestbench.data.akfuji import import_ak_fuji

    dest = _ak_fuji_dest()
    if (dest / "COMPLETE").is_file():
        return sorted(p for p in dest.iterdir() if p.is_dir())
    source = src or ak_fuji_source()

    def fill(tmp: Path) -> None:
        import_ak_fuji(source, tmp)
        (tmp / "COMPLETE").write_text("ok\n", encoding="utf-8")

    write_atomically(dest, fill)
    return sorted(p for p in dest.iterdir() if p.is_dir())
