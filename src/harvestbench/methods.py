"""The planner table: every method that needs no model, by name, with its label and its stages:
an optional perceive stage (what it sees of the scene's image) and the plan stage. Run configs,
`harvestbench plan`, the tables and the report read it; every executor runs any entry the same
way (`experiments/work.py`); adding a planner is one `register_planner` call (here for the
built-in ones, anywhere for a user's; docs/extending.md)."""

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


@dataclass(frozen=True)
class Perceived:
    """What a perceive stage found in a scene: the fruit centres to plan (camera frame, metres)
    and the fields the sample's record keeps of it. Small and picklable: it may cross processes."""

    centers: list[tuple[float, float, float]]
    extra: dict[str, Any] = field(default_factory=dict)


@dataclass(frozen=True)
class Seen:
    """A scene and what the perceive stage found in it: the plan stage's input after a perceive stage."""

    scene: Scene
    perceived: Perceived


PerceiveFn = Callable[["Scene", PlanOptions], Perceived]
PlanFn = Callable[[Any, "RobotConfig", PlanOptions], Planned]  # first argument: the Scene, or a `Seen`


@dataclass(frozen=True)
class PlannerSpec:
    """A planner: with no `perceive` stage it plans the labelled fruit (`plan(scene, robot, opts)`);
    with one, `plan(Seen(scene, perceive(scene, opts)), robot, opts)` plans what was perceived.
    `perceive_gpus`: the GPUs a perceive stage's worker asks for where the cluster has GPUs (Ray)."""

    label: str  # the row name in tables and the report
    plan: PlanFn
    perceive: PerceiveFn | None = None
    perceive_gpus: float = 0.0

    @property
    def ground_truth(self) -> bool:
        """Whether it plans the labelled fruit (else what it perceives from the image)."""
        return self.perceive is None


def _instance_planner(name: str) -> PlanFn:
    """The plan function of an instance planner of `planners.INSTANCE_PLANNERS` (by name, looked up
    when it plans)."""

    def plan(scene: Scene, robot: RobotConfig, opts: PlanOptions) -> Planned:
        from harvestbench.planners import Instance, run_planner

        inst = Instance.from_scene(scene, robot)
        return Planned(run_planner(name, inst, opts.time_limit_s, opts.threads, wall_limit_s=opts.wall_limit_s))

    return plan


def on_instance(fn: Callable[[Instance, PlanOptions], PlannerResult]) -> PlanFn:
    """A plan function from one that plans the scene's ground-truth `planners.Instance`; an arm
    array's rows each get their own one-row instance and an equal share of the budget
    (`planners.arrays`, docs/spec.md section 3.1)."""

    def plan(scene: Scene, robot: RobotConfig, opts: PlanOptions) -> Planned:
        import dataclasses

        from harvestbench.planners import Instance
        from harvestbench.planners.arrays import plan_array

        inst = Instance.from_scene(scene, robot)
        if robot.rows == 1:
            return Planned(fn(inst, opts))

        def row(sub: Instance, budget: float, wall: float | None) -> PlannerResult:
            return fn(sub, dataclasses.replace(opts, time_limit_s=budget, wall_limit_s=wall))

        return Planned(plan_array(inst, row, opts.time_limit_s, opts.wall_limit_s))

    return plan


def _traditional_perceive(scene: Scene, opts: PlanOptions) -> Perceived:
    """The Traditional pipeline's perception (`opts.perception`, the run's pipeline): detect -> segment -> lift."""
    from harvestbench.perception.traditional import perceive_scene, perception_record

    result = perceive_scene(scene, opts.perception)
    centers = [(float(c[0]), float(c[1]), float(c[2])) for c in result.centers]
    return Perceived(centers, {"perception": perception_record(opts.perception, result, scene)})


def _traditional_plan(seen: Seen, robot: RobotConfig, opts: PlanOptions) -> Planned:
    """The optimal planner on the perceived centres, on the scene's workspace."""
    from harvestbench.perception.traditional import plan_perceived

    result = plan_perceived(seen.scene, robot, seen.perceived.centers, opts.time_limit_s, opts.threads,
                            wall_limit_s=opts.wall_limit_s)  # fmt: skip
    return Planned(result, dict(seen.perceived.extra))


PLANNERS: Table[PlannerSpec] = Table("planner")


def register_planner(name: str, spec: PlannerSpec, *, replace: bool = False) -> PlannerSpec:
    """Add a planner to the planner table: run configs (`planners: [name]`), `harvestbench plan`,
    the tables, the figures and the report pick it up by name. A name taken is an error unless `replace`."""
    return PLANNERS.register(name, spec, replace=replace)


register_planner("optimal", PlannerSpec("Optimal planner", _instance_planner("optimal")))
register_planner(
    "traditional", PlannerSpec("Traditional pipeline", _traditional_plan, _traditional_perceive, perceive_gpus=1.0)
)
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
