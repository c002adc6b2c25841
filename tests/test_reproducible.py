"""Same inputs, same numbers: one config run twice into fresh folders, each with its own empty
cache, gives the same records apart from the fields that measure time or say where this machine
read a file or which request a provider served (docs/spec.md, run records); `rescore` gives the
same metrics again; and the demo config gives the same metrics on every row while a CPU-bound
process competes for the cores (planner limits are work, not wall-clock, budgets)."""

from __future__ import annotations

import hashlib
import json
import os
import subprocess
import sys
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import Any

from fake_providers import FakeProviderServer
from harvestbench.environment import installed
from loopback import loopback_registry, plan_reply
from recs import read_records

ROOT = Path(__file__).resolve().parents[1]
# The record fields that differ between identical runs (docs/spec.md, "Fields that differ between
# identical runs"): wall-clock measurements, the provider's request id, and where this machine
# read the scene. Everything else must be equal.
TIME_FIELDS = ("latency_s", "started_at", "finished_at", "request_id", "scene_dir")
SOLVER_TIME_FIELDS = ("solve_time_s", "proof_time_s", "time_to_first_plan_s")
KEYS = ("OPENAI_API_KEY", "ANTHROPIC_API_KEY", "GEMINI_API_KEY", "GOOGLE_API_KEY", "HARVESTBENCH_QWEN_BASE_URL")


def comparable(record: dict[str, Any]) -> dict[str, Any]:
    """A record without the fields that measure time or name a request or a local path."""
    out = {k: v for k, v in record.items() if k not in TIME_FIELDS}
    if out.get("solver") is not None:
        out["solver"] = {k: v for k, v in out["solver"].items() if k not in SOLVER_TIME_FIELDS}
    if out.get("plan") is not None and out["plan"].get("solver") is not None:  # the plan's copy of it
        out["plan"] = {**out["plan"], "solver": {k: v for k, v in out["plan"]["solver"].items()
                                                 if k not in SOLVER_TIME_FIELDS}}  # fmt: skip
    return out


def _env(cache: Path) -> dict[str, str]:
    env = {k: v for k, v in os.environ.items() if k not in (*KEYS, "HARVESTBENCH_CACHE")}
    return env | {"HARVESTBENCH_CACHE": str(cache), "HB_TEST_FAKE_KEY": "sk-test-repro"}


def _hb(args: list[str], cwd: Path, cache: Path, timeout: float = 600) -> subprocess.CompletedProcess[str]:
    res = subprocess.run([sys.executable, "-m", "harvestbench.cli", *args], capture_output=True, text=True,
                         cwd=cwd, env=_env(cache), timeout=timeout)  # fmt: skip
    assert res.returncode == 0, res.stdout + res.stderr
    return res


@contextmanager
def busy_cores(n: int) -> Iterator[None]:
    """n CPU-bound processes beside the test (a loaded machine), stopped afterwards."""
    procs = [subprocess.Popen([sys.executable, "-c", "while True: pass"]) for _ in range(n)]
    try:
        yield
    finally:
        for p in procs:
            p.kill()
            p.wait()


def test_the_named_time_fields_are_the_planner_reports_own() -> None:
    from harvestbench.planners.report import TIME_FIELDS as REPORT_TIME_FIELDS

    assert set(REPORT_TIME_FIELDS) == set(SOLVER_TIME_FIELDS), "name a new time field in docs/spec.md and here"


def _by_key(run_dir: Path) -> dict[str, dict[str, Any]]:
    return {r["key"]: r for r in read_records(run_dir)}


def test_a_config_run_twice_gives_identical_records_and_rescore_reproduces_them(tmp_path: Path) -> None:
    cfg = {
        "name": "repro",
        "datasets": ["synthetic-apple", "ak-fuji"],
        "limit": 2,
        "planners": ["optimal", "traditional", "zone", "greedy"],
        "models": ["local-fake"],
        "variants": ["V1"],
        "arms": [3],
        "time_limit_s": 2.0,
    }
    (tmp_path / "cfg.yaml").write_text(json.dumps(cfg))
    runs = []
    for name in ("a", "b"):
        with FakeProviderServer() as server:
            server.state.reply = plan_reply(3)
            (tmp_path / name).mkdir()
            reg = loopback_registry(tmp_path / name, server.url)
            _hb(["run", str(tmp_path / "cfg.yaml"), "--out", str(tmp_path / name / "run"), "--registry", str(reg)],
                tmp_path / name, tmp_path / name / "cache")  # fmt: skip
            assert server.state.calls == 4  # every model sample called once, nothing from a cache
        runs.append(_by_key(tmp_path / name / "run"))
    a, b = runs
    assert set(a) == set(b) and len(a) == 5 * 4
    assert all(r["status"] == "done" for r in a.values())
    for key in a:
        assert comparable(a[key]) == comparable(b[key]), f"{a[key]['sample']} differs between identical runs"
    optimal = [r for r in a.values() if r["sample"]["method"] == "optimal" and r["sample"]["dataset"] != "ak-fuji"]
    assert optimal and all(r["solver"]["makespan_status"] == "optimal" for r in optimal), "the limit lets it prove"
    assert {r["scene_dir"] for r in a.values()}.isdisjoint({r["scene_dir"] for r in b.values()}), "two caches"

    # rescore reproduces every metric exactly
    run_a = tmp_path / "a" / "run"
    res = _hb(["rescore", str(run_a)], tmp_path / "a", tmp_path / "a" / "cache")
    assert "0 changed" in res.stdout + res.stderr
    again = _by_key(run_a)
    assert {k: (r["metrics"], r["metrics_depth_lifted"]) for k, r in again.items()} == {
        k: (r["metrics"], r["metrics_depth_lifted"]) for k, r in a.items()
    }

    # the run says what it ran on: the lock's hash, every installed distribution, git state
    prov = json.loads((run_a / "provenance.json").read_text())
    lock = prov["lock"]
    assert lock["sha256"] == hashlib.sha256((ROOT / lock["file"]).read_bytes()).hexdigest()
    assert lock["matches"] is True and lock["differences"] == []
    assert prov["dependencies"] == installed()
    assert prov["git_dirty"] in (True, False, None) and prov["python"] and prov["python_build"]
    html = (run_a / "report.html").read_text()
    assert lock["sha256"] in html and f"Installed distributions ({len(installed())})" in html
    line = json.loads((run_a / "invocations.jsonl").read_text().splitlines()[0])
    assert line["lock_sha256"] == lock["sha256"] and line["lock_matches"] is True


def test_the_demo_config_twice_on_a_loaded_machine_gives_identical_metrics(tmp_path: Path) -> None:
    """The demo's own config and rows (two scenes of each dataset, the four planners, no key
    set), run twice into fresh folders and caches while a CPU-bound process competes for the
    cores. The report is left out: it is built from these records alone (tests/test_runner.py)."""
    metrics = []
    with busy_cores(1):
        for name in ("a", "b"):
            (tmp_path / name).mkdir()
            run_dir = tmp_path / name / "demo"
            _hb(["run", "demo", "--limit", "2", "--no-report", "--out", str(run_dir)], tmp_path / name,
                tmp_path / name / "cache")  # fmt: skip
            metrics.append({k: comparable(r) for k, r in _by_key(run_dir).items()})
    a, b = metrics
    assert len(a) == 4 * (2 + 2 + 2) and set(a) == set(b)
    assert {r["sample"]["method"] for r in a.values()} == {"optimal", "traditional", "zone", "greedy"}
    for key in a:
        assert a[key] == b[key], f"{a[key]['sample']} differs between two demo runs"
