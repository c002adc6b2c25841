"""The work of one sample, the same for every executor: plan it, or turn a model's outcome into
a record. Scoring happens here and only here (docs/spec.md section 5 on the plan that is kept in the record)."""

from __future__ import annotations

import hashlib
import time
from typing import TYPE_CHECKING, Any

from harvestbench.data.samples import Sample
from harvestbench.records import Record, RobotParams

if TYPE_CHECKING:
    from harvestbench.methods import Planned, PlanOptions
    from harvestbench.metrics import SceneScore
    from harvestbench.plan import ParseResult
    from harvestbench.robot import RobotConfig
    from harvestbench.scene import Scene
    from harvestbench.vlm.query import Outcome
    from harvestbench.vlm.registry import ModelEntry
    from harvestbench.vlm.types import ModelRequest


def now() -> str:
    return time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime())


def metrics_record(score: SceneScore) -> dict[str, Any]:
    """docs/spec.md section 6 keys, the extended metrics, the per-fruit errors that aggregation needs, and the
    values of the metric table's computed metrics."""
    from harvestbench.metric_table import computed

    return {
        **score.to_record(),
        "lateral_errors_m": list(score.lateral_errors_m),
        "depth_errors_m": list(score.depth_errors_m),
        **computed(score),
    }


def score_parsed(scene: Scene, parsed: ParseResult, robot: RobotConfig) -> dict[str, Any]:
    from harvestbench.metrics import score_plan

    return metrics_record(score_plan(scene, parsed, robot))


def scored_fields(scene: Scene, parsed: ParseResult, robot: RobotConfig) -> dict[str, Any]:
    """A scored plan's record fields, computed once here: its metrics, parse status and failure
    breakdown (`harvestbench.failures`), which the report reads without the scene."""
    from harvestbench.failures import breakdown

    metrics = score_parsed(scene, parsed, robot)
    b = breakdown(scene, parsed.plan, robot)
    return {
        "metrics": metrics,
        "parse_status": metrics["parse_status"],
        "breakdown": {"fruit": list(b.fruit), "waypoints": [c for _, c in b.waypoints]},
    }


def lifted_metrics(scene: Scene, parsed: ParseResult, robot: RobotConfig) -> dict[str, Any] | None:
    """The plan's metrics with every waypoint lifted onto the depth image (None without depth)."""
    from harvestbench.vlm.waypoint_lift import lift_plan

    depth = scene.depth_m()
    if depth is None:
        return None
    from harvestbench.plan import ParseResult as PR

    radius = sum(f.diameter_m for f in scene.fruits) / (2 * len(scene.fruits))
    lifted = PR(lift_plan(parsed.plan, depth, scene.camera, radius), parsed.status, parsed.dropped_waypoints,
                parsed.dropped_arms)  # fmt: skip
    return score_parsed(scene, lifted, robot)


def planner_record(
    sample: Sample, scene: Scene, robot: RobotParams, opts: PlanOptions, planned: Planned | None = None
) -> Record:
    """Plan one scene with a planner of the table (or take `planned`, planned elsewhere) and score
    the plan."""
    from harvestbench.methods import planner_spec
    from harvestbench.plan import ParseResult

    started = now()
    t0 = time.perf_counter()
    rc = robot.config(sample.arms)
    planned = planned or planner_spec(sample.method).plan(scene, rc, opts)
    if planned.result.report.status == "unknown":  # no plan in the time: the run's fault, retried
        raise TimeoutError(f"{sample.method}: {planned.result.report.note}")
    plan = planned.result.plan
    return Record(
        key=sample.key,
        sample=sample,
        scene_dir=sample.scene_dir,
        status="done",
        robot=robot,
        plan=plan.to_json(),
        solver=planned.result.report.to_json(),
        **scored_fields(scene, ParseResult(plan, "ok"), rc),  # the planner's own plan, not re-parsed
        latency_s=time.perf_counter() - t0,
        cost_usd=0.0,
        started_at=started,
        finished_at=now(),
        **planned.extra,
    )


def outcome_record(
    sample: Sample,
    scene: Scene,
    entry: ModelEntry,
    outcome: Outcome,
    request: ModelRequest,
    robot: RobotParams,
    lift_depth: bool = False,
    started: str | None = None,
) -> Record:
    """The record of one model call (docs/spec.md section 8). A call that got a reply is `done`, whatever the
    reply says (one that does not parse is a model failure, counted in the parse-failure rate);
    one that got no usable reply is `error`, with no metrics, its kind and a one-line reason.
    With `lift_depth`, `metrics_depth_lifted` scores the same plan with depth-lifted waypoints."""
    from harvestbench.plan import parse_reply
    from harvestbench.vlm.prompt import TEMPLATE_VERSION

    u = outcome.usage
    cost = None if not u.known else entry.price_per_mtok.cost(u.input_tokens or 0, u.output_tokens or 0)
    common: dict[str, Any] = {
        "key": sample.key,
        "sample": sample,
        "scene_dir": sample.scene_dir,
        "robot": robot,
        "usage": u.to_json(),
        "latency_s": outcome.latency_s,
        "cost_usd": cost,
        "cached": outcome.cached,
        "attempts": outcome.attempts,
        "template_version": TEMPLATE_VERSION,
        "prompt_sha256": hashlib.sha256(request.text.encode()).hexdigest(),
        "image_sha256": [im.sha256 for im in request.images],
        "started_at": started,
        "finished_at": now(),
    }
    if outcome.reply is None:
        kind, reason = outcome.error_kind or "internal", _one_line(outcome.error or "no reply")
        return Record(**common, status="error", error_kind=kind, error=reason)
    rc = robot.config(sample.arms)
    parsed = parse_reply(outcome.reply.text, sample.arms)
    return Record(
        **common,
        status="done",
        reply=outcome.reply.text,
        plan=parsed.plan.to_json(),
        **scored_fields(scene, parsed, rc),
        metrics_depth_lifted=lifted_metrics(scene, parsed, rc) if lift_depth else None,
        finish_reason=outcome.reply.finish_reason,
        request_id=outcome.reply.request_id,
    )


def error_record(sample: Sample, exc: BaseException, started: str | None = None, kind: str | None = None) -> Record:
    """A sample that produced no output (an unreadable scene file, a fault of the harness): status
    `error`, no metrics, the kind and a one-line reason; resuming the run retries it."""
    from harvestbench.scene import SceneError

    if kind is None:
        timeout, unreadable = isinstance(exc, TimeoutError), isinstance(exc, SceneError | OSError)
        kind = "timeout" if timeout else "input" if unreadable else "internal"
    return Record(
        key=sample.key,
        sample=sample,
        scene_dir=sample.scene_dir,
        status="error",
        error_kind=kind,
        error=_one_line(f"{type(exc).__name__}: {exc}" if str(exc) else type(exc).__name__),
        started_at=started or now(),
        finished_at=now(),
    )


def _one_line(text: str) -> str:
    return " ".join(text.split())[:500]
