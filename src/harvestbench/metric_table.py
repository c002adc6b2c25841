"""The metric table: every dataset-level metric, with its unit, better direction, how it is
aggregated and its definition. Aggregation, the console table, the Markdown, LaTeX and CSV tables,
the HTML report (results and definitions) and the variant summaries all read it; adding a metric
is one `register_metric` call (docs/extending.md). `METRICS` is the table's entries, in order.

A metric's per-scene parts come from a record's `metrics` object (what the scorer wrote); a
metric the scorer does not write gives `compute`, which the scorer applies once to each scene
score and stores under the metric's name.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence, ValuesView
from dataclasses import dataclass
from typing import Any, Literal, Protocol

import numpy as np

from harvestbench.table import Table

DELTAS = (1.0, 0.5, 0.25)


class Metrics(Protocol):
    """One scene's metrics, read by name: a record's `SceneMetrics`, or a `SceneScore.to_record()`."""

    def __getitem__(self, name: str, /) -> Any: ...


Parts = Callable[[Metrics], tuple[float, float]]


@dataclass(frozen=True)
class MetricSpec:
    name: str
    label: str  # column of the Markdown, LaTeX, CSV and HTML tables
    short: str  # column of the console table
    unit: Literal["%", "m", "s", ""]  # "%": a ratio in [0, 1], shown in percent
    higher_is_better: bool
    kind: Literal["pooled", "mean"]  # pooled: sum of numerators over sum of denominators; mean: over scenes
    parts: Parts  # (numerator, denominator) of one scene, from its record's metrics
    definition: str
    compute: Callable[[Any], float] | None = None  # of a SceneScore; stored as metrics[name] when scored
    effort: bool = False  # best only among the rows that harvest the most (a plan that skips fruit is shorter)
    group: str = ""  # the HTML table's column group ("" = the label alone)
    sub: str = ""  # the column's name under its group

    @property
    def direction(self) -> str:
        return "higher is better" if self.higher_is_better else "lower is better"


def _harvested(delta: float) -> Parts:
    return lambda m: (float(m["n_harvested"][repr(delta)]), float(m["n_gt"]))


def _flag(key: str) -> Parts:
    return lambda m: (float(bool(m[key])), 1.0)


def _order_or_reach(m: Metrics) -> tuple[float, float]:
    """A scene's collision of the paper's kind: an order violation within a row, or (arm arrays,
    docs/spec.md section 3.1) a waypoint out of its arm's reach; `reach_violation` is only
    written for robots of several rows."""
    try:
        reach = bool(m["reach_violation"])
    except KeyError:
        reach = False
    return float(bool(m["order_violation"]) or reach), 1.0


def _value(key: str) -> Parts:
    return lambda m: (float(m[key]), 1.0)


def harvested_spec(delta: float) -> MetricSpec:
    """The harvested-ratio metric at any delta (the table holds DELTAS)."""
    return MetricSpec(
        f"harvested@{delta}",
        f"Harvested % δ={delta}",
        f"H@{delta} %",
        "%",
        True,
        "pooled",
        _harvested(delta),
        f"Share of ground-truth fruit matched one-to-one (3D) by a waypoint at most δ={delta} m away "
        "(docs/spec.md section 5); a 3D distance, unlike detection (see below).",
        group="Harvested %",
        sub=f"δ={delta}",
    )


METRIC_TABLE: Table[MetricSpec] = Table("metric")
METRICS: ValuesView[MetricSpec] = METRIC_TABLE.values()  # the entries, in order (a live view)


def register_metric(spec: MetricSpec, *, replace: bool = False) -> MetricSpec:
    """Add a metric under its name: every table, the report and the paired comparisons show it;
    one with `compute` is stored in the records when scored. A name taken is an error unless `replace`."""
    return METRIC_TABLE.register(spec.name, spec, replace=replace)


for _spec in (
    MetricSpec(
        "detection", "Detection %", "Det %", "%", True, "pooled", lambda m: (float(m["n_detected"]), float(m["n_gt"])),
        "Share of ground-truth fruit matched one-to-one by a waypoint whose image projection falls inside the "
        "fruit's (grown) box: the paper's 'identified the fruit', independent of metric depth "
        "(docs/spec.md section 5).",
        group="Detection", sub="%",
    ),
    *(harvested_spec(d) for d in DELTAS),
    MetricSpec(
        "order_violation", "Collision % (order)", "OrdViol %", "%", False, "mean", _order_or_reach,
        "Share of scenes in which some arm i < j has a waypoint right of a waypoint of arm j: the paper's "
        "collision (carriages on one rail cannot pass). With rows of arms (docs/spec.md section 3.1) the "
        "order holds within each row, and a waypoint outside its arm's row band (out of reach) counts too.",
        group="Collision %", sub="order",
    ),
    MetricSpec(
        "kinematic_collision", "Kinematic collision %", "KinColl %", "%", False, "mean",
        _flag("kinematic_collision"),
        "Share of scenes whose plan, executed literally with the robot's motion model, brings two adjacent "
        "carriages closer than the minimum gap (docs/spec.md section 5, beyond the paper).",
        group="Collision %", sub="kinematic",
    ),
    MetricSpec(
        "trajectory_distance_m", "Distance m", "Dist m", "m", False, "mean", _value("trajectory_distance_m"),
        "Mean per scene of the summed travel of all arms from their homes: |dx| + |dz| per lateral move plus "
        "twice the extension depth per pick.", effort=True, group="Effort", sub="distance m",
    ),
    MetricSpec(
        "makespan_s", "Makespan s", "Makespan s", "s", False, "mean", _value("makespan_s"),
        "Mean per scene of the time at which the last arm finishes, under the timed execution (waits included).",
        effort=True, group="Effort", sub="makespan s",
    ),
    MetricSpec(
        "parse_failure", "Parse fail %", "ParseFail %", "%", False, "mean",
        lambda m: (float(m["parse_status"] == "failed"), 1.0),
        "Share of replies with no usable JSON plan (scored as an empty plan). A reply over the length cap "
        "is parsed from its first part (status truncated), not counted here. Samples that got no reply at "
        "all are errors and are not in this or any metric.",
        group="Parse", sub="fail %",
    ),
):  # fmt: skip
    register_metric(_spec)


def metric(name: str) -> MetricSpec:
    """A metric of the table by name (an unknown name is a KeyError listing the known ones)."""
    return METRIC_TABLE[name]


def computed(score: Any) -> dict[str, float]:
    """The values of the table's computed metrics for one scene score (stored in its record)."""
    return {m.name: float(m.compute(score)) for m in METRICS if m.compute is not None}


@dataclass(frozen=True)
class Estimate:
    """A dataset-level value with its 95 % bootstrap interval over scenes."""

    value: float
    lo: float
    hi: float

    def to_json(self) -> dict[str, float]:
        return {"value": self.value, "lo": self.lo, "hi": self.hi}


def _ci(samples: np.ndarray, value: float) -> Estimate:
    if samples.size == 0 or not np.isfinite(samples).any():
        return Estimate(value, value, value)
    lo, hi = np.nanpercentile(samples, [2.5, 97.5])
    return Estimate(value, float(lo), float(hi))


def boot_index(n: int, n_boot: int = 1000, seed: int = 0) -> np.ndarray:
    """Scene indices of the bootstrap resamples (fixed seed: tables never depend on run order)."""
    rng = np.random.default_rng(seed)
    return rng.integers(0, n, size=(n_boot, n)) if n_boot > 0 and n > 0 else np.empty((0, n), int)


def scene_parts(m: Metrics) -> tuple[float, ...]:
    """One scene's (numerator, denominator) of every metric of the table, flat in the table's
    order: all that aggregation reads of a scene (`table_aggregate_parts`)."""
    return tuple(float(x) for spec in METRICS for x in spec.parts(m))


def _parts(spec: MetricSpec, metrics: Sequence[Metrics]) -> np.ndarray:
    return np.array([spec.parts(m) for m in metrics], float).reshape(-1, 2)


def estimate(spec: MetricSpec, metrics: Sequence[Metrics], idx: np.ndarray) -> Estimate:
    """One metric over scenes, with its bootstrap interval on the resamples `idx`."""
    return estimate_parts(spec, _parts(spec, metrics), idx)


def estimate_parts(spec: MetricSpec, parts: np.ndarray, idx: np.ndarray) -> Estimate:
    """`estimate` from the scenes' (numerator, denominator) rows of the metric (n x 2)."""
    return _ci(_resampled(spec, parts, idx), _point_value(spec, parts))


def _point_value(spec: MetricSpec, parts: np.ndarray) -> float:
    num, den = parts[:, 0], parts[:, 1]
    if spec.kind == "pooled":
        total = den.sum()
        return float(num.sum() / total) if total > 0 else 0.0
    return float(np.divide(num, den, out=np.zeros_like(num), where=den > 0).mean())


def _resampled(spec: MetricSpec, parts: np.ndarray, idx: np.ndarray) -> np.ndarray:
    """The metric on each resample (row) of `idx`; each row's value depends on that row alone."""
    num, den = parts[:, 0], parts[:, 1]
    if spec.kind == "pooled":
        boot_den = den[idx].sum(axis=1)
        out: np.ndarray = np.divide(num[idx].sum(axis=1), boot_den, out=np.full(len(idx), np.nan), where=boot_den > 0)
        return out
    per = np.divide(num, den, out=np.zeros_like(num), where=den > 0)
    return per[idx].mean(axis=1) if len(idx) else np.empty(0)


def table_aggregate(metrics: Sequence[Metrics], n_boot: int = 1000, seed: int = 0) -> dict[str, Estimate]:
    """Every metric of the table over a set of scenes (their records' metrics objects)."""
    parts = np.array([scene_parts(m) for m in metrics], float).reshape(len(metrics), len(METRICS), 2)
    return table_aggregate_parts(parts, n_boot, seed)


BOOT_BLOCK = 1 << 20  # resampled scene indices held at once by `table_aggregate_parts` (8 MB)


def table_aggregate_parts(parts: np.ndarray, n_boot: int = 1000, seed: int = 0) -> dict[str, Estimate]:
    """`table_aggregate` from the scenes' `scene_parts` (n x metrics x 2): the same numbers. The
    resamples are drawn in blocks of rows from the same generator (the same indices as
    `boot_index`, which draws them at once), so a row of many samples never holds all 1,000 x n."""
    n = len(parts)
    if not n:
        raise ValueError("cannot aggregate zero scenes")
    cols = [np.ascontiguousarray(parts[:, j]) for j in range(len(METRICS))]
    boots: list[list[np.ndarray]] = [[] for _ in cols]
    rng = np.random.default_rng(seed)
    step = max(1, BOOT_BLOCK // n)
    for start in range(0, max(n_boot, 0), step):
        idx = rng.integers(0, n, size=(min(step, n_boot - start), n))
        for j, spec in enumerate(METRICS):
            boots[j].append(_resampled(spec, cols[j], idx))
    return {
        spec.name: _ci(np.concatenate(boots[j]) if boots[j] else np.empty(0), _point_value(spec, cols[j]))
        for j, spec in enumerate(METRICS)
    }


def paired_difference(
    spec: MetricSpec, a: Sequence[Metrics], b: Sequence[Metrics], n_boot: int = 1000, seed: int = 0
) -> Estimate:
    """Metric(b) - metric(a) over the same scenes in the same order, with a paired bootstrap interval
    (the same scene resamples for both)."""
    return paired_difference_parts(spec, _parts(spec, a), _parts(spec, b), n_boot, seed)


def paired_difference_parts(
    spec: MetricSpec, pa: np.ndarray, pb: np.ndarray, n_boot: int = 1000, seed: int = 0
) -> Estimate:
    """`paired_difference` from both sides' (numerator, denominator) rows of the metric (n x 2)."""
    if len(pa) != len(pb) or not len(pa):
        raise ValueError("a paired difference needs the same, non-empty list of scenes on both sides")
    idx = boot_index(len(pa), n_boot, seed)
    ea, eb = estimate_parts(spec, pa, idx), estimate_parts(spec, pb, idx)
    if spec.kind == "pooled":
        da, db = pa[:, 1][idx].sum(axis=1), pb[:, 1][idx].sum(axis=1)
        ra = np.divide(pa[:, 0][idx].sum(axis=1), da, out=np.full(len(idx), np.nan), where=da > 0)
        rb = np.divide(pb[:, 0][idx].sum(axis=1), db, out=np.full(len(idx), np.nan), where=db > 0)
        boot = rb - ra
    else:
        va = np.divide(pa[:, 0], pa[:, 1], out=np.zeros(len(pa)), where=pa[:, 1] > 0)
        vb = np.divide(pb[:, 0], pb[:, 1], out=np.zeros(len(pb)), where=pb[:, 1] > 0)
        boot = (vb - va)[idx].mean(axis=1)
    return _ci(boot, eb.value - ea.value)
