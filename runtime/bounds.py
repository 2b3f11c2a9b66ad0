"""Which numbers may travel on the bus: the check ``messages.Decoder`` runs on every message.

A NaN compares false with every threshold and poisons every sum it enters, so one bad
reading is enough to keep a region "broken" (or "verified") for ever. The rules, applied
to every float of a decoded message, whatever its kind:

* no float is NaN or infinite, in any field;
* resource amounts (fields named in ``AMOUNTS``: readings, states, deficits and surpluses,
  capabilities, what a repair delivered or removed, cargo and its accounting) are from 0 (less ``EPSILON``, for
  float rounding) to ``MAX_MAGNITUDE``;
* signed quantities (``SIGNED``: thresholds, positions, an ``add`` disturbance) are at
  most ``MAX_MAGNITUDE`` in magnitude;
* any other float (times, costs, durations) only has to be finite, so a new field of
  the schema never needs an entry here to pass.

A message that breaks a rule is dropped by the decoder and counted under ``bad-value``
with the rule it broke (``ResourceReading.amount: nan is not a number``).
"""

from __future__ import annotations

import math
from typing import Any

import msgspec

from mrta.core.world import EPSILON, MAX_MAGNITUDE, all_good, value_problem

# Field names whose floats (at any depth below them) are resource amounts.
AMOUNTS = frozenset(
    {
        "amount",
        "state",
        "readings",
        "deficits",
        "surpluses",
        "required",
        "capabilities",
        "delivered",
        "removed",
        # cargo on robots and its accounting (docs/semantics.md, "Cargo on a robot that breaks down")
        "cargo",
        "loaded",
        "recovered",
        "lost",
        "carried",
        # what a robot's team loads and unloads at a stop (RobotLeg)
        "team_load",
        "team_unload",
    }
)
# Field names whose floats are signed but bounded.
SIGNED = frozenset({"thresholds", "position", "center"})


def message_problem(message: msgspec.Struct) -> str | None:
    """The first rule ``message`` breaks, as ``Kind.field: why``, or ``None``."""
    return _struct(message, type(message).__name__)


def _struct(obj: msgspec.Struct, where: str) -> str | None:
    for name in obj.__struct_fields__:
        value = getattr(obj, name)
        rule = _rule(obj, name)
        problem = _value(value, f"{where}.{name}", rule)
        if problem is not None:
            return problem
    return None


def _rule(obj: msgspec.Struct, name: str) -> str:
    if name == "amount" and getattr(obj, "mode", "set") == "add":
        return "signed"  # a Disturbance that adds (or takes away) an amount
    if name in AMOUNTS:
        return "amount"
    if name in SIGNED:
        return "signed"
    return "finite"


def _value(value: Any, where: str, rule: str) -> str | None:
    if isinstance(value, float):
        # The common case first and cheap: every message of the site passes through here.
        if rule == "finite":
            return None if math.isfinite(value) else f"{where}: {value} is not finite"
        if -MAX_MAGNITUDE <= value <= MAX_MAGNITUDE and (rule != "amount" or value >= -EPSILON):
            return None  # (NaN fails every comparison and falls through)
        problem = value_problem(value, non_negative=rule == "amount")
        return None if problem is None else f"{where}: {problem}"
    if isinstance(value, str | int | bool) or value is None:
        return None
    if isinstance(value, msgspec.Struct):
        return _struct(value, where)
    if isinstance(value, dict):
        if rule != "finite" and all_good(value.values(), non_negative=rule == "amount"):
            return None  # a table of plain numbers, all good: checked in one pass
        for key, item in value.items():
            problem = _value(item, f"{where}.{key}", rule)
            if problem is not None:
                return problem
    elif isinstance(value, list | tuple):
        for i, item in enumerate(value):
            problem = _value(item, f"{where}[{i}]", rule)
            if problem is not None:
                return problem
    return None
