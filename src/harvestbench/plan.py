"""Plans in the paper's JSON schema (docs/spec.md section 4) and the parsing of any reply text into one.

`parse_reply` never raises: text with no usable plan gives a `failed` parse, which
scores as an empty plan.
"""

from __future__ import annotations

import json
import math
import re
from collections.abc import Mapping
from dataclasses import dataclass, field, replace
from typing import Any, Literal

import numpy as np

from harvestbench.robot import Point

ParseStatus = Literal["ok", "repaired", "truncated", "failed"]
PARSE_STATUSES: tuple[ParseStatus, ...] = ("ok", "repaired", "truncated", "failed")

# "arm", at most one separator (space, underscore or hyphen), one plain ASCII integer.
_ARM_KEY = re.compile(r"arm[ _-]?([0-9]{1,6})", re.IGNORECASE | re.ASCII)
_FENCE = re.compile(r"```[A-Za-z0-9_-]*")
MAX_REPLY_CHARS = 2_000_000
"""Replies longer than this are cut here and get the parse status `truncated`."""
MAX_CANDIDATES = 64
"""At most this many '{' positions are tried as the start of a strict JSON object."""
STRICT_SCAN_BUDGET = MAX_REPLY_CHARS
"""Characters the strict decoder may scan over all candidates together (bounds the time)."""
MAX_REPAIR_CHARS = 50_000
"""The repair step sees at most this many characters from the first '{'."""
MAX_REPAIR_DEPTH = 32
"""... and is cut where bracket nesting would exceed this depth (a plan needs 4)."""
MAX_COORD_M = 1000.0
"""A waypoint coordinate must be a finite number of magnitude at most this (docs/spec.md section 4)."""
MAX_SCHEDULE_S = 1e6
"""A schedule start beyond this many seconds is unusable (the arm runs as soon as it can)."""
MAX_PLAN_WAYPOINTS = 10_000
"""Entries read per plan (ext): each arm's list is read up to MAX_PLAN_WAYPOINTS // M entries;
the rest are dropped and counted. No scene needs more; it bounds the time of scoring."""
_MAX_INT_DIGITS = 30
_SAFE_DEPTH = 64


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
    """1-based arm index of a key such as `Arm_2`, `arm 2`, `ARM-2`, `arm2`; None if not an arm key.

    What follows the word must be one plain positive integer (ASCII digits) after at most one
    separator: `Arm_-2`, `Arm_1.5`, `arm 1 2` are not arm keys (docs/spec.md section 4)."""
    if not isinstance(key, str):
        return None
    m = _ARM_KEY.fullmatch(key.strip())
    return int(m.group(1)) if m else None


def max_entries_per_arm(num_arms: int) -> int:
    """How many entries of one arm's waypoint list are read (MAX_PLAN_WAYPOINTS shared out)."""
    return max(1, MAX_PLAN_WAYPOINTS // num_arms)


def _is_number(v: Any, bound: float = MAX_COORD_M) -> bool:
    """A JSON number (not a boolean) that is finite and of magnitude at most `bound`.

    Integers are compared as integers: a 310-digit integer does not fit a float, and
    converting it would raise."""
    if isinstance(v, bool):
        return False
    if isinstance(v, int):
        return -bound <= v <= bound
    return isinstance(v, float) and math.isfinite(v) and abs(v) <= bound


def _as_waypoint(item: Any) -> Point | None:
    if isinstance(item, list | tuple) and len(item) == 3:
        x, y, z = item
        # The usual entry, three plain floats in range, first (a NaN or infinity fails the bounds).
        if type(x) is float and type(y) is float and type(z) is float:
            m = MAX_COORD_M
            if -m <= x <= m and -m <= y <= m and -m <= z <= m:
                return (x, y, z)
        if _is_number(x) and _is_number(y) and _is_number(z):
            return (float(x), float(y), float(z))
    return None


def _json_safe(v: Any, depth: int = 0) -> Any:
    """A copy of a decoded JSON value that strict JSON can write: non-finite floats, integers
    too long for a float and values nested deeper than 64 levels become null."""
    if v is None or isinstance(v, bool | str):
        return v
    if isinstance(v, int):
        if -(10**15) <= v <= 10**15:
            return v
        try:
            f = float(v)
        except OverflowError:
            return None
        return f if math.isfinite(f) else None
    if isinstance(v, float):
        return v if math.isfinite(v) else None
    if depth >= _SAFE_DEPTH:
        return None
    if isinstance(v, dict):
        return {str(k): _json_safe(x, depth + 1) for k, x in v.items()}
    if isinstance(v, list | tuple):
        return [_json_safe(x, depth + 1) for x in v]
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
        cap = max_entries_per_arm(num_arms)
        if len(entry) > cap:
            dropped_wp += len(entry) - cap
            entry = entry[:cap]
        for j, item in enumerate(entry):
            wp = _as_waypoint(item)
            if wp is None:
                dropped_wp += 1
                continue
            per_arm[idx - 1].append(wp)
            if aligned:
                assert isinstance(sched, list)
                start = sched[j]
                if _is_number(start, MAX_SCHEDULE_S) and start >= 0:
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
        picking_order=_json_safe(order) if isinstance(order, dict) else {},
        workspace_metadata=_json_safe(meta) if isinstance(meta, dict) else {},
        reasoning=reasoning if isinstance(reasoning, str) else "",
    )
    return ParseResult(plan, "ok", dropped_wp, dropped_arms, dropped_sched)


def _parse_int(digits: str) -> int | float:
    """Integers of JSON text; a very long one becomes a float (inf beyond 309 digits), since
    Python refuses to convert integers of more than 4300 digits and floats cannot hold them."""
    return int(digits) if len(digits) <= _MAX_INT_DIGITS else float(digits)


_DECODER_FAST = json.JSONDecoder()
_DECODER_SAFE = json.JSONDecoder(parse_int=_parse_int)  # a Python call per integer: only when needed


def _raw_decode(text: str, i: int) -> tuple[Any, int]:
    """json's raw_decode at C speed; again with the integer hook when an integer was too long
    for Python to convert (that is a ValueError but not a JSONDecodeError)."""
    try:
        return _DECODER_FAST.raw_decode(text, i)
    except json.JSONDecodeError:
        raise
    except ValueError:
        return _DECODER_SAFE.raw_decode(text, i)


def _strict_objects(text: str) -> tuple[list[Any], int | None]:
    """Strictly valid JSON objects found in the text, outermost first.

    At most MAX_CANDIDATES '{' positions are tried, and the decoder scans at most
    STRICT_SCAN_BUDGET characters over all of them (a failed try counts up to where it
    failed), so nested unclosed values cannot make this quadratic. Also returns where the first
    try that ran into the end of the text started (a truncated object), if any."""
    found = []
    pos_end = -1
    budget = STRICT_SCAN_BUDGET
    start = 0
    tries = 0
    truncated: int | None = None
    while tries < MAX_CANDIDATES and budget > 0:
        i = text.find("{", start)
        if i < 0:
            break
        start = i + 1
        if i < pos_end:
            continue  # inside an object already found
        tries += 1
        try:
            obj, end = _raw_decode(text, i)
        except json.JSONDecodeError as exc:
            budget -= max(exc.pos - i, 1)
            if truncated is None and exc.pos >= len(text) - 1:
                truncated = i
            continue
        except (ValueError, RecursionError):
            budget -= len(text) - i
            continue
        budget -= end - i
        if isinstance(obj, dict):
            found.append(obj)
            pos_end = end
    return found, truncated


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
    res = _parse_text(text[:MAX_REPLY_CHARS].replace("\x00", ""), num_arms)
    if len(text) > MAX_REPLY_CHARS and res.status != "failed":
        # Whatever was read, the reply did not fit: its own kind of parse, not a repair.
        return replace(res, status="truncated", error=f"reply longer than {MAX_REPLY_CHARS} characters, cut there")
    return res


def _parse_text(text: str, num_arms: int) -> ParseResult:
    if "{" not in text:
        return ParseResult(Plan.empty(num_arms), "failed", error="no JSON object in the reply")

    strict, truncated = _strict_objects(text)
    for obj in strict:
        if _has_steps(obj):
            return plan_from_object(obj, num_arms)

    repaired = _repair(text, truncated)
    if isinstance(repaired, list):
        repaired = next((o for o in repaired if _has_steps(o)), None)
    if repaired is not None and _has_steps(repaired):
        return replace(plan_from_object(repaired, num_arms), status="repaired")
    if strict:
        return plan_from_object(strict[0], num_arms)
    return ParseResult(Plan.empty(num_arms), "failed", error="no parsable JSON object in the reply")


def repair_window(text: str) -> str:
    """What the repair step sees: from the first '{' (fences removed), at most MAX_REPAIR_CHARS
    characters, cut before the first bracket that would nest deeper than MAX_REPAIR_DEPTH.

    Nesting is counted over '{' '[' '}' ']' without regard to strings (a pre-scan in numpy;
    brackets inside strings of a real plan are few and balanced). The repair library's time
    grows with the nesting depth and the length it sees; both are bounded here, and a cut
    text is simply a truncated tail to it."""
    body = _FENCE.sub("", text)
    start = body.find("{")
    if start < 0:
        return ""
    window = body[start : start + MAX_REPAIR_CHARS]
    codes = np.frombuffer(window.encode("utf-32-le", errors="replace"), dtype=np.uint32)
    step = np.zeros(codes.shape, dtype=np.int32)
    step[(codes == 0x7B) | (codes == 0x5B)] = 1
    step[(codes == 0x7D) | (codes == 0x5D)] = -1
    too_deep = np.flatnonzero(np.cumsum(step) > MAX_REPAIR_DEPTH)
    if too_deep.size:
        window = window[: int(too_deep[0])]
    return window


_TRAILING_COMMA = re.compile(r",(\s*[\]}])")


def _closers(prefix: str) -> str | None:
    """The brackets that close every bracket still open at the end of `prefix` (strings not
    regarded, as in `repair_window`); None when none is open or too many are."""
    codes = np.frombuffer(prefix.encode("utf-32-le", errors="replace"), dtype=np.uint32)
    is_open = (codes == 0x7B) | (codes == 0x5B)
    step = is_open.astype(np.int32) - ((codes == 0x7D) | (codes == 0x5D)).astype(np.int32)
    depth = np.cumsum(step)
    final = int(depth[-1]) if depth.size else 0
    if final <= 0 or final > MAX_REPAIR_DEPTH or int(depth.min()) < 0:
        return None
    opens = np.flatnonzero(is_open)
    levels = depth[opens]
    out = []
    for level in range(final, 0, -1):
        # The last bracket that opened this level is the one still open at the end.
        at = opens[levels == level]
        out.append("}" if codes[at[-1]] == 0x7B else "]")
    return "".join(out)


def _fast_repair(text: str, truncated: int | None = None) -> Any:
    """The common breakage of a long reply, at the JSON decoder's speed: trailing commas
    removed, and a truncated tail cut after its last complete array and closed. For replies
    longer than the repair window; None when that gives no object with a plan.

    Like `_strict_objects`, '{' positions are tried in turn within the same scan budget; a try
    that runs into the end of the text is the truncated plan and gets its tail closed. Without
    trailing commas the strict scan has tried the same text already: only the tail of the
    truncated object it found (`truncated`, its start) is closed, with no second scan."""
    if not _TRAILING_COMMA.search(text):
        closed = None if truncated is None else _close_tail(text[truncated:])
        return closed if _has_steps(closed) else None
    body = _TRAILING_COMMA.sub(r"\1", _FENCE.sub("", text))
    budget = STRICT_SCAN_BUDGET
    start = 0
    for _ in range(MAX_CANDIDATES):
        i = body.find("{", start)
        if i < 0 or budget <= 0:
            return None
        start = i + 1
        try:
            obj, end = _raw_decode(body, i)
        except json.JSONDecodeError as exc:
            budget -= max(exc.pos - i, 1)
            if exc.pos < len(body) - 1:
                continue  # broken here, not truncated: the next '{' may start the plan
            closed = _close_tail(body[i:])
            return closed if _has_steps(closed) else None
        except (ValueError, RecursionError):
            return None
        budget -= end - i
        if _has_steps(obj):
            return obj
        start = end
    return None


def _close_tail(body: str) -> Any:
    """A truncated JSON text cut after one of its last complete arrays and closed; or None."""
    cut = len(body)
    for _ in range(4):
        cut = body.rfind("]", 0, cut)
        if cut < 0:
            return None
        closers = _closers(body[: cut + 1])
        if closers is None:
            continue
        try:
            return _raw_decode(body[: cut + 1] + closers, 0)[0]
        except (ValueError, RecursionError):
            continue
    return None


def _repair(text: str, truncated: int | None = None) -> Any:
    """Repair the text: json-repair on the bounded window; for a text longer than the window,
    first the fast repair of trailing commas and a truncated tail (see `_fast_repair`)."""
    import json_repair

    window = repair_window(text)
    if not window:
        return None
    if len(window) >= MAX_REPAIR_CHARS:
        fast = _fast_repair(text, truncated)
        if _has_steps(fast):
            return fast
    try:
        return json_repair.loads(window)
    except Exception:
        return None
