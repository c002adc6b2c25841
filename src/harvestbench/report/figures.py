"""Run figures (PNG and PDF): harvested ratio vs delta, metrics vs fruit count and vs arm count,
lateral vs depth error, the paper's qualitative figure, and makespan and harvested ratio by arm
layout. The figure table holds them by name (a run config's `figures:`); adding a figure is one
function and one `register_figure` call. The shipped figures read the report's compact rows
(`report.compact`); a figure registered from outside gets the full records, read again for it."""

from __future__ import annotations

from collections.abc import Callable, Sequence
from pathlib import Path
from typing import TYPE_CHECKING, Any, cast

import numpy as np

from harvestbench.metric_table import DELTAS
from harvestbench.report.compact import Row, full_records, unpacked
from harvestbench.table import Table

if TYPE_CHECKING:
    from harvestbench.records import Record

# A figure: the run's records (those that did not error) and the figures folder -> the files written.
FigureFn = Callable[[Sequence["Record"], Path], list[Path]]
RowFigureFn = Callable[[Sequence[Row], Path], list[Path]]  # a shipped figure: the report's rows

FIGURES: Table[FigureFn] = Table("figure")
_OF_ROWS: dict[str, RowFigureFn] = {}  # the shipped figures, by name, while not replaced


def register_figure(name: str, fn: FigureFn, *, replace: bool = False) -> FigureFn:
    """Add a figure: a run config's `figures: [name]` then draws it into the report (files under
    `figures/`, shown in report.html). A name taken is an error unless `replace`."""
    return FIGURES.register(name, fn, replace=replace)


def pyplot() -> Any:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    plt.rcParams["svg.hashsalt"] = "harvestbench"
    return plt


def save_figure(fig: Any, out: Path, name: str) -> list[Path]:
    out.mkdir(parents=True, exist_ok=True)
    paths = []
    for ext in ("png", "pdf"):
        p = out / f"{name}.{ext}"
        fig.savefig(p, dpi=110, metadata={"CreationDate": None} if ext == "pdf" else {"Software": None})
        paths.append(p)
    pyplot().close(fig)
    return paths


def _shipped(name: str, fn: RowFigureFn) -> None:
    """Register a figure of the package: it reads the report's rows."""
    _OF_ROWS[name] = fn
    register_figure(name, cast(FigureFn, fn))


def make_figures(records: Sequence[Row], out: Path, names: Sequence[str]) -> list[Path]:
    """The figures `names` of these rows (the run's rows that did not error); a figure registered
    from outside is given their full records, read again once for all such figures."""
    unknown = [n for n in names if n not in FIGURES]
    if unknown:
        raise ValueError(f"unknown figures {unknown}; choose from {', '.join(FIGURES)}")
    paths: list[Path] = []
    full: list[Record] | None = None
    for n in names:
        fn = FIGURES[n]
        if _OF_ROWS.get(n) is cast(RowFigureFn, fn):
            paths += _OF_ROWS[n](records, out)
            continue
        full = full_records(records) if full is None else full
        paths += fn(full, out)
    return paths


def shown_name(dataset: str) -> str:
    """A dataset as a figure names it: a folder given by its path by the folder's name alone."""
    return Path(dataset).name or dataset


def _datasets(records: Sequence[Row]) -> list[str]:
    return sorted({r.sample.dataset for r in records})


MARKERS = "osD^v<>p*h"
LINESTYLES = ("-", "--", ":", "-.")


def line_style(k: int) -> dict[str, Any]:
    """The k-th line of a panel: its own marker and dash, and the earlier lines drawn wider with
    larger hollow markers, so a line with the same values as a later one still shows around it."""
    return {"marker": MARKERS[k % len(MARKERS)], "ls": LINESTYLES[k % len(LINESTYLES)], "color": f"C{k % 10}",
            "lw": max(1.0, 3.2 - 0.6 * k), "ms": max(4.0, 11.0 - 2.0 * k), "mfc": "none", "mew": 1.6,
            "zorder": 2 + 0.1 * k}  # fmt: skip


def fig_harvested_vs_delta(records: Sequence[Row], out: Path) -> list[Path]:
    """Harvested ratio against delta, one panel per dataset (crop); rows with the same values stay
    visible (`line_style`)."""
    from harvestbench.report.rows import scored_groups

    plt = pyplot()
    datasets = _datasets(records)
    fig, axes = plt.subplots(1, len(datasets), figsize=(5 * len(datasets), 4), squeeze=False)
    for ax, ds in zip(axes[0], datasets, strict=True):
        for k, (g, agg) in enumerate(scored_groups([r for r in records if r.sample.dataset == ds], ["method"])):
            ds_ = sorted(DELTAS)
            ax.plot(ds_, [100 * agg[f"harvested@{d}"].value for d in ds_], label=g.get("method"), **line_style(k))
        ax.set_xlabel("δ (m)")
        ax.set_ylabel("harvested %")
        ax.set_title(f"Harvested vs δ: {shown_name(ds)}")
        ax.set_ylim(0, 105)
        ax.legend(fontsize=7)
    fig.tight_layout()
    return save_figure(fig, out, "harvested_vs_delta")


def _versus(records: Sequence[Row], out: Path, field: str, name: str, xlabel: str) -> list[Path]:
    """Three metrics against `field`, one row of panels per dataset (crop), never pooled."""
    from harvestbench.report.rows import group_records, scored_groups

    plt = pyplot()
    datasets = _datasets(records)
    fig, axes = plt.subplots(len(datasets), 3, figsize=(15, 3.6 * len(datasets)), squeeze=False)
    for row, ds in zip(axes, datasets, strict=True):
        for g_method in group_records([r for r in records if r.sample.dataset == ds], ["method"]):
            groups = scored_groups(list(g_method.records), [field])
            xs = [g.get(field) for g, _ in groups]
            row[0].plot(xs, [100 * a["harvested@0.25"].value for _, a in groups], "-o", label=g_method.get("method"))
            row[1].plot(xs, [100 * a["order_violation"].value for _, a in groups], "-o")
            row[2].plot(xs, [a["trajectory_distance_m"].value for _, a in groups], "-o")
        for ax, yl in zip(row, ("harvested % δ=0.25", "collision % (order)", "distance m"), strict=True):
            ax.set_xlabel(xlabel)
            ax.set_ylabel(yl)
            ax.set_title(f"{yl} vs {xlabel}: {shown_name(ds)}", fontsize=9)
        row[0].legend(fontsize=7)
    fig.tight_layout()
    return save_figure(fig, out, name)


def fig_fruit_count(records: Sequence[Row], out: Path) -> list[Path]:
    return _versus(records, out, "fruit_group", "fruit_count", "fruit per scene")


def fig_arm_count(records: Sequence[Row], out: Path) -> list[Path]:
    return _versus(records, out, "arms", "arm_count", "arms")


def fig_errors(records: Sequence[Row], out: Path) -> list[Path]:
    """Median lateral against median depth error of the matched pairs, one panel per dataset;
    each point is labelled, and points that coincide are spread a little so that none hides (the
    rows must keep their per-fruit errors: `load_rows(errors=True)`)."""
    from harvestbench.report.rows import group_records

    plt = pyplot()
    datasets = _datasets(records)
    fig, axes = plt.subplots(1, len(datasets), figsize=(5.5 * len(datasets), 4.5), squeeze=False)
    for ax, ds in zip(axes[0], datasets, strict=True):
        points = []
        for k, g in enumerate(group_records([r for r in records if r.sample.dataset == ds], ["method"])):
            if any(r.lateral_errors_m is None for r in g.records):
                raise ValueError("the errors figure needs rows read with their per-fruit errors")
            lat = [e for r in g.records for e in unpacked(r.lateral_errors_m)]
            dep = [e for r in g.records for e in unpacked(r.depth_errors_m)]
            if lat:
                points.append((k, g.get("method"), float(np.median(lat)), float(np.median(dep))))
        mid = (min(p[2] for p in points) + max(p[2] for p in points)) / 2 if points else 0.0
        seen: dict[tuple[float, float], int] = {}
        for k, name, x, y in points:
            n = seen.get((round(x, 3), round(y, 3)), 0)
            seen[(round(x, 3), round(y, 3))] = n + 1
            ax.scatter(x, y, s=60, color=f"C{k}", label=name, marker="osD^v<>"[n % 7], zorder=3 - 0.1 * n)
            right = x > mid  # a label in the right half is written to the left of its point: never past the edge
            ax.annotate(name, (x, y), xytext=(-6 if right else 6, 6 + 11 * n), textcoords="offset points",
                        fontsize=7, ha="right" if right else "left")  # fmt: skip
        ax.margins(0.15)
        ax.set_xlabel("median lateral error (m)")
        ax.set_ylabel("median depth error (m)")
        ax.set_title(f"Localisation error: {shown_name(ds)}")
        if points:
            ax.legend(fontsize=7)
        else:  # no waypoint of any row matched a fruit: nothing to place, and it says so
            ax.text(0.5, 0.5, "no waypoint matched a fruit", ha="center", va="center", transform=ax.transAxes)
    fig.tight_layout()
    return save_figure(fig, out, "errors")


def plan_points(rec: Record) -> list[list[list[float]]]:
    """Each arm's waypoints of the plan a record scored (a planner's, or the parsed reply)."""
    return rec.plan.arm_waypoints() if rec.plan else []


def fig_qualitative(records: Sequence[Row], out: Path) -> list[Path]:
    """Input image; 3D localisation; optimal trajectory; one panel per model (planned fruit red, missed grey)."""
    from harvestbench.report.rows import label
    from harvestbench.report.scenes import shown_scene
    from harvestbench.robot import home_positions
    from harvestbench.scene import SceneError

    plt = pyplot()
    paths: list[Path] = []
    scenes = sorted({(r.sample.dataset, r.sample.scene) for r in records})
    for ds, sid in scenes[:4]:
        rows = [r for r in records if r.sample.scene == sid and r.sample.dataset == ds]
        scene = shown_scene(rows[0].scene_dir)
        if scene is None:
            continue
        recs = full_records(rows)  # read again: plans, robots, distances, perceived centres
        panels = sorted(zip(rows, recs, strict=True), key=lambda pr: _panel_order(pr[0]))  # optimal first
        shown = [row for row, _ in panels]
        n = 2 + len(panels)
        fig = plt.figure(figsize=(4 * n, 4))
        ax = fig.add_subplot(1, n, 1)
        try:
            ax.imshow(scene.rgb())
            ax.set_title("input image", fontsize=13)
        except SceneError as exc:
            ax.set_title(f"input image unreadable: {Path(str(exc).split(':')[0]).name}", fontsize=8)
        ax.axis("off")
        ax3 = fig.add_subplot(1, n, 2, projection="3d")
        c = np.array(scene.centers)
        ax3.scatter(c[:, 0], c[:, 1], c[:, 2], c="#c0392b", s=30, label="ground truth")
        trad = next((r for r in recs if r.perception), None)
        if trad is not None and trad.perception and trad.perception["centers"]:
            q = np.array(trad.perception["centers"], float)
            ax3.scatter(q[:, 0], q[:, 1], q[:, 2], c="#2980b9", marker="^", s=30, label="perceived (colour + lifting)")
        ax3.legend(fontsize=7)
        ax3.set_title("3D fruit localisation", fontsize=13)
        ax3.set_xlabel("X")
        ax3.set_ylabel("Y")
        ax3.set_zlabel("Z")
        for k, (row, rec) in enumerate(panels, start=3):
            ax = fig.add_subplot(1, n, k)
            arms = plan_points(rec)
            robot = rec.robot_config()
            homes = home_positions(scene.workspace(robot.padding_m), robot, [p[2] for p in scene.centers])
            picked = _picked(c, arms)
            ax.scatter(c[~picked, 0], c[~picked, 2], c="#999999", s=50, zorder=3)
            ax.scatter(c[picked, 0], c[picked, 2], c="#c0392b", s=50, zorder=3)
            for a, pts in enumerate(arms):
                home = homes[a] if a < len(homes) else None
                if home is not None:
                    ax.plot([home[0]], [home[2]], "s", ms=6, color=f"C{a}")
                if pts:
                    p = np.array(([list(home)] if home is not None else []) + [q for q in pts if len(q) == 3], float)
                    ax.plot(p[:, 0], p[:, 2], "-o", ms=3, color=f"C{a}", label=f"Arm_{a + 1}")
            dist = rec.metrics.trajectory_distance_m if rec.metrics else float("nan")
            ax.set_title(f"{label(row)}{_panel_extra(row, shown)}: {dist:.1f} m", fontsize=13)
            ax.set_xlabel("X (m)")
            ax.set_ylabel("Z (m)")
        fig.suptitle(f"{sid}: fruit within 0.25 m of a waypoint red, missed grey; squares = arm homes; "
                     "distance = trajectory distance of docs/spec.md section 5",
                     fontsize=11)  # fmt: skip
        fig.tight_layout()
        paths += save_figure(fig, out, f"qualitative_{sid}")
    return paths


def _panel_order(rec: Row) -> tuple[Any, ...]:
    """The optimal planner first, then the other planners in the table's order, then the models
    by name (and a model's samples by variant and arms)."""
    from harvestbench.report.rows import group_order, label

    return (rec.method != "optimal", group_order((label(rec),)), rec.sample.variant, rec.sample.arms)


def _panel_extra(rec: Row, panels: Sequence[Row]) -> str:
    """The variant of a panel whose row name another panel of the figure shares ("" where none)."""
    from harvestbench.report.rows import label

    shared = sum(label(r) == label(rec) for r in panels) > 1
    return f" {rec.sample.variant}" if shared and rec.sample.variant != "-" else ""


def _picked(centers: np.ndarray, arms: list[list[list[float]]], delta: float = 0.25) -> np.ndarray:
    pts = [p for arm in arms for p in arm if len(p) == 3]
    if not pts:
        return np.zeros(len(centers), bool)
    d = np.linalg.norm(centers[:, None, :] - np.array(pts, float)[None], axis=2)
    out: np.ndarray = d.min(axis=1) <= delta
    return out


def fig_layouts(records: Sequence[Row], out: Path) -> list[Path]:
    """Makespan and harvested ratio (δ=0.25) against the layout, one line per method and total arm
    count (layouts of one arm count joined), one row of panels per dataset."""
    from harvestbench.report.layouts import layout_columns, layout_label
    from harvestbench.report.rows import group_order, label, row_stats

    ok = [r for r in records if r.ok]
    if not ok:
        return []
    plt = pyplot()
    cols = layout_columns(ok)
    datasets = sorted({r.sample.dataset for r in ok})
    fig, axes = plt.subplots(len(datasets), 2, figsize=(12, 3.8 * len(datasets)), squeeze=False)
    for row, ds in zip(axes, datasets, strict=True):
        recs = [r for r in ok if r.sample.dataset == ds]
        methods = sorted({label(r) for r in recs}, key=lambda m: group_order((m,)))
        for k, m in enumerate(methods):
            for ax, name, scale in ((row[0], "makespan_s", 1.0), (row[1], "harvested@0.25", 100.0)):
                lines: dict[int, tuple[list[int], list[float]]] = {}  # by total arm count
                for i, c in enumerate(cols):
                    mine = [r for r in recs if label(r) == m and layout_label(r) == c]
                    if mine:
                        xs, ys = lines.setdefault(mine[0].sample.arms, ([], []))
                        xs.append(i)
                        ys.append(scale * row_stats(mine, ci=False)[name].value)
                for j, (xs, ys) in enumerate(lines.values()):
                    ax.plot(xs, ys, label=m if j == 0 else None, **line_style(k))
        for ax, yl in zip(row, ("makespan s", "harvested % δ=0.25"), strict=True):
            ax.set_xticks(range(len(cols)), cols, rotation=30, ha="right", fontsize=8)
            ax.set_ylabel(yl)
            ax.set_title(f"{yl} by layout: {shown_name(ds)}", fontsize=9)
        row[1].set_ylim(0, 105)
        row[0].legend(fontsize=7)
    fig.tight_layout()
    return save_figure(fig, out, "layouts")


_shipped("harvested_vs_delta", fig_harvested_vs_delta)
_shipped("fruit_count", fig_fruit_count)
_shipped("arm_count", fig_arm_count)
_shipped("errors", fig_errors)
_shipped("qualitative", fig_qualitative)
_shipped("layouts", fig_layouts)
