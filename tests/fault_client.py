"""The test side of tests/fault_server.py: start it in its own process, read its call log,
switch its mode; `fault_server` (a fixture in conftest.py) gives one per test. Also the run
config and the one-scene dataset both fault suites run on."""

from __future__ import annotations

import json
import shutil
import subprocess
import sys
import time
import urllib.request
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import yaml

HERE = Path(__file__).resolve().parent


class FaultServer:
    def __init__(self, tmp: Path) -> None:
        port_file = tmp / "port"
        self.proc = subprocess.Popen([sys.executable, str(HERE / "fault_server.py"), str(port_file)])
        deadline = time.monotonic() + 20
        while not port_file.exists():
            assert time.monotonic() < deadline and self.proc.poll() is None, "fault server did not start"
            time.sleep(0.05)
        self.url = f"http://127.0.0.1:{port_file.read_text()}"

    def calls(self) -> list[dict[str, Any]]:
        with urllib.request.urlopen(self.url + "/calls", timeout=10) as resp:
            calls: list[dict[str, Any]] = json.loads(resp.read())["calls"]
        return calls

    def set_mode(self, mode: str) -> None:
        req = urllib.request.Request(self.url + "/control", data=json.dumps({"mode": mode}).encode(), method="POST")
        urllib.request.urlopen(req, timeout=10).close()

    def stop(self) -> None:
        self.proc.kill()
        self.proc.wait()


def running(tmp: Path) -> Iterator[FaultServer]:
    srv = FaultServer(tmp)
    try:
        yield srv
    finally:
        srv.stop()


def one_scene(tmp: Path, synth_dir: Path) -> Path:
    data = tmp / "data"
    shutil.copytree(synth_dir / "apple-1", data / "apple-1")
    return data


def fault_config(tmp: Path, data: Path, models: list[str], file: str = "faults.yaml", **extra: Any) -> Path:
    """A run config over `data` with `models`, no planners, short retries; `extra` adds or overrides keys."""
    cfg = {
        "name": "faults",
        "datasets": [str(data)],
        "planners": [],
        "models": models,
        "arms": [2],
        "timeout_s": 5.0,  # generous for a loaded machine; the hang and the trickle take 30 s and 60 s
        "max_attempts": 2,
        "retry_base_s": 0.05,
        "concurrency": 4,
        "figures": [],
        **extra,
    }
    path = tmp / file
    path.write_text(yaml.safe_dump(cfg))
    return path
