"""A response cache that SQLite cannot read is moved aside and replaced (issue 23): `run` and `ask`
go on, the warning names the cache file and the moved-aside file, model samples get records;
an unreadable row is a miss, and a cache that breaks mid-run is a miss and a skipped store."""

from __future__ import annotations

import os
import sqlite3
import subprocess
import sys
import warnings
from pathlib import Path

import pytest

from fault_client import FaultServer, fault_config, one_scene
from harvestbench.vlm.cache import CacheWarning, ResponseCache
from harvestbench.vlm.types import ModelReply, Usage
from recs import read_records
from test_faults import _registry


def _filled(path: Path, rows: int = 400) -> None:
    cache = ResponseCache(path)
    for i in range(rows):
        cache.put(f"k{i}", "p", "m", ModelReply("x" * 800, Usage(1, 2), 0.1, None, None))
    cache.close()


def _truncate(path: Path) -> None:
    with path.open("r+b") as fh:
        fh.truncate(path.stat().st_size // 2)


def _overwrite(path: Path) -> None:
    path.write_bytes(b"not a database, a log line\n" * 200)


def _aside(path: Path) -> list[Path]:
    """The moved-aside caches (without the -wal and -shm files moved with them)."""
    return sorted(p for p in path.parent.glob(path.name + ".corrupt-*") if not p.name.endswith(("-wal", "-shm")))


@pytest.mark.parametrize("damage", [_truncate, _overwrite], ids=["truncated", "overwritten"])
def test_an_unreadable_cache_is_moved_aside_and_a_fresh_one_starts(tmp_path: Path, damage: object) -> None:
    path = tmp_path / "responses.sqlite"
    _filled(path)
    before = path.read_bytes() if damage is _truncate else None
    damage(path)  # type: ignore[operator]
    damaged = path.read_bytes()
    assert before is None or damaged != before
    with pytest.warns(CacheWarning) as caught:
        cache = ResponseCache(path)
    (aside,) = _aside(path)
    assert aside.read_bytes() == damaged  # kept, untouched, for whoever wants to look
    assert len(caught) == 1 and str(path) in str(caught[0].message) and str(aside) in str(caught[0].message)
    assert cache.get("k1") is None and len(cache) == 0
    cache.put("k1", "p", "m", ModelReply("fresh", Usage(1, 2), 0.1, None, None))
    hit = cache.get("k1")
    assert hit is not None and hit.text == "fresh"
    cache.close()


def test_an_unreadable_row_is_a_miss(tmp_path: Path) -> None:
    path = tmp_path / "responses.sqlite"
    _filled(path, rows=1)
    db = sqlite3.connect(str(path))
    db.execute("INSERT INTO responses (key, reply, usage) VALUES ('bad', CAST(x'ff00fe' AS TEXT), '{}')")
    db.commit()
    db.close()
    cache = ResponseCache(path)
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # a bad row is a quiet miss, not a broken cache
        assert cache.get("bad") is None  # not UTF-8: SQLite cannot hand it back as text
    hit = cache.get("k0")
    assert hit is not None and hit.text == "x" * 800
    cache.close()


def test_a_cache_that_breaks_mid_run_is_a_miss_and_a_skipped_store_with_one_warning(tmp_path: Path) -> None:
    cache = ResponseCache(tmp_path / "responses.sqlite")
    cache.put("k", "p", "m", ModelReply("r", Usage(1, 2), 0.1, None, None))
    assert cache._db is not None
    cache._db.close()  # what a file gone bad under a running process looks like to sqlite3: an error per call
    reply = ModelReply("r", Usage(1, 2), 0.1, None, None)
    with pytest.warns(CacheWarning) as caught:
        assert cache.get("k") is None and cache.get("k") is None
        cache.put("k", "p", "m", reply)
        cache.put("k", "p", "m", reply)
    assert [("read" in str(w.message), "written" in str(w.message)) for w in caught] == [(True, False), (False, True)]


def _cli(*args: str, env: dict[str, str]) -> subprocess.CompletedProcess[str]:
    return subprocess.run([sys.executable, "-m", "harvestbench.cli", *args], capture_output=True, text=True,
                          timeout=180, env={**os.environ, **env})  # fmt: skip


@pytest.mark.parametrize("damage", [_truncate, _overwrite], ids=["truncated", "overwritten"])
def test_run_and_ask_go_on_past_an_unreadable_cache(
    tmp_path: Path, synth_dir: Path, fault_server: FaultServer, damage: object
) -> None:
    cache_dir = tmp_path / "cache"
    path = cache_dir / "responses.sqlite"
    env = {"HARVESTBENCH_CACHE": str(cache_dir)}
    reg = _registry(tmp_path, fault_server.url, ["local"])
    cfg = fault_config(tmp_path, one_scene(tmp_path, synth_dir), ["local"], planners=["greedy"])
    for i, command in enumerate(("run", "ask")):
        cache_dir.mkdir(exist_ok=True)
        _filled(path)
        damage(path)  # type: ignore[operator]
        if command == "run":
            res = _cli("run", str(cfg), "--out", str(tmp_path / "run"), "--registry", str(reg), env=env)
        else:
            res = _cli("ask", str(tmp_path / "data" / "apple-1"), "--model", "local", "--registry", str(reg),
                       "--arms", "2", "--json", env=env)  # fmt: skip
        assert res.returncode == 0, res.stdout + res.stderr
        asides = _aside(path)
        assert len(asides) == i + 1
        assert str(path) in res.stderr and str(asides[-1]) in res.stderr, res.stderr
        if command == "run":
            recs = read_records(tmp_path / "run")
            models = [r for r in recs if r["sample"]["method"] == "local"]
            assert len(models) == 1 and models[0]["status"] == "done", models
            assert any(r["sample"]["method"] == "greedy" and r["status"] == "done" for r in recs)
        else:
            assert '"status": "done"' in res.stdout
        with sqlite3.connect(str(path)) as db:  # the fresh cache holds the new reply
            assert db.execute("SELECT COUNT(*) FROM responses").fetchone()[0] == 1
