"""The report's up-to-date stamp: `.report-stamp.json` beside report.html, written in the same
staged commit (after report.html), naming what the report was built from: the records file's
size and SHA-256 (and the provider-batch ledger's, where the run has one: a report built while
batches were in flight is stale once they are polled or collected), the package version, the
prompt template version, the report's own inputs (its grouping and figures, the models the last
invocation skipped) and every file it wrote. A rerun
that ran nothing compares it (`stamp_matches`) and leaves an up-to-date report as it is."""

from __future__ import annotations

import hashlib
import json
from collections.abc import Sequence
from pathlib import Path
from typing import Any

from harvestbench.records import RECORDS

STAMP = ".report-stamp.json"
STAMP_SCHEMA = "harvestbench.report-stamp/1"


def _file_digest(path: Path) -> tuple[int, str]:
    h = hashlib.sha256()
    size = 0
    with path.open("rb") as fh:
        while chunk := fh.read(1 << 20):
            size += len(chunk)
            h.update(chunk)
    return size, h.hexdigest()


def stamp_inputs(run_dir: Path, by: Sequence[str], figs: Sequence[str]) -> dict[str, Any]:
    """What a report of `run_dir` is built from, as the stamp records it."""
    from harvestbench import __version__
    from harvestbench.run_folder import RunDir
    from harvestbench.vlm.batches.ledger import BATCHES
    from harvestbench.vlm.prompt import TEMPLATE_VERSION

    size, sha = _file_digest(run_dir / RECORDS)
    calls = RunDir(run_dir).invocations()
    skipped = [list(s) for s in calls[-1].skipped] if calls else []
    ledger = run_dir / BATCHES  # only where the run has one, so that other runs' stamps stay valid
    batches = {"batches_sha256": _file_digest(ledger)[1]} if ledger.is_file() else {}
    return {
        **batches,
        "schema": STAMP_SCHEMA,
        "records_size": size,
        "records_sha256": sha,
        "version": __version__,
        "template_version": TEMPLATE_VERSION,
        "group_by": list(by),
        "figures": list(figs),
        "skipped": skipped,
    }


def stamp_text(inputs: dict[str, Any], outputs: Sequence[str]) -> str:
    """The stamp of a report built from `inputs` that wrote `outputs` (paths relative to the run)."""
    return json.dumps({**inputs, "outputs": sorted(outputs)}, indent=1, sort_keys=True) + "\n"


def stamp_matches(run_dir: Path, by: Sequence[str], figs: Sequence[str]) -> bool:
    """Whether the report in `run_dir` was built from exactly these inputs and every file it
    wrote is still there (an absent, unreadable or older stamp: no)."""
    try:
        stamp = json.loads((run_dir / STAMP).read_text(encoding="utf-8"))
        outputs = stamp.pop("outputs")
        if not isinstance(outputs, list) or not all(isinstance(p, str) for p in outputs):
            return False
        if stamp.get("records_size") != (run_dir / RECORDS).stat().st_size:  # cheap first
            return False
        if stamp != stamp_inputs(run_dir, by, figs):
            return False
    except (OSError, ValueError, KeyError, AttributeError):
        return False
    return "report.html" in outputs and all((run_dir / p).is_file() for p in outputs)
