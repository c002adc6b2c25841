"""Plans in the paper's JSON schema (SPEC 4) and the parsing of any reply text into one.

`parse_reply` never raises: text with no usable plan gives a `failed` parse, which
scores as an empty plan.
"""

from __future__ import annotations

import json
import math
import re
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any, Literal

from harvestbench.robot import Point

ParseStatus = Literal["ok", "repaired", "failed"]

_ARM_KEY = re.compile(r"^arm(\d+)$")
_FENCE = re.compile(r"```[A-Za-z0-9_-]*")
MAX_REPLY_CHARS = 2_000_000
MAX_CANDIDATES = 64


@dataclass(frozen=True)
class Plan:
    """Per-arm waypoints (arm 1 first), optional per-arm schedule, and the reply's other fields."""

    num_arms: int
    waypoints: tuple[tuple[Point, ...], ...]
    schedule: tuple[tuple[float, ...], ...] | None = None
    picking_order: Mapping[str, Any] = field(default_factory=dict)
    workspace_metadata: Mapping[str, Any] = field(default_factory=dict)
    reasoning: str = ""
    extra: Mapping[str, Any] = field(default_factory=dict)

    def __post_init__(self) -> None:
        if len(self.waypoints) != self.num_arms:
            raise ValueError(f"plan has {len(self.waypoints)} arm lists for {self.num_arms} arms")
        if self.schedule is not None:
            if len(self.schedule) != self.num_arms:
                raise ValueError("schedule must have one list per arm")
            for k, (s, w) in enumerate(zip(self.schedule, self.waypoints, strict=True)):
                if len(s) != len(w):
                    raise ValueError(f"Arm_{k + 1}: {len(s)} schedule entries for {len(w)} waypoints")

    @classmethod
    def empty(cls, num_arms: int) -> Plan:
        return cls(num_arms, tuple(() for _ in range(num_arms)))

    @property
    def all_waypoints(self) -> list[Point]:
        return [p for arm in self.waypoints for p in arm]

    @property
    def n_waypoints(self) -> int:
        return sum(len(a) for a in self.waypoints)

    def to_json(self) -> dict[str, Any]:
        """The plan in the paper's schema (plus `schedule` when present)."""
        arms = [f"Arm_{k}" for k in range(1, self.num_arms + 1)]
        out: dict[str, Any] = {
            "workspace_metadata": dict(self.workspace_metadata) or {"num_arms": self.num_arms},
            "picking_order": dict(self.picking_order) or {a: [] for a in arms},
            "trajectory_steps_meters": {a: [list(p) for p in w] for a, w in zip(arms, self.waypoints, strict=True)},
        }
        if self.schedule is not None:
            out["schedule"] = {a: list(s) for a, s in zip(arms, self.schedule, strict=True)}
        out["reasoning"] = self.reasoning
        out.update(self.extra)
        return out


@dataclass(frozen=True)
class ParseResult:
    """A parsed reply: the plan, its status and what was dropped on the way."""

    plan: Plan
    status: ParseStatus
    dropped_waypoints: int = 0
    dropped_arms: int = 0
    dropped_schedule: int = 0
    error: str | None = None

    @property
    def n_valid(self) -> int:
        return self.plan.n_waypoints


def arm_index(key: str) -> int | None:
    """1-based arm index of a key such as `Arm_2`, `arm 2`, `ARM-2`, `arm2`; None if not an arm key."""
    norm = re.sub(r"[^a-z0-9]", "", key.lower())
    m = _ARM_KEY.match(norm)
    return int(m.group(1)) if m else None


def _is_number(v: Any) -> bool:
    return isinstance(v, int | float) and not isinstance(v, bool) and math.isfinite(v)


def _as_waypoint(item: Any) -> Point | None:
    if isinstance(item, list | tuple) and len(item) == 3 and all(_is_number(c) for c in item):
        return (float(item[0]), float(item[1]), float(item[2]))
    return None


def _find_key(obj: Mapping[str, Any], name: str) -> Any:
    if name in obj:
        return obj[name]
    for k, v in obj.items():
        if isinstance(k, str) and k.strip().lower() == name:
            return v
    return None


def plan_from_object(obj: Any, num_arms: int) -> ParseResult:
    """Build a plan from a decoded JSON value (status `ok`; the caller marks repairs)."""
    if not isinstance(obj, dict):
        return ParseResult(Plan.empty(num_arms), "failed", error="reply JSON is not an object")
    steps = _find_key(obj, "trajectory_steps_meters")
    if not isinstance(steps, dict):
        return ParseResult(Plan.empty(num_arms), "failed", error="no 'trajectory_steps_meters' object in the reply")
    raw_schedule = _find_key(obj, "schedule")
    sched_by_arm: dict[int, Any] = {}
    if isinstance(raw_schedule, dict):
        for k in sorted((k for k in raw_schedule if isinstance(k, str)), key=str):
            idx = arm_index(k)
            if idx is not None and idx not in sched_by_arm:
                sched_by_arm[idx] = raw_schedule[k]

    per_arm: list[list[Point]] = [[] for _ in range(num_arms)]
    per_sched: list[list[float]] = [[] for _ in range(num_arms)]
    schedule_ok = [True] * num_arms
    taken: set[int] = set()
    dropped_wp = dropped_arms = dropped_sched = 0
    # Sorted keys: the result never depends on the order of keys in the JSON text.
    for key in sorted((k for k in steps if isinstance(k, str)), key=str):
        idx = arm_index(key)
        entry = steps[key]
        if idx is None or not (1 <= idx <= num_arms) or idx in taken or not isinstance(entry, list):
            dropped_arms += 1
            if isinstance(entry, list):
                dropped_wp += len(entry)
            continue
        taken.add(idx)
        sched = sched_by_arm.get(idx)
        aligned = isinstance(sched, list) and len(sched) == len(entry)
        if sched is not None and not aligned:
            schedule_ok[idx - 1] = False
        for j, item in enumerate(entry):
            wp = _as_waypoint(item)
            if wp is None:
                dropped_wp += 1
                continue
            per_arm[idx - 1].append(wp)
            if aligned:
                assert isinstance(sched, list)
                start = sched[j]
                if _is_number(start) and start >= 0:
                    per_sched[idx - 1].append(float(start))
                else:
                    schedule_ok[idx - 1] = False
    schedule: tuple[tuple[float, ...], ...] | None = None
    if sched_by_arm:
        arms_sched: list[tuple[float, ...]] = []
        for a in range(num_arms):
            if schedule_ok[a] and len(per_sched[a]) == len(per_arm[a]):
                arms_sched.append(tuple(per_sched[a]))
            else:
                # An unusable schedule entry falls back to "as soon as it can" for that arm.
                dropped_sched += 1
                arms_sched.append(tuple(0.0 for _ in per_arm[a]))
        schedule = tuple(arms_sched)
    reasoning = _find_key(obj, "reasoning")
    meta = _find_key(obj, "workspace_metadata")
    order = _find_key(obj, "picking_order")
    plan = Plan(
        num_arms,
        tuple(tuple(w) for w in per_arm),
        schedule,
        picking_order=order if isinstance(order, dict) else {},
        workspace_metadata=meta if isinstance(meta, dict) else {},
        reasoning=reasoning if isinstance(reasoning, str) else "",
    )
    return ParseResult(plan, "ok", dropped_wp, dropped_arms, dropped_sched)


def _candidates(text: str) -> list[int]:
    out: list[int] = []
    start = 0
    while len(out) < MAX_CANDIDATES:
        i = text.find("{", start)
        if i < 0:
            break
        out.append(i)
        start = i + 1
    return out


def _strict_objects(text: str) -> list[Any]:
    """Strictly valid JSON objects found in the text, outermost first."""
    decoder = json.JSONDecoder()
    found = []
    pos_end = -1
    for i in _candidates(text):
        if i < pos_end:
            continue  # inside an object already found
        try:
            obj, end = decoder.raw_decode(text, i)
        except (ValueError, RecursionError):
            continue
        if isinstance(obj, dict):
            found.append(obj)
            pos_end = end
    return found


def _has_steps(obj: Any) -> bool:
    return isinstance(obj, dict) and isinstance(_find_key(obj, "trajectory_steps_meters"), dict)


def parse_reply(text: Any, num_arms: int) -> ParseResult:
    """Parse any reply text into a plan. Never raises on model output."""
    if num_arms < 1:
        raise ValueError("num_arms must be at least 1")
    try:
        return _parse(text, num_arms)
    except Exception as exc:  # parsing must never raise on model output
        return ParseResult(Plan.empty(num_arms), "failed", error=f"unparsable reply ({type(exc).__name__})")


def _parse(text: Any, num_arms: int) -> ParseResult:
    if isinstance(text, bytes):
        text = text.decode("utf-8", errors="replace")
    if not isinstance(text, str):
        return ParseResult(Plan.empty(num_arms), "failed", error="reply is not text")
    text = text[:MAX_REPLY_CHARS].replace("\x00", "")
    if "{" not in text:
        return ParseResult(Plan.empty(num_arms), "failed", error="no JSON object in the reply")

    strict = _strict_objects(text)
    for obj in strict:
        if _has_steps(obj):
            return plan_from_object(obj, num_arms)

    repaired = _repair(text)
    if isinstance(repaired, list):
        repaired = next((o for o in repaired if _has_steps(o)), None)
    if repaired is not None and _has_steps(repaired):
        res = plan_from_object(repaired, num_arms)
        return ParseResult(res.plan, "repaired", res.dropped_waypoints, res.dropped_arms, res.dropped_schedule)
    if strict:
        return plan_from_object(strict[0], num_arms)
    return ParseResult(Plan.empty(num_arms), "failed", error="no parsable JSON object in the reply")


def _repair(text: str) -> Any:
    """Repair the text from its first '{' (fences removed) with json-repair."""
    import json_repair

    body = _FENCE.sub("", text)
    start = body.find("{")
    if start < 0:
        return None
    try:
        return json_repair.loads(body[start:])
    except Exception:
        return None


def load_plan_json(obj: Mapping[str, Any] | Sequence[Any], num_arms: int) -> ParseResult:
    """A plan from an already decoded JSON value (e.g. a planner's output file)."""
    return parse_reply(json.dumps(obj), num_arms)
