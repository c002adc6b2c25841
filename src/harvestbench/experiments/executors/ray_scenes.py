"""Scenes through Ray's object store (docs/scaling.md): the driver packs each scene folder's
files as bytes once (`pack_scene`, `ray.put` by the executor); a worker process writes them into
a temporary folder of its own (`WorkerScenes`) and loads the scene from there (`ShippedScenes`),
so no shared file system is assumed."""

from __future__ import annotations

import hashlib
import os
import shutil
import tempfile
from collections import OrderedDict
from pathlib import Path

from harvestbench.experiments.work import SceneCache
from harvestbench.records import Record
from harvestbench.scene import Scene

SceneFiles = dict[str, bytes]  # path inside the scene folder -> contents


def pack_scene(folder: str | Path) -> tuple[str, SceneFiles]:
    """Every file of a scene folder as bytes, and a digest of them (the worker's cache key)."""
    root = Path(folder)
    files: SceneFiles = {}
    for path in sorted(root.rglob("*")):
        if path.is_file():
            files[path.relative_to(root).as_posix()] = path.read_bytes()
    digest = hashlib.sha256()
    for name, data in files.items():
        digest.update(name.encode() + b"\0" + hashlib.sha256(data).digest())
    return digest.hexdigest()[:24], files


class WorkerScenes:
    """Scenes this worker process has written from the object store, the latest `keep` kept."""

    def __init__(self, keep: int = 32) -> None:
        self.root = Path(tempfile.mkdtemp(prefix=f"harvestbench-ray-{os.getpid()}-"))
        self.keep = keep
        self._folders: OrderedDict[str, Path] = OrderedDict()

    def folder(self, digest: str, files: SceneFiles, name: str) -> Path:
        """The local folder holding these files (written on first use); `name` is the driver's
        folder name, so a message naming a file names one the user recognises."""
        if digest in self._folders:
            self._folders.move_to_end(digest)
            return self._folders[digest]
        folder = self.root / digest / name
        tmp = self.root / f"{digest}.tmp"
        shutil.rmtree(tmp, ignore_errors=True)
        for rel, data in files.items():
            path = tmp / name / rel
            path.parent.mkdir(parents=True, exist_ok=True)
            path.write_bytes(data)
        (tmp / name).mkdir(parents=True, exist_ok=True)
        os.replace(tmp, self.root / digest)
        self._folders[digest] = folder
        while len(self._folders) > self.keep:
            _, old = self._folders.popitem(last=False)
            shutil.rmtree(old.parent, ignore_errors=True)
        return folder


_WORKER: WorkerScenes | None = None


def worker_scenes() -> WorkerScenes:
    global _WORKER
    if _WORKER is None:
        _WORKER = WorkerScenes()
    return _WORKER


class ShippedScenes(SceneCache):
    """The `SceneCache` of a task: the driver's folder name maps to the shipped copy."""

    def __init__(self, driver_folder: str, digest: str, files: SceneFiles) -> None:
        super().__init__()
        self.driver_folder = driver_folder
        self.local = worker_scenes().folder(digest, files, Path(driver_folder).name or "scene")

    def __call__(self, folder: str) -> Scene:
        return super().__call__(str(self.local) if folder == self.driver_folder else folder)

    def driver_paths(self, rec: Record) -> Record:
        """The record with the worker's folder replaced by the driver's in its error message."""
        if rec.error and str(self.local) in rec.error:
            return rec.model_copy(update={"error": rec.error.replace(str(self.local), self.driver_folder)})
        return rec
