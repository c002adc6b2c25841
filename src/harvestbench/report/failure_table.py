"""The failure analysis of a run: per method and dataset, how its plans' fruit and waypoints fall
into the categories of `harvestbench.failures` (stored in each record when it was scored), as a
table and a stacked bar figure."""

from __future__ import annotations

from collections import Counter
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path

from harvestbench.failures import FRUIT_CATEGORIES, OUT_OF_REACH, WAYPOINT_CATEGORIES
from harvestbench.report.compact import Row
from harvestbench.report.rows import group_order


@dataclass
class FailureRow:
    method: str
    dataset: str
    fruit: Counter[str] = field(default_factory=Counter)
    waypoints: Counter[str] = field(default_factory=Counter)
    parked_scenes: int = 0  # plans of the optimal planner's parking fallback (docs: planners/parking.py)
    parking_waypoints: int = 0  # the parking waypoints those plans hold
    parked_unreachable: int = 0  # the unreachable waypoints of those plans
    out_of_reach_by_arm: Counter[str] = field(default_factory=Counter)  # arm arrays: `Arm_k (row r, col c)`

    def reach_note(self) -> str:
        """Which arms (by row and column) hold the row's out-of-reach waypoints ("" where none)."""
        if not self.out_of_reach_by_arm:
            return ""
        arms = ", ".join(
            f"{a}: {n}" for a, n in sorted(self.out_of_reach_by_arm.items(), key=lambda kv: _arm_no(kv[0]))
        )
        return f"{self.method} / {self.dataset}: out-of-reach waypoints by arm: {arms}."

    def parking_note(self) -> str:
        """Where the row's plans hold parking waypoints: how many, and how many of its unreachable
        waypoints are in those plans ("" where none)."""
        if not self.parked_scenes:
            return ""
        return (
            f"{self.method} / {self.dataset}: {self.parking_waypoints} parking waypoints in "
            f"{self.parked_scenes} plans; {self.parked_unreachable} of the row's "
            f"{self.waypoints['unreachable']} unreachable waypoints are in those plans."
        )


def failure_rows(records: Sequence[Row], label: Callable[[Row], str]) -> list[FailureRow]:
    """Summed categories per (row label, dataset), in the order of the results table
    (`group_order`), from the breakdowns the records store (a record written before schema 3 has
    none: see `unscored`)."""
    rows: dict[tuple[str, str], FailureRow] = {}
    for rec in records:
        b = rec.breakdown if rec.ok else None
        if b is None:
            continue
        name = label(rec)
        row = rows.setdefault((name, rec.sample.dataset), FailureRow(name, rec.sample.dataset))
        row.fruit.update(dict(b.fruit))
        waypoints = dict(b.waypoints)
        row.waypoints.update(waypoints)
        row.out_of_reach_by_arm.update(dict(b.out_of_reach_by_arm))
        parks = rec.solver.parking_waypoints if rec.solver is not None else None
        if isinstance(parks, int) and parks > 0:
            row.parked_scenes += 1
            row.parking_waypoints += parks
            row.parked_unreachable += waypoints.get("unreachable", 0)
    return [rows[k] for k in sorted(rows, key=group_order)]


def _arm_no(name: str) -> int:
    return int(name.split()[0].removeprefix("Arm_"))


def _pct(n: int, total: int) -> str:
    return f"{100 * n / total:.1f}" if total else "–"


def waypoint_categories(rows: Sequence[FailureRow]) -> tuple[str, ...]:
    """The waypoint categories shown: `out of reach` only where some row has such a waypoint (arm
    arrays), so the tables of one-row robots are as they were."""
    return tuple(c for c in WAYPOINT_CATEGORIES if c != OUT_OF_REACH or any(r.waypoints[c] for r in rows))


def failure_table(rows: Sequence[FailureRow]) -> tuple[list[str], list[list[str]]]:
    cats = waypoint_categories(rows)
    head = ["Method", "Dataset", "Fruit", *(f"{c} % of fruit" for c in FRUIT_CATEGORIES), "Waypoints",
            *(f"{c} % of waypoints" for c in cats)]  # fmt: skip
    body = []
    for r in rows:
        nf, nw = sum(r.fruit.values()), sum(r.waypoints.values())
        body.append([r.method, r.dataset, str(nf), *(_pct(r.fruit[c], nf) for c in FRUIT_CATEGORIES), str(nw),
                     *(_pct(r.waypoints[c], nw) for c in cats)])  # fmt: skip
    return head, body


def failure_markdown(rows: Sequence[FailureRow]) -> str:
    if not rows:
        return ""
    from harvestbench.report.rows import markdown_table

    note = FAILURE_NOTE + (REACH_NOTE if OUT_OF_REACH in waypoint_categories(rows) else "")
    reach = [r.reach_note() for r in rows if r.reach_note()]
    return (
        markdown_table(*failure_table(rows), note) + "".join(f"\n- {line}" for line in reach) + ("\n" if reach else "")
    )


FAILURE_NOTE = (
    "Fruit: harvested (within 0.25 m), depth error (a waypoint projects inside its box, at the wrong depth), "
    "lateral error (a waypoint projects near it, not inside), missed (no waypoint near it in the image). "
    "Waypoints: harvested, depth error and lateral error (linked one-to-one to such a fruit), then wrong arm "
    "(part of an order violation), unreachable (outside the workspace), duplicate (near a fruit already "
    "taken), hallucinated (nothing near it in the image). Each row's fruit and waypoint shares add up to 100 %."
)

REACH_NOTE = (
    " Out of reach (arm arrays): a waypoint outside the Z band of its arm's row, whatever else it is; "
    "wrong arm is then an order violation within a row."
)

PARKING_NOTE = (
    "Parking waypoints: where idle arms at home leave no collision-free plan, the optimal planner lets one "
    "arm pick every fruit while each other arm first moves to a parking waypoint beside the fruit's X range, "
    "at the retracted plane, to let it pass. A parking waypoint is not a fruit and lies outside the fruit's "
    "workspace box by design, so the breakdown counts it as unreachable: these unreachable waypoints are "
    "intended, not a planning error."
)


def failure_figure(rows: Sequence[FailureRow], out: Path) -> list[Path]:
    """Stacked bars per row: the fruit categories, then the waypoint categories."""
    from harvestbench.report.figures import pyplot, save_figure, shown_name

    if not rows:
        return []
    plt = pyplot()
    fig, axes = plt.subplots(1, 2, figsize=(13, 0.45 * len(rows) + 1.8), squeeze=False)
    names = [f"{r.method} / {shown_name(r.dataset)}" for r in rows]
    for ax, cats, attr, title in (
        (axes[0][0], FRUIT_CATEGORIES, "fruit", "ground-truth fruit"),
        (axes[0][1], waypoint_categories(rows), "waypoints", "waypoints"),
    ):
        left = [0.0] * len(rows)
        for k, c in enumerate(cats):
            share = [100 * getattr(r, attr)[c] / max(1, sum(getattr(r, attr).values())) for r in rows]
            ax.barh(names, share, left=left, color=f"C{k}", label=c)
            left = [a + b for a, b in zip(left, share, strict=True)]
        ax.set_xlim(0, 100)
        ax.set_xlabel("% of " + title)
        ax.set_title(f"Failure analysis: {title}")
        ax.invert_yaxis()
        ax.legend(fontsize=7, loc="lower right")
    axes[0][1].set_yticklabels([])
    fig.tight_layout()
    return save_figure(fig, out, "failures")
