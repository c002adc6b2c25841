"""The package works installed, not only as a checkout: configs are package data, the demo runs
from an empty folder, and `import harvestbench` gives the documented API."""

from __future__ import annotations

import os
import subprocess
import sys
import sysconfig
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def test_non_editable_install_runs_the_demo_from_an_empty_folder(tmp_path: Path) -> None:
    venv = tmp_path / "venv"
    subprocess.run([sys.executable, "-m", "venv", "--without-pip", str(venv)], check=True)
    py = venv / "bin" / "python"
    site = Path(subprocess.run([str(py), "-c", "import sysconfig; print(sysconfig.get_paths()['purelib'])"],
                               capture_output=True, text=True, check=True).stdout.strip())  # fmt: skip
    # The dependencies come from the test environment (no network); harvestbench itself is
    # installed fresh, non-editable, from a wheel built from this checkout.
    (site / "deps.pth").write_text(sysconfig.get_paths()["purelib"] + "\n")
    wheels = tmp_path / "wheels"
    subprocess.run(
        [sys.executable, "-m", "pip", "wheel", "--no-deps", "--no-build-isolation", "-q", "-w", str(wheels), str(ROOT)],
        check=True,
        timeout=300,
    )
    wheel = next(wheels.glob("harvestbench-*.whl"))
    subprocess.run([sys.executable, "-m", "pip", "install", "-q", "--no-deps", "--target", str(site), str(wheel)],
                   check=True, timeout=300)  # fmt: skip
    empty = tmp_path / "empty"
    empty.mkdir()
    env = {k: v for k, v in os.environ.items() if k not in ("PYTHONPATH", "HARVESTBENCH_AK_FUJI")}
    env["HARVESTBENCH_CACHE"] = str(tmp_path / "cache")
    probe = "import harvestbench; print(harvestbench.__file__, harvestbench.__version__)"
    where = subprocess.run([str(py), "-c", probe], capture_output=True, text=True, cwd=empty, env=env,
                           check=True).stdout  # fmt: skip
    assert where.startswith(str(site)) and "0+unknown" not in where  # the installed copy, not the checkout
    exe = [str(py), "-m", "harvestbench.cli"]
    res = subprocess.run([*exe, "demo", "--scenes", "1"], capture_output=True, text=True, cwd=empty, env=env,
                         timeout=600)  # fmt: skip
    assert res.returncode == 0, res.stdout + res.stderr
    report = empty / "runs" / "demo" / "report.html"
    assert report.stat().st_size > 20_000 and "Optimal planner" in report.read_text()
    res = subprocess.run([*exe, "run", "qualitative", "--dry-run"], capture_output=True, text=True, cwd=empty, env=env)
    assert res.returncode == 0 and "planner  optimal" in res.stdout, res.stdout + res.stderr


def test_public_api() -> None:
    import harvestbench

    assert set(harvestbench.__all__) >= {"load_scene", "score_reply", "parse_reply", "RobotConfig", "__version__"}
    for name in harvestbench.__all__:
        assert getattr(harvestbench, name) is not None, name
    parsed = harvestbench.parse_reply('{"trajectory_steps_meters": {"Arm_1": [[0, 3, 0]]}}', 2)
    assert parsed.status == "ok"
