"""The environment is the lock: `make test` runs this suite in exactly the locked versions, and
`harvestbench env` / `provenance.json` say what ran (every distribution, the lock's hash)."""

from __future__ import annotations

import hashlib
import importlib
import json
import os
import platform
import sys
from importlib import metadata
from pathlib import Path

from packaging.requirements import Requirement
from typer.testing import CliRunner

from harvestbench.cli import app
from harvestbench.environment import differences, installed, lock_state, normalise, read_lock

ROOT = Path(__file__).resolve().parents[1]
runner = CliRunner()


def test_installed_set_is_the_lock() -> None:
    """`make test` sets HARVESTBENCH_LOCK to the lock it installed from; every locked
    distribution must be installed at its version and nothing else (but pip and the project)."""
    lock = ROOT / os.environ.get("HARVESTBENCH_LOCK", "requirements/test.txt")
    diff = differences(read_lock(lock), installed())
    assert not diff, f"the test environment is not {lock.name}:\n" + "\n".join(diff)


def test_lock_pins_every_requirement_of_the_project_exactly() -> None:
    """Each lock pins one exact version of each name; the test lock holds the core lock at the
    same versions, plus the tools (ruff, mypy, pytest, hypothesis, stubs) and the extras."""
    test, core = read_lock(ROOT / "requirements/test.txt"), read_lock(ROOT / "requirements/core.txt")
    assert all(test[name] == version for name, version in core.items()), "core and test locks disagree"
    for tool in ("ruff", "mypy", "pytest", "pytest-xdist", "hypothesis", "types-pyyaml", "ray", "transformers"):
        assert tool in test and tool not in core, tool
    assert test["torch"].startswith("2.13.0"), "torch is locked at the CPU build on this disk"
    requires = metadata.requires("harvestbench") or []
    names = {normalise(Requirement(r).name) for r in requires}
    assert names <= set(test), f"not locked: {sorted(names - set(test))}"


def test_vendored_copies_on_the_path_are_not_installed_distributions() -> None:
    importlib.import_module("ray")  # puts ray/thirdparty_files (psutil, colorama) on sys.path
    assert any(p.endswith("thirdparty_files") for p in sys.path)
    have = installed()
    assert "ray" in have and "psutil" not in have and "colorama" not in have
    assert not differences(read_lock(ROOT / "requirements/test.txt"), have)


def test_differences_name_each_kind_of_mismatch() -> None:
    lock = {"numpy": "2.4.6", "scipy": "1.16.0", "ortools": "9.15.6755"}
    have = {"numpy": "2.4.6", "scipy": "1.17.1", "extra-pkg": "0.1", "pip": "26.3.1", "harvestbench": "0.1.0"}
    assert differences(lock, have) == [
        "extra-pkg: installed 0.1, not in the lock",
        "ortools: locked 9.15.6755, not installed",
        "scipy: installed 1.17.1, locked 1.16.0",
    ]
    assert differences(lock, {**lock, "pip": "1"}) == []
    assert normalise("Google_GenAI") == normalise("google.genai") == "google-genai"


def test_env_command_reports_the_lock_hash_and_every_distribution() -> None:
    res = runner.invoke(app, ["env", "--json"])
    assert res.exit_code == 0, res.output
    env = json.loads(res.output)
    lock_file = ROOT / env["lock"]["file"]
    assert env["lock"]["sha256"] == hashlib.sha256(lock_file.read_bytes()).hexdigest()
    assert env["lock"]["matches"] is (not env["lock"]["differences"])
    assert env["distributions"] == installed() and env["distributions"]["ortools"] == metadata.version("ortools")
    assert env["python"]["version"] == platform.python_version()
    assert env["git"]["revision"] is None or len(env["git"]["revision"]) == 40
    text = runner.invoke(app, ["env"]).output
    assert env["lock"]["sha256"] in text and f"ortools=={metadata.version('ortools')}" in text


def test_lock_state_finds_the_differences_of_a_changed_environment() -> None:
    have = installed()
    state = lock_state({**have, "numpy": "0.0.1"})
    assert state is not None and not state.matches
    assert any(d.startswith("numpy: installed 0.0.1") for d in state.differences)
