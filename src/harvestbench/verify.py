"""The verifier of docs/spec.md section 5: the order-violation check and the timed kinematic check,
and for arm arrays (section 3.1) the reach check; order and clearance hold within each row only.

The timed check executes a plan literally (every arm from its home at t = 0, each pick as
soon as it can, or at its scheduled start) and tracks every carriage's X position as a
piecewise-quadratic function of time. The gap between two adjacent carriages is then
quadratic on every interval between breakpoints, so the check is exact: it finds the first
instant at which two neighbours are closer than Delta (or out of order), not a sampled one.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from typing import NamedTuple

from harvestbench.plan import Plan
from harvestbench.robot import AxisLimits, Band, Point, RobotConfig, band_of

GAP_TOLERANCE_M = 1e-9


@dataclass(frozen=True)
class OrderViolation:
    """Arm `left` < arm `right` (1-based) with a waypoint of `left` right of one of `right`."""

    left: int
    right: int
    left_x: float
    right_x: float


@dataclass(frozen=True)
class ReachViolation:
    """A waypoint of arm `arm` (1-based; its row `row`, 1 = bottom) at height `z`, outside the row's band."""

    arm: int
    row: int
    index: int  # the waypoint's place in the arm's list (0-based)
    z: float
    band: Band


class Phase(NamedTuple):
    """One piece of a carriage's X motion: x(t) = x0 + v0 (t - t0) + a (t - t0)^2 / 2 from t0 on."""

    t0: float
    x0: float
    v0: float
    a: float

    def at(self, t: float) -> tuple[float, float]:
        """Position and velocity at time t."""
        dt = t - self.t0
        return self.x0 + self.v0 * dt + 0.5 * self.a * dt * dt, self.v0 + self.a * dt


@dataclass(frozen=True)
class Pick:
    """The timeline of one pick of one arm (all times in seconds from t = 0)."""

    arm: int
    index: int
    waypoint: Point
    move_start: float
    arrive: float
    detach_start: float
    done: float


@dataclass(frozen=True)
class Conflict:
    """The first instant two adjacent carriages are closer than Delta (or out of order)."""

    time_s: float
    left: int
    right: int
    left_x: float
    right_x: float

    @property
    def gap_m(self) -> float:
        return self.right_x - self.left_x


@dataclass(frozen=True)
class Execution:
    """The result of the timed kinematic check."""

    picks: tuple[Pick, ...]
    phases: tuple[tuple[Phase, ...], ...]
    finish_s: tuple[float, ...]
    conflict: Conflict | None

    @property
    def collision(self) -> bool:
        return self.conflict is not None

    @property
    def makespan_s(self) -> float:
        return max(self.finish_s, default=0.0)

    def carriage_x(self, arm: int, t: float) -> float:
        """X of arm `arm` (1-based) at time t."""
        return _phase_at(self.phases[arm - 1], t).at(t)[0]


def order_violation(plan: Plan, cols: int | None = None) -> OrderViolation | None:
    """The paper's collision: some waypoint of arm i lies right of one of arm j > i in the same
    row (`cols` arms a row; None: one row of all arms)."""
    c = cols or plan.num_arms
    for first in range(0, plan.num_arms, c):
        found = _row_order_violation(plan.waypoints[first : first + c], first)
        if found is not None:
            return found
    return None


def _row_order_violation(arms: Sequence[Sequence[Point]], offset: int) -> OrderViolation | None:
    best_left: tuple[float, int] | None = None  # max X so far and its arm
    for k, arm in enumerate(arms, start=offset + 1):
        if not arm:
            continue
        xs = [p[0] for p in arm]
        if best_left is not None and best_left[0] > min(xs):
            return OrderViolation(best_left[1], k, best_left[0], min(xs))
        mx = max(xs)
        if best_left is None or mx >= best_left[0]:
            best_left = (mx, k)
    return None


def reach_violations(plan: Plan, robot: RobotConfig, bands: Sequence[Band]) -> list[ReachViolation]:
    """Every waypoint outside its arm's row band (docs/spec.md section 3.1); none with one row."""
    if robot.rows == 1:
        return []
    out: list[ReachViolation] = []
    for k, arm in enumerate(plan.waypoints):
        row = robot.row_of(k)
        out += [
            ReachViolation(k + 1, row + 1, j, p[2], bands[row])
            for j, p in enumerate(arm)
            if band_of(p[2], bands) != row
        ]
    return out


def _x_phases(t: float, x0: float, x1: float, axis: AxisLimits, out: list[Phase]) -> float:
    """Append the trapezoidal X profile from x0 to x1 starting at t; return its end time."""
    d = abs(x1 - x0)
    if d == 0.0:
        return t
    s = 1.0 if x1 > x0 else -1.0
    v, a = axis.speed, axis.accel
    if d <= v * v / a:
        tp = math.sqrt(d / a)
        out.append(Phase(t, x0, 0.0, s * a))
        out.append(Phase(t + tp, x0 + s * d / 2.0, s * a * tp, -s * a))
        out.append(Phase(t + 2.0 * tp, x1, 0.0, 0.0))
        return t + 2.0 * tp
    ta = v / a
    tc = d / v - v / a
    da = v * v / (2.0 * a)
    out.append(Phase(t, x0, 0.0, s * a))
    out.append(Phase(t + ta, x0 + s * da, s * v, 0.0))
    out.append(Phase(t + ta + tc, x1 - s * da, s * v, -s * a))
    out.append(Phase(t + 2.0 * ta + tc, x1, 0.0, 0.0))
    return t + 2.0 * ta + tc


def execute(
    plan: Plan,
    homes: Sequence[Point],
    robot: RobotConfig,
    y_retract: float,
    detach_times: Sequence[Sequence[float]] | None = None,
) -> Execution:
    """Run the plan literally and check carriage clearance exactly (docs/spec.md section 5, kinematic collision).

    `detach_times[k][j]` is the detach time of arm k's j-th pick (robot default if omitted).
    """
    picks: list[Pick] = []
    all_phases, finish = _timelines(plan, homes, robot, y_retract, detach_times, picks)
    conflict = _first_conflict(all_phases, robot.min_gap_m, robot.cols)
    return Execution(tuple(picks), tuple(all_phases), tuple(finish), conflict)


def check_timing(
    plan: Plan,
    homes: Sequence[Point],
    robot: RobotConfig,
    y_retract: float,
    detach_times: Sequence[Sequence[float]] | None = None,
) -> tuple[float, Conflict | None]:
    """(makespan, first conflict) of `execute`, without building the per-pick timeline (the scorer's use).

    A carriage only ever moves between its home and its waypoints' X, so two neighbours of a row
    whose X extents stay at least Delta apart can never conflict: only the other pairs are traced."""
    if len(homes) != plan.num_arms:
        raise ValueError(f"{len(homes)} homes for {plan.num_arms} arms")
    finish, lo, hi = _finish_and_extent(plan, homes, robot, y_retract, detach_times)
    gap = robot.min_gap_m
    cols = robot.cols  # neighbours on one rail only: rows never interact
    close = [k for k in range(plan.num_arms - 1) if (k + 1) % cols and lo[k + 1] - hi[k] < gap]
    if not close:
        return max(finish, default=0.0), None
    traced = {k for pair in close for k in (pair, pair + 1)}
    phases = {k: _arm_timeline(plan, k, homes[k], robot, y_retract, detach_times, None)[0] for k in traced}
    first: Conflict | None = None
    for k in close:
        c = _pair_conflict(phases[k], phases[k + 1], gap, k + 1)
        if c is not None and (first is None or c.time_s < first.time_s):
            first = c
    return max(finish, default=0.0), first


def _finish_and_extent(
    plan: Plan,
    homes: Sequence[Point],
    robot: RobotConfig,
    y_retract: float,
    detach_times: Sequence[Sequence[float]] | None,
) -> tuple[list[float], list[float], list[float]]:
    """Every arm's finish time (the same floats as `_arm_timeline`'s) and its X extent over the run."""
    finish: list[float] = []
    lo: list[float] = []
    hi: list[float] = []
    # `AxisLimits.move_time` inlined, operation for operation (the same floats, a third of the time).
    vx, ax = robot.x_axis.speed, robot.x_axis.accel
    vz, az = robot.z_axis.speed, robot.z_axis.accel
    vy, ay = robot.y_axis.speed, robot.y_axis.accel
    detach0 = robot.detach_time_s
    for k, arm in enumerate(plan.waypoints):
        hx, _, hz = homes[k]
        t, x, z = 0.0, hx, hz
        x_lo = x_hi = hx
        sched = plan.schedule[k] if plan.schedule is not None else None
        for j, (wx, wy, wz) in enumerate(arm):
            start = t if sched is None else max(sched[j], t)
            detach = detach_times[k][j] if detach_times is not None else detach0
            d = abs(wx - x)
            tx = 2.0 * math.sqrt(d / ax) if d <= vx * vx / ax else d / vx + vx / ax
            d = abs(wz - z)
            tz = 2.0 * math.sqrt(d / az) if d <= vz * vz / az else d / vz + vz / az
            d = abs(wy - y_retract)
            ty = 2.0 * math.sqrt(d / ay) if d <= vy * vy / ay else d / vy + vy / ay
            t = start + max(tx, tz) + 2.0 * ty + detach
            x, z = wx, wz
            x_lo, x_hi = min(x_lo, wx), max(x_hi, wx)
        finish.append(t)
        lo.append(x_lo)
        hi.append(x_hi)
    return finish, lo, hi


def _timelines(
    plan: Plan,
    homes: Sequence[Point],
    robot: RobotConfig,
    y_retract: float,
    detach_times: Sequence[Sequence[float]] | None,
    picks: list[Pick] | None,
) -> tuple[list[tuple[Phase, ...]], list[float]]:
    """Every arm's X phases and finish time; each pick's timeline appended to `picks` unless None."""
    if len(homes) != plan.num_arms:
        raise ValueError(f"{len(homes)} homes for {plan.num_arms} arms")
    arms = [_arm_timeline(plan, k, homes[k], robot, y_retract, detach_times, picks) for k in range(plan.num_arms)]
    return [phases for phases, _ in arms], [t for _, t in arms]


def _arm_timeline(
    plan: Plan,
    k: int,
    home: Point,
    robot: RobotConfig,
    y_retract: float,
    detach_times: Sequence[Sequence[float]] | None,
    picks: list[Pick] | None,
) -> tuple[tuple[Phase, ...], float]:
    """Arm k's (0-based) X phases and finish time; its picks' timelines appended to `picks` unless None."""
    x_axis, lateral_time, reach_time = robot.x_axis, robot.lateral_time, robot.reach_time
    hx, _, hz = home
    phases = [Phase(0.0, hx, 0.0, 0.0)]
    t, x, z = 0.0, hx, hz
    sched = plan.schedule[k] if plan.schedule is not None else None
    for j, wp in enumerate(plan.waypoints[k]):
        start = t if sched is None else max(sched[j], t)
        wx, wy, wz = wp
        lateral = lateral_time(wx - x, wz - z)
        _x_phases(start, x, wx, x_axis, phases)
        reach = reach_time(wy - y_retract)
        detach = detach_times[k][j] if detach_times is not None else robot.detach_time_s
        arrive = start + lateral
        done = arrive + 2.0 * reach + detach
        if picks is not None:
            picks.append(Pick(k + 1, j, wp, start, arrive, arrive + reach, done))
        t, x, z = done, wx, wz
    return tuple(_dedupe(phases)), t


def _dedupe(phases: list[Phase]) -> list[Phase]:
    """Drop phases of zero length (a later phase starting at the same instant wins)."""
    out: list[Phase] = []
    for p in phases:
        if out and p.t0 <= out[-1].t0:
            out[-1] = p
        else:
            out.append(p)
    return out


def _phase_at(phases: Sequence[Phase], t: float) -> Phase:
    cur = phases[0]
    for p in phases:
        if p.t0 <= t:
            cur = p
        else:
            break
    return cur


def _first_conflict(phases: Sequence[Sequence[Phase]], gap: float, cols: int) -> Conflict | None:
    """The earliest conflict of two adjacent carriages of one row (rows never interact)."""
    first: Conflict | None = None
    for k in range(len(phases) - 1):
        if (k + 1) % cols == 0:
            continue  # the last arm of a row and the first of the next ride on different rails
        c = _pair_conflict(phases[k], phases[k + 1], gap, k + 1)
        if c is not None and (first is None or c.time_s < first.time_s):
            first = c
    return first


def _pair_conflict(left: Sequence[Phase], right: Sequence[Phase], gap: float, left_arm: int) -> Conflict | None:
    """Earliest t with x_right(t) - x_left(t) < gap, exactly, over piecewise quadratics."""
    limit = gap - GAP_TOLERANCE_M
    times = sorted({p[0] for p in left} | {p[0] for p in right})
    i = j = 0
    nl, nr = len(left), len(right)
    last = len(times) - 1
    for n, ta in enumerate(times):
        while i + 1 < nl and left[i + 1][0] <= ta:
            i += 1
        while j + 1 < nr and right[j + 1][0] <= ta:
            j += 1
        lt0, lx0, lv0, la = left[i]
        rt0, rx0, rv0, ra = right[j]
        dl, dr = ta - lt0, ta - rt0
        xl = lx0 + (lv0 + 0.5 * la * dl) * dl
        xr = rx0 + (rv0 + 0.5 * ra * dr) * dr
        c0 = xr - xl - limit
        if c0 < 0.0:
            return Conflict(ta, left_arm, left_arm + 1, xl, xr)
        if n == last:
            break
        c1 = (rv0 + ra * dr) - (lv0 + la * dl)
        c2 = 0.5 * (ra - la)
        if c1 >= 0.0 and c2 >= 0.0:
            continue  # the gap does not shrink on this interval
        tau = _first_negative(c0, c1, c2, times[n + 1] - ta)
        if tau is not None:
            t = ta + tau
            return Conflict(t, left_arm, left_arm + 1, left[i].at(t)[0], right[j].at(t)[0])
    return None


def _first_negative(c0: float, c1: float, c2: float, span: float) -> float | None:
    """Smallest tau in (0, span] with c0 + c1 tau + c2 tau^2 < 0, given c0 >= 0; else None."""
    if span <= 0.0:
        return None
    # Minimum over the interval: at an end or at the vertex of a convex parabola (the end
    # unless the vertex is strictly lower); h(tau) = c0 + tau (c1 + c2 tau).
    tmin, hmin = span, c0 + span * (c1 + c2 * span)
    if c2 > 0.0:
        vertex = -c1 / (2.0 * c2)
        if 0.0 < vertex < span:
            hv = c0 + vertex * (c1 + c2 * vertex)
            if hv < hmin:
                tmin, hmin = vertex, hv
    if hmin >= 0.0:
        return None
    # h(0) >= 0 > h(tmin): the first crossing lies in (0, tmin]; bracket and solve exactly.
    if c2 == 0.0:
        return min(tmin, -c0 / c1) if c1 < 0 else tmin
    disc = c1 * c1 - 4.0 * c2 * c0
    disc = max(disc, 0.0)
    sq = math.sqrt(disc)
    roots = sorted(r for r in ((-c1 - sq) / (2.0 * c2), (-c1 + sq) / (2.0 * c2)) if r >= 0.0)
    for r in roots:
        if r <= tmin:
            return r
    return tmin
