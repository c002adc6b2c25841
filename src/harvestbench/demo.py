"""What `make demo` runs: every planner that needs no key, on subsets of the synthetic suites."""

from __future__ import annotations

import json
from pathlib import Path

from rich.console import Console
from rich.progress import Progress, TaskID

from harvestbench.data.suites import SUITES, ensure_suite
from harvestbench.metrics import aggregate, score_plan
from harvestbench.planners.xzone import xzone_bottom_up
from harvestbench.report.tables import Row, markdown_table, rich_table
from harvestbench.robot import RobotConfig
from harvestbench.scene import load_scene

PLANNERS = {"xzone-bottom-up": xzone_bottom_up}


def run_demo(n_scenes: int, arms: int, out: Path) -> list[Row]:
    console = Console()
    console.width = max(console.width, 172)
    robot = RobotConfig.uniform(arms)
    out.mkdir(parents=True, exist_ok=True)
    rows: list[Row] = []
    with Progress(console=console, transient=True) as progress:
        paths = {}
        for name in SUITES:
            task = progress.add_task(f"scenes of {name}", total=n_scenes)

            def advance(done: int, total: int, t: TaskID = task) -> None:
                progress.update(t, completed=done)

            paths[name] = ensure_suite(name, n_scenes, advance)
        with (out / "scores.jsonl").open("w", encoding="utf-8") as fh:
            for method, planner in PLANNERS.items():
                for name, folders in paths.items():
                    scores = []
                    for folder in folders:
                        scene = load_scene(folder)
                        plan = planner(scene.centers, scene.workspace(robot.padding_m), robot)
                        s = score_plan(scene, plan, robot)
                        scores.append(s)
                        fh.write(
                            json.dumps(
                                {
                                    "method": method,
                                    "dataset": name,
                                    "arms": arms,
                                    "plan": plan.to_json(),
                                    "metrics": s.to_record(),
                                }
                            )
                            + "\n"
                        )
                    rows.append(Row(method, name, aggregate(scores)))
    console.print(rich_table(rows, title=f"HarvestBench demo: {arms} arms, {n_scenes} scenes per suite"))
    (out / "table.md").write_text(markdown_table(rows), encoding="utf-8")
    console.print(f"scores: {out / 'scores.jsonl'}   table: {out / 'table.md'}")
    return rows
