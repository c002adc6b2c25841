"""The planner table: every method that needs no model, by name, with its label and how it plans
a scene. Run configs, `harvestbench plan`, the tables and the report read it; adding a planner
is one `register_planner` call (here for the built-in ones, anywhere for a user's; docs/extending.md)."""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any

from harvestbench.table import Table

if TYPE_CHECKING:
    from harvestbench.planners import Instance, PlannerResult
    from harvestbench.robot import RobotConfig
    from harvestbench.scene import Scene


@dataclass(frozen=True)
class PlanOptions:
    """A planning call's limits: `time_limit_s` the deterministic work budget (units of about a
    second of one core, `harvestbench.planners.budget`), `threads` the CP-SAT workers, and
    `wall_limit_s` the wall-clock safety stop (None: 10 times the budget, in seconds)."""

    time_limit_s: float = 10.0
    threads: int = 1
    perception: Any = None  # the Traditional pipeline's PerceptionConfig (None: the default)
    wall_limit_s: float | None = None


@dataclass
class Planned:
    """A planner's result and what else its record keeps (e.g. the perceived fruit)."""

    result: PlannerResult
    extra: dict[str, Any] = field(default_factory=dict)


PlanFn = Callable[["Scene", "RobotConfig", PlanOptions], Planned]


@dataclass(frozen=True)
class PlannerSpec:
    label: str  # the row name in tables and the report
    plan: PlanFn


def _instance_planner(name: str) -> PlanFn:
    """The plan function of an instance planner of `planners.INSTANCE_PLANNERS` (by name, looked up
    when it plans)."""

    def plan(scene: Scene, robot: RobotConfig, opts: PlanOptions) -> Planned:
        from harvestbench.planners import Instance, run_planner

        inst = Instance.from_scene(scene, robot)
        return Planned(run_planner(name, inst, opts.time_limit_s, opts.threads, wall_limit_s=opts.wall_limit_s))

    return plan


def on_instance(fn: Callable[[Instance, PlanOptions], PlannerResult]) -> PlanFn:
    """A plan function from one that plans the scene's ground-truth `planners.Instance`."""

    def plan(scene: Scene, robot: RobotConfig, opts: PlanOptions) -> Planned:
        from harvestbench.planners import Instance

        return Planned(fn(Instance.from_scene(scene, robot), opts))

    return plan


def _traditional(scene: Scene, robot: RobotConfig, opts: PlanOptions) -> Planned:
    from harvestbench.perception.traditional import perception_record, plan_traditional

    result, perceived = plan_traditional(
        scene, robot, opts.time_limit_s, opts.perception, threads=opts.threads, wall_limit_s=opts.wall_limit_s
    )
    return Planned(result, {"perception": perception_record(opts.perception, perceived, scene)})


PLANNERS: Table[PlannerSpec] = Table("planner")


def register_planner(name: str, spec: PlannerSpec, *, replace: bool = False) -> PlannerSpec:
    """Add a planner to the planner table: run configs (`planners: [name]`), `harvestbench plan`,
    the tables, the figures and the report pick it up by name. A name taken is an error unless `replace`."""
    return PLANNERS.register(name, spec, replace=replace)


register_planner("optimal", PlannerSpec("Optimal planner", _instance_planner("optimal")))
register_planner("traditional", PlannerSpec("Traditional pipeline", _traditional))
register_planner("zone", PlannerSpec("Zone baseline", _instance_planner("zone")))
register_planner("greedy", PlannerSpec("Greedy baseline", _instance_planner("greedy")))
register_planner("xzone-bottom-up", PlannerSpec("X-zones bottom-up", _instance_planner("xzone-bottom-up")))


def planner_spec(method: str) -> PlannerSpec:
    """The table entry of a planner sample's method (`traditional:<pipeline>` is `traditional`)."""
    return PLANNERS[method.partition(":")[0]]


def planner_label(name: str) -> str:
    """The row label of a planner (a model's row is its name)."""
    spec = PLANNERS.get(name.partition(":")[0])
    return spec.label if spec is not None else name
