"""What the one-row compatibility test compares (tests/test_one_row_compat.py): the demo config
(`configs/demo.yaml`, on its first 2 scenes per dataset, with one model on a loopback server)
run through `run_experiment`, and its samples' keys, their records (the fields that vary from run
to run left out) and the exact prompts each model sample was sent.

The fixture `tests/data/one_row_demo.json` was made once with the code of commit 080cf01 (just
before arm arrays), by running this file with that commit's package on the path:

    git -C . archive 080cf01 src | tar -x -C /tmp/base
    HARVESTBENCH_CACHE=/tmp/hb-base-cache PYTHONPATH=/tmp/base/src:tests \\
        .venv/bin/python tests/one_row_snapshot.py tests/data/one_row_demo.json

It uses only interfaces that existed then (load_config, run_experiment, the loopback server).
"""

from __future__ import annotations

import hashlib
import json
import os
import sys
import tempfile
from pathlib import Path
from typing import Any

from fake_providers import FakeProviderServer
from loopback import loopback_registry, plan_reply

LIMIT = 2
# fields that measure wall time or name a temporary folder: they differ between any two runs
VOLATILE = {"started_at", "finished_at", "latency_s", "solve_time_s", "proof_time_s", "time_to_first_plan_s",
            "scene_dir", "request_id", "seconds"}  # fmt: skip


def _stable(value: Any) -> Any:
    if isinstance(value, dict):
        return {k: _stable(v) for k, v in sorted(value.items()) if k not in VOLATILE}
    if isinstance(value, list):
        return [_stable(v) for v in value]
    if isinstance(value, float):
        return round(value, 9)
    return value


def snapshot(work: Path) -> dict[str, Any]:
    """Run the demo config (first LIMIT scenes of each dataset, one loopback model) in `work`."""
    from harvestbench.demo import DEMO_CONFIG
    from harvestbench.experiments.config import load_config
    from harvestbench.experiments.run import run_experiment
    from harvestbench.perception.config import PerceptionConfig

    # The detector pinned to the default of that commit (colour): issue #30 made the shape detector
    # the default since, a change of the Traditional row that is not the arrays' to answer for.
    cfg = load_config(DEMO_CONFIG).model_copy(
        update={"limit": LIMIT, "models": ["local-fake"], "perception": [PerceptionConfig(detector="color")]}
    )
    os.environ["HB_TEST_FAKE_KEY"] = "sk-test-one-row"
    with FakeProviderServer() as server:
        server.state.reply = plan_reply(cfg.arms[0])
        reg = loopback_registry(work, server.url)
        run_experiment(cfg, work / "run", ["local-fake"], reg, use_cache=False)
        prompts = sorted(
            hashlib.sha256(json.dumps(s.body.get("messages"), sort_keys=True).encode()).hexdigest()
            for s in server.state.seen
        )
    lines = (work / "run" / "records.jsonl").read_text(encoding="utf-8").splitlines()
    records = sorted((json.loads(line) for line in lines if line.strip()), key=lambda r: r["key"])
    return {
        "keys": [r["key"] for r in records],
        "records": [_stable(r) for r in records],
        "prompt_bodies_sha256": prompts,
    }


if __name__ == "__main__":
    with tempfile.TemporaryDirectory() as tmp:
        snap = snapshot(Path(tmp))
    Path(sys.argv[1]).write_text(json.dumps(snap, indent=1, sort_keys=True) + "\n", encoding="utf-8")
    print(f"{len(snap['keys'])} records, {len(snap['prompt_bodies_sha256'])} prompts -> {sys.argv[1]}")
