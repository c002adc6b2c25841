"""What the run tests share: a model reply that plans every arm, and a registry of one model on a
loopback server (its key read from HB_TEST_FAKE_KEY)."""

from __future__ import annotations

import json
from pathlib import Path


def plan_reply(arms: int) -> str:
    return json.dumps({"trajectory_steps_meters": {f"Arm_{k + 1}": [[-0.3 + 0.3 * k, 2.9, 0.0]] for k in range(arms)}})


def loopback_registry(tmp_path: Path, url: str) -> Path:
    reg = tmp_path / "models.yaml"
    reg.write_text(
        "models:\n  local-fake:\n    provider: openai-compatible\n    model_id: fake-model\n"
        f"    base_url: {url}/v1\n    api_key_env: HB_TEST_FAKE_KEY\n    concurrency: 1\n"
        "    params: {temperature: 0.0, max_output_tokens: 256}\n"
        "    price_per_mtok: {input: 1.0, output: 2.0, source: test, date: '2026-12-12'}\n"
    )
    return reg
