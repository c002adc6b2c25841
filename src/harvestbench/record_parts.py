"""The typed parts of a run record (docs/spec.md section 8): its metrics, plan, planner report,
usage, perception and failure breakdown. Each is a pydantic model of the fields the harness
writes; the parts that may carry more (a metric of the metric table computed by a user's entry, a
planner's own report fields, the keys a model put in its plan) keep those as JSON values, never
as arbitrary objects. A part is read by attribute, or by name (`part["name"]`, `part.get(name)`)
where a table names the field (the metric table's `parts`)."""

from __future__ import annotations

from typing import Any

from pydantic import BaseModel, ConfigDict, Field, JsonValue


class Part(BaseModel):
    """A record part: typed fields, plus JSON values under other names where the part allows them."""

    model_config = ConfigDict(extra="forbid", populate_by_name=True)

    # Fields live in the instance's __dict__, extras in __pydantic_extra__: plain dict lookups, as
    # the report reads a metric by name hundreds of thousands of times.
    def get(self, name: str, default: Any = None) -> Any:
        """The field or extra value `name` (`default` where the part has none)."""
        fields = self.__dict__
        if name in fields:
            return fields[name]
        return (self.__pydantic_extra__ or {}).get(name, default)

    def __getitem__(self, name: str) -> Any:
        fields = self.__dict__
        if name in fields:
            return fields[name]
        extra = self.__pydantic_extra__ or {}
        if name in extra:
            return extra[name]
        raise KeyError(name)

    def __contains__(self, name: object) -> bool:
        return isinstance(name, str) and (name in self.__dict__ or name in (self.__pydantic_extra__ or {}))

    def to_json(self) -> dict[str, JsonValue]:
        return self.model_dump(mode="json", by_alias=True)


class OpenPart(Part):
    """A part that also keeps JSON values under names it does not declare."""

    model_config = ConfigDict(extra="allow", populate_by_name=True)
    __pydantic_extra__: dict[str, JsonValue] = Field(init=False)


class FirstConflict(Part):
    time_s: float
    arms: list[int]
    gap_m: float


class SceneMetrics(OpenPart):
    """docs/spec.md section 6's keys, the extended metrics, the per-fruit errors aggregation
    pools, and (as extras) the values of the metric table's computed metrics."""

    scene: str
    parse_status: str
    n_gt: int
    n_pred: int
    detection_ratio: float
    harvested_ratio: dict[str, float]  # by delta, "1.0", "0.5", "0.25"
    order_violation: bool
    kinematic_collision: bool
    trajectory_distance_m: float
    makespan_s: float
    n_detected: int
    n_harvested: dict[str, int]
    lateral_error_m: float | None = None
    depth_error_m: float | None = None
    dropped_waypoints: int = 0
    dropped_arms: int = 0
    first_conflict: FirstConflict | None = None
    lateral_errors_m: list[float] = Field(default_factory=list)
    depth_errors_m: list[float] = Field(default_factory=list)


class PlanJSON(OpenPart):
    """The plan in the paper's schema (docs/spec.md section 4): what was scored. A model's plan
    keeps the other keys of its reply as extras."""

    workspace_metadata: dict[str, JsonValue] = Field(default_factory=dict)
    picking_order: dict[str, JsonValue] = Field(default_factory=dict)
    trajectory_steps_meters: dict[str, list[list[float]]] = Field(default_factory=dict)
    schedule: dict[str, list[float]] | None = None
    reasoning: JsonValue = None

    def arm_waypoints(self) -> list[list[list[float]]]:
        """Each arm's waypoints, in arm order (`Arm_1`, `Arm_2`, ...)."""
        arms = self.trajectory_steps_meters
        return [arms[k] for k in sorted(arms, key=lambda k: int("".join(c for c in k if c.isdigit()) or 0))]

    def to_json(self) -> dict[str, JsonValue]:
        out = self.model_dump(mode="json", by_alias=True)
        if self.schedule is None:
            out.pop("schedule")  # a plan without times has no `schedule` key
        return out


class PlannerReportJSON(OpenPart):
    """A planner's report (`planners.report.PlannerReport.to_json`); a planner's own fields are extras."""

    planner: str
    status: str
    makespan_s: float | None = None
    distance_m: float | None = None
    n_fruit: int | None = None
    n_picked: int | None = None
    objective_bound_makespan_s: float | None = None
    gap: float | None = None
    solve_time_s: float | None = None
    iterations: int | None = None
    note: str | None = None
    makespan_status: str | None = None
    distance_status: str | None = None
    proof_time_s: float | None = None
    bound_valid: bool | None = None
    stopped_by: str | None = None
    work_units: float | None = None


class UsageJSON(Part):
    """Token counts of one call; None is unknown (never 0)."""

    input_tokens: int | None = None
    output_tokens: int | None = None
    reasoning_tokens: int | None = None
    cached_tokens: int | None = None
    total_tokens: int | None = None


class PerceptionRecord(Part):
    """What the Traditional pipeline perceived (`perception.traditional.perception_record`)."""

    pipeline: dict[str, JsonValue]
    centers: list[list[float]]
    lifting: dict[str, JsonValue]
    accuracy: dict[str, JsonValue]
    center_errors_m: list[float] = Field(default_factory=list)
    labelled_region: dict[str, JsonValue] = Field(default_factory=dict)


class StoredBreakdown(Part):
    """The failure breakdown of the scored plan (`harvestbench.failures`), computed when it was
    scored: one category per ground-truth fruit (scene order) and per waypoint (plan order)."""

    fruit: list[str]
    waypoints: list[str]
