"""Run records as plain JSON objects, for assertions (the files' own shape)."""

from __future__ import annotations

from pathlib import Path
from typing import Any

from harvestbench import records


def read_records(run_dir: Path) -> list[dict[str, Any]]:
    return [r.to_json() for r in records.read_records(run_dir)]
