"""`harvestbench rescore`: every saved reply or plan parsed and scored again with the current
parser and scorer and the robot parameters of its record, offline, with its failure breakdown;
records of older schema versions are rewritten as the current one. The one place that re-parses
what a run stored."""

from __future__ import annotations

from pathlib import Path

from harvestbench.records import Record, read_records, rewrite_records
from harvestbench.scene import Scene, load_scene


def rescore_run(run_dir: Path) -> tuple[int, int]:
    """(records, records changed). Error records have no output and are kept as they are."""
    from harvestbench.experiments.work import lifted_metrics, scored_fields
    from harvestbench.plan import parse_reply, plan_from_object

    records = read_records(run_dir)
    scenes: dict[str, Scene] = {}
    before = [r.to_json() for r in records]
    out: list[Record] = []
    for rec in records:
        if rec.status != "done" or rec.scene_dir is None:
            out.append(rec)
            continue
        scene = scenes.setdefault(rec.scene_dir, load_scene(rec.scene_dir))
        robot = rec.robot_config()
        arms = rec.sample.arms
        if rec.sample.kind == "model":  # the reply is the output; the parser may have changed
            parsed = parse_reply(rec.reply or "", arms)
        else:
            parsed = plan_from_object(rec.plan.to_json() if rec.plan else {}, arms)
        update = {**scored_fields(scene, parsed, robot), "plan": parsed.plan.to_json()}
        if rec.metrics_depth_lifted is not None:
            update["metrics_depth_lifted"] = lifted_metrics(scene, parsed, robot)
        if rec.sample.kind == "planner":
            update.pop("plan")  # a planner's plan is its output as it was (schedule included)
        out.append(Record.model_validate({**rec.to_json(), **update}))
    rewrite_records(run_dir, out)
    return len(out), sum(a != b.to_json() for a, b in zip(before, out, strict=True))
