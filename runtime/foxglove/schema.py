"""JSON Schemas of the bus messages, in the subset of JSON Schema that Foxglove reads.

Foxglove decodes JSON channels by their JSON Schema (encoding ``jsonschema``) and turns
the schema into field lists for its panels. Its reader accepts less than JSON Schema
allows: every property needs a plain ``type`` (boolean, string, number, integer, object,
array); objects need ``properties``; arrays need ``items`` with a ``type``; it does not
follow ``$ref`` and rejects ``anyOf``, tuples (``prefixItems``) and ``null``.

``json_schema(kind)`` therefore starts from ``msgspec.json.schema_components`` (the
schema msgspec derives from the Struct, never written by hand) and rewrites it into that
subset: references inlined, ``X | None`` as ``X`` (``to_json`` leaves a ``None`` out, and
decoding gives it back as the default), string enums typed ``string``, a tuple
as an array of its item type, a map as an object with no fixed properties (its values'
schema stays in ``additionalProperties``, which generic validators still check).

``to_json(msg)`` / ``from_json(data)`` are the encoding that goes with it: the message's
msgspec JSON form, ``kind`` tag included, so one decoder reads every channel back.
"""

from __future__ import annotations

import functools
import typing
from typing import Any

import msgspec

from mrta.runtime import messages as m

# The schema name on every mrta channel: "mrta.ResourceReading", ... (Foxglove shows it).
PREFIX = "mrta."

_TYPES = {"boolean", "string", "number", "integer", "object", "array"}
_json_decoder = msgspec.json.Decoder(m.Message)


def kinds() -> dict[str, type[msgspec.Struct]]:
    """Every message kind on the bus, by its tag (the class name)."""
    return {cls.__name__: cls for cls in typing.get_args(m.Message)}


@functools.cache
def _components() -> dict[str, dict[str, Any]]:
    _, components = msgspec.json.schema_components(tuple(kinds().values()), ref_template="#/$defs/{name}")
    return components


def schema_name(kind: str) -> str:
    return PREFIX + kind


def json_schema(kind: str) -> dict[str, Any]:
    """The Foxglove-readable JSON Schema of message kind ``kind`` (``"RobotState"``)."""
    components = _components()
    if kind not in components:
        raise KeyError(f"no message kind {kind!r}; known: {', '.join(sorted(kinds()))}")
    schema = _rewrite(components[kind], components)
    schema["title"] = schema_name(kind)
    return schema


def _rewrite(node: Any, components: dict[str, dict[str, Any]]) -> dict[str, Any]:
    if not isinstance(node, dict):
        return {"type": "string"}  # `items: false` and the like: nothing better to say
    if "$ref" in node:
        return _rewrite(components[node["$ref"].rsplit("/", 1)[-1]], components)
    if "anyOf" in node:
        # Optional fields: keep the non-null alternative; Foxglove tolerates a null value.
        options = [o for o in node["anyOf"] if o.get("type") != "null"]
        out = _rewrite(options[0] if options else {"type": "string"}, components)
        return {**out, **_annotations(node)}
    out = _annotations(node)
    kind = node.get("type")
    if "enum" in node and kind is None:
        values = node["enum"]
        kind = "string" if all(isinstance(v, str) for v in values) else "number"
        out["enum"] = values
    if kind == "object":
        props = node.get("properties", {})
        out["type"] = "object"
        out["properties"] = {name: _rewrite(sub, components) for name, sub in props.items()}
        if node.get("required"):
            out["required"] = list(node["required"])
        extra = node.get("additionalProperties")
        if isinstance(extra, dict):
            out["additionalProperties"] = _rewrite(extra, components)
    elif kind == "array":
        out["type"] = "array"
        if "prefixItems" in node:
            items = [_rewrite(p, components) for p in node["prefixItems"]]
            same = all(i.get("type") == items[0].get("type") for i in items)
            out["items"] = items[0] if items and same else {"type": "string"}
            out["minItems"] = out["maxItems"] = len(items)
        else:
            out["items"] = _rewrite(node.get("items", {"type": "string"}), components)
    elif kind in _TYPES:
        out["type"] = kind
    elif "type" not in out:
        out["type"] = "string"
    return out


def _annotations(node: dict[str, Any]) -> dict[str, Any]:
    return {k: node[k] for k in ("description", "default", "enum", "minimum") if k in node}


def to_json(message: msgspec.Struct) -> bytes:
    """The message as JSON; an optional field left at ``None`` is omitted (Foxglove has no null)."""
    optional = _nullable_fields(type(message))
    if not optional:
        return msgspec.json.encode(message)
    doc = msgspec.to_builtins(message)
    for name in optional:
        if doc.get(name, 0) is None:
            del doc[name]  # decoding gives the default back: None
    return msgspec.json.encode(doc)


@functools.cache
def _nullable_fields(cls: type[msgspec.Struct]) -> tuple[str, ...]:
    return tuple(f.encode_name for f in msgspec.structs.fields(cls) if f.default is None)


def from_json(data: bytes) -> m.Message:
    """A message back from its JSON form; raises ``msgspec.DecodeError`` / ``ValidationError``."""
    return _json_decoder.decode(data)


def foxglove_readable(schema: dict[str, Any], path: str = "") -> list[str]:
    """What Foxglove's JSON Schema reader would reject in ``schema`` (empty: it reads it).

    The rules of Foxglove's reader, restated so that a test can hold every schema to them.
    """
    problems: list[str] = []
    if schema.get("type") != "object" or not isinstance(schema.get("properties"), dict):
        return [f"{path or '<root>'}: expected an object with properties"]
    for name, sub in schema["properties"].items():
        where = f"{path}.{name}" if path else name
        kind = sub.get("type")
        if kind not in _TYPES:
            problems.append(f"{where}: type {kind!r}")
        elif kind == "object":
            problems += foxglove_readable(sub, where)
        elif kind == "array":
            item = sub.get("items")
            if not isinstance(item, dict) or item.get("type") not in _TYPES:
                problems.append(f"{where}[]: item type {item!r}")
            elif item["type"] == "object":
                problems += foxglove_readable(item, where + "[]")
            elif item["type"] == "array":
                problems.append(f"{where}[]: arrays of arrays")
    return problems
