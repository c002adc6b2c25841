"""Structured outputs: the JSON schema of the plan format (docs/spec.md section 4) for a given
arm count, and the response formats a model sample may ask for.

`free` is the paper's setting: the prompt asks for JSON and the reply is free text. With
`json_schema` the provider is asked to constrain the reply to `plan_schema(arms)`: OpenAI's
strict `json_schema` response format (and the same `response_format` on OpenAI-compatible
servers, whose guided decoding reads it), Gemini's response JSON schema, and Anthropic tool use
with the schema as the forced tool's input schema. The schema spells out `Arm_1` ... `Arm_N`
(OpenAI's strict mode needs every property named, required, and no others), so it is made once
per arm count.
"""

from __future__ import annotations

import copy
import functools
from typing import Any, Literal

ResponseFormat = Literal["free", "json_schema"]
RESPONSE_FORMATS: tuple[ResponseFormat, ...] = ("free", "json_schema")
SCHEMA_NAME = "harvest_plan"  # the schema's name (OpenAI) and the forced tool's name (Anthropic)
SCHEMA_DESCRIPTION = "The multi-arm harvesting plan: per arm, the picking order and the [x, y, z] waypoints in metres."


def _arms_object(arms: int, item: dict[str, Any]) -> dict[str, Any]:
    names = [f"Arm_{k}" for k in range(1, arms + 1)]
    return {
        "type": "object",
        "properties": {n: {"type": "array", "items": copy.deepcopy(item)} for n in names},
        "required": names,
        "additionalProperties": False,
    }


@functools.cache
def _schema(arms: int) -> dict[str, Any]:
    waypoint = {"type": "array", "items": {"type": "number"}, "minItems": 3, "maxItems": 3}
    return {
        "type": "object",
        "properties": {
            "workspace_metadata": {
                "type": "object",
                "properties": {"detected_width_m": {"type": "number"}, "num_arms": {"type": "integer"}},
                "required": ["detected_width_m", "num_arms"],
                "additionalProperties": False,
            },
            "picking_order": _arms_object(arms, {"type": "string"}),
            "trajectory_steps_meters": _arms_object(arms, waypoint),
            "reasoning": {"type": "string"},
        },
        "required": ["workspace_metadata", "picking_order", "trajectory_steps_meters", "reasoning"],
        "additionalProperties": False,
    }


def plan_schema(arms: int) -> dict[str, Any]:
    """The plan's JSON schema for `arms` arms (a fresh copy: callers may not share it)."""
    if arms < 1:
        raise ValueError(f"a plan schema needs at least one arm, got {arms}")
    return copy.deepcopy(_schema(arms))
