"""What `make demo` runs: every planner that needs no key, on subsets of the synthetic suites."""

from __future__ import annotations

import json
from pathlib import Path

from rich.console import Console
from rich.progress import BarColumn, MofNCompleteColumn, Progress, TaskID, TextColumn, TimeElapsedColumn

from harvestbench.data.suites import SUITES, ensure_suite
from harvestbench.metrics import aggregate, score_plan
from harvestbench.planners import Instance, run_planner
from harvestbench.report.tables import Row, markdown_table, rich_table
from harvestbench.robot import RobotConfig
from harvestbench.scene import load_scene

# (row label, planner name); the optimal planner plans on ground-truth positions.
DEMO_PLANNERS = (
    ("Optimal planner (GT)", "optimal"),
    ("Greedy baseline (GT)", "greedy"),
    ("Zone baseline (GT)", "zone"),
    ("X-zones bottom-up (GT)", "xzone-bottom-up"),
)


def run_demo(n_scenes: int, arms: int, out: Path, time_limit_s: float = 2.0) -> list[Row]:
    console = Console()
    console.width = max(console.width, 172)
    robot = RobotConfig.uniform(arms)
    out.mkdir(parents=True, exist_ok=True)
    rows: list[Row] = []
    columns = (TextColumn("{task.description}"), BarColumn(), MofNCompleteColumn(), TimeElapsedColumn())
    with Progress(*columns, console=console, transient=True) as progress:
        paths = {}
        for name in SUITES:
            task = progress.add_task(f"scenes of {name}", total=n_scenes)

            def advance(done: int, total: int, t: TaskID = task) -> None:
                progress.update(t, completed=done)

            paths[name] = ensure_suite(name, n_scenes, advance)
        total = len(DEMO_PLANNERS) * sum(len(v) for v in paths.values())
        task = progress.add_task("planning and scoring", total=total)
        with (out / "scores.jsonl").open("w", encoding="utf-8") as fh:
            for label, planner in DEMO_PLANNERS:
                for name, folders in paths.items():
                    scores = []
                    for folder in folders:
                        scene = load_scene(folder)
                        result = run_planner(planner, Instance.from_scene(scene, robot), time_limit_s)
                        s = score_plan(scene, result.plan, robot)
                        scores.append(s)
                        record = {
                            "method": label,
                            "planner": planner,
                            "dataset": name,
                            "scene": scene.id,
                            "arms": arms,
                            "plan": result.plan.to_json(),
                            "solver": result.report.to_json(),
                            "metrics": s.to_record(),
                        }
                        fh.write(json.dumps(record) + "\n")
                        progress.advance(task)
                    rows.append(Row(label, name, aggregate(scores)))
    console.print(rich_table(rows, title=f"HarvestBench demo: {arms} arms, {n_scenes} scenes per suite"))
    (out / "table.md").write_text(markdown_table(rows), encoding="utf-8")
    console.print(f"scores: {out / 'scores.jsonl'}   table: {out / 'table.md'}")
    return rows
