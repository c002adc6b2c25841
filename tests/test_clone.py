"""The repository is the whole project: a clone with nothing beside it runs the demo's dry run
with the four real ak-fuji scenes and passes the tests that read real data.

The clone is the working tree as `git` sees it: every file `git ls-files --cached --others
--exclude-standard` names (tracked files and untracked files that are not ignored, with their
contents in the working tree), copied into a fresh temporary folder. A `git clone` of HEAD would
test the last commit rather than the tree under test, so a change that is not committed yet, or
a data file added but not yet committed, would go unseen; ignored files (`.venv`, caches,
build output) are what a clone never has, and they are left out. The copy's parent folder has
no `shared` folder, `HARVESTBENCH_CACHE` is an empty folder, `HARVESTBENCH_AK_FUJI` is unset
and `PYTHONPATH` is the copy's `src` only, so the package imported is the copy's (asserted).

Only the tests marked `real_data` run inside the copy (not the whole suite again).
"""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
import xml.etree.ElementTree as ET
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
AK_FUJI_SCENES = {"ak-fuji-121804", "ak-fuji-123505", "ak-fuji-125309", "ak-fuji-192424"}
MIN_REAL_DATA_TESTS = 12  # the tests marked real_data when this was written; more is fine


def _copy_working_tree(dest: Path) -> int:
    """Copy the files a clone of the working tree has into `dest`; returns how many."""
    listed = subprocess.run(
        ["git", "-C", str(ROOT), "ls-files", "-z", "--cached", "--others", "--exclude-standard"],
        capture_output=True,
        check=True,
    ).stdout.decode()
    n = 0
    for rel in sorted({p for p in listed.split("\0") if p}):
        src = ROOT / rel
        if not src.is_file():  # a tracked file deleted in the working tree
            continue
        (dest / rel).parent.mkdir(parents=True, exist_ok=True)
        shutil.copy2(src, dest / rel)
        n += 1
    return n


def _clone_env(clone: Path, cache: Path) -> dict[str, str]:
    env = {k: v for k, v in os.environ.items() if k not in ("PYTHONPATH", "HARVESTBENCH_AK_FUJI")}
    env["HARVESTBENCH_CACHE"] = str(cache)
    env["PYTHONPATH"] = str(clone / "src")
    return env


def test_a_clone_with_nothing_beside_it_has_the_real_scenes_and_passes_the_real_data_tests(tmp_path: Path) -> None:
    clone, cache = tmp_path / "harvestbench", tmp_path / "cache"
    cache.mkdir()
    assert _copy_working_tree(clone) > 100
    assert (clone / "src" / "harvestbench" / "data" / "ak-fuji-rgbd" / "LICENSE").is_file()
    assert sorted(p.name for p in clone.parent.iterdir()) == ["cache", "harvestbench"]  # no `shared` beside it
    env = _clone_env(clone, cache)
    py = [sys.executable]
    where = subprocess.run([*py, "-c", "import harvestbench; print(harvestbench.__file__)"], cwd=clone, env=env,
                           capture_output=True, text=True, check=True).stdout.strip()  # fmt: skip
    assert Path(where) == clone / "src" / "harvestbench" / "__init__.py", where

    dry = subprocess.run([*py, "-m", "harvestbench.cli", "demo", "--dry-run"], cwd=clone, env=env,
                         capture_output=True, text=True, timeout=600)  # fmt: skip
    assert dry.returncode == 0, dry.stdout + dry.stderr
    assert "not found" not in dry.stdout + dry.stderr
    # demo.yaml: 4 planners on up to 12 scenes per dataset: 12 + 12 synthetic and the 4 real scenes
    assert "112 samples, 112 to run" in " ".join(dry.stdout.split()), dry.stdout
    imported = [p for p in (cache / "suites" / "ak-fuji--akfuji-1").iterdir() if p.is_dir()]
    assert {p.name for p in imported} == AK_FUJI_SCENES
    for folder in imported:
        source = json.loads((folder / "scene.json").read_text(encoding="utf-8"))["source"]
        assert source["dataset"] == "ak-fuji-rgbd" and source["license"] == "MIT (copyright 2022 GRAP-UdL-AT)"

    junit = tmp_path / "real_data.xml"
    inner = [*py, "-m", "pytest", "-m", "real_data", "-p", "no:cacheprovider", "-q", f"--junitxml={junit}",
             f"--basetemp={tmp_path / 'inner'}"]  # fmt: skip
    res = subprocess.run(inner, cwd=clone, env=env, capture_output=True, text=True, timeout=1200)
    assert res.returncode == 0, res.stdout[-4000:] + res.stderr[-4000:]
    suite = ET.parse(junit).getroot()
    suite = suite if suite.tag == "testsuite" else suite.find("testsuite")  # type: ignore[assignment]
    assert suite is not None
    counts = {k: int(suite.get(k, "0")) for k in ("tests", "failures", "errors", "skipped")}
    assert counts["tests"] >= MIN_REAL_DATA_TESTS and counts["failures"] == counts["errors"] == 0, counts
    assert counts["skipped"] == 0, counts
    ran = {case.get("classname", "") for case in suite.iter("testcase")}
    assert not any("test_clone" in name for name in ran)  # deselected inside the copy: no recursion
