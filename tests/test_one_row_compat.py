"""With one row, arm arrays change nothing: the demo config's records, sample keys and prompts are
those of the code just before arm arrays (commit 080cf01; the fixture and how it was made:
tests/one_row_snapshot.py)."""

import json
from pathlib import Path

from one_row_snapshot import snapshot

FIXTURE = Path(__file__).parent / "data" / "one_row_demo.json"


def _without_later_fields(rec: dict) -> dict:
    """The record less what issues after the fixture added on purpose (#28: the sample's response
    format, `free` or `-`, in the record though not in the key; #30: the Traditional row's recall by
    visible-fraction class), so that only the arrays' change is compared."""
    assert rec["sample"].pop("response_format") == ("free" if rec["sample"]["kind"] == "model" else "-")
    perception = rec.get("perception")
    if perception and isinstance(perception.get("accuracy"), dict):
        accuracy = {k: v for k, v in perception["accuracy"].items() if k != "recall_by_visibility"}
        rec = {**rec, "perception": {**perception, "accuracy": accuracy}}
    return rec


def test_one_row_demo_records_keys_and_prompts_equal_the_code_before_arrays(tmp_path: Path) -> None:
    before = json.loads(FIXTURE.read_text(encoding="utf-8"))
    now = snapshot(tmp_path)
    assert {r["sample"]["method"] for r in before["records"]} == {
        "optimal",
        "traditional",
        "zone",
        "greedy",
        "local-fake",
    }
    assert now["keys"] == before["keys"]
    assert now["prompt_bodies_sha256"] == before["prompt_bodies_sha256"]
    for old, new in zip(before["records"], map(_without_later_fields, now["records"]), strict=True):
        assert new == old, (old["sample"], sorted(k for k in old if old[k] != new.get(k)))
    assert all("rows" not in r["sample"] and "reach_violation" not in r["metrics"] for r in now["records"])
