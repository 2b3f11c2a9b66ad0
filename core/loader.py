"""Reading and validating site files.

``load_world(path)`` reads a TOML file (and the files its ``include`` list names,
relative to it), decodes it into a ``World`` and checks everything the schema alone
cannot: ids, references between tables, thresholds, capabilities, the environment LTL.
Every problem raises ``WorldError(file, where, message)``; the message says what to do.

This module and ``apply_overrides`` are the only parts of ``mrta.core`` that touch
files or user text; everything else takes a validated ``World``.
"""

from __future__ import annotations

import re
import tomllib
from collections.abc import Iterable, Mapping
from pathlib import Path
from typing import Any

import msgspec

from mrta.core import ltl, robot_table
from mrta.core.errors import LTLError, OverrideError, WorldError
from mrta.core.world import World, all_good, value_problem

WORLD_FILE = "world.toml"


def resolve_world_path(path: str | Path) -> Path:
    """Accept a site file or a folder holding ``world.toml``."""
    p = Path(path)
    if p.is_dir():
        p = p / WORLD_FILE
    if not p.exists():
        hint = f" (a folder must hold {WORLD_FILE})" if Path(path).is_dir() else ""
        raise WorldError(str(path), "", f"no such site file{hint}; pass a TOML file or a site folder")
    return p


def load_world(path: str | Path) -> World:
    """Read, merge includes, decode and validate a site file."""
    file = resolve_world_path(path)
    raw = _read_with_includes(file, seen=())
    return world_from_dict(raw, source=str(file))


def world_from_toml(text: str, source: str = "<string>") -> World:
    try:
        raw = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise WorldError(source, "", f"not valid TOML: {exc}") from None
    return world_from_dict(raw, source=source)


def world_from_dict(raw: Mapping[str, Any], source: str = "<dict>") -> World:
    try:
        world = msgspec.convert(dict(raw), World, strict=False)
    except msgspec.ValidationError as exc:
        raise WorldError(source, *explain_validation(str(exc))) from None
    world = msgspec.structs.replace(world, source=source)
    validate(world)
    return world


# --- reading --------------------------------------------------------------------------


def _read_with_includes(file: Path, seen: tuple[Path, ...]) -> dict[str, Any]:
    if file.resolve() in seen:
        raise WorldError(str(seen[-1]), "include", f"{file} includes itself in a cycle; remove one include")
    try:
        raw = tomllib.loads(file.read_text(encoding="utf-8"))
    except OSError as exc:
        raise WorldError(str(file), "", f"cannot read: {exc.strerror}") from None
    except UnicodeDecodeError as exc:
        raise WorldError(
            str(file), "", f"not a text file (byte {exc.start} is not UTF-8); a site file is TOML text"
        ) from None
    except tomllib.TOMLDecodeError as exc:
        raise WorldError(str(file), "", f"not valid TOML: {exc}") from None
    raw = robot_table.read_tables(raw, file)  # [[robot_tables]]: CSV files relative to this one
    includes = raw.get("include", [])
    if not isinstance(includes, list) or not all(isinstance(i, str) for i in includes):
        raise WorldError(str(file), "include", 'must be a list of file names, e.g. include = ["fleet.toml"]')
    for name in includes:
        other = file.parent / name
        if not other.exists():
            raise WorldError(str(file), "include", f"included file {name!r} not found next to it")
        raw = _merge(raw, _read_with_includes(other, seen + (file.resolve(),)))
    raw.pop("include", None)
    return raw


def _merge(base: dict[str, Any], extra: dict[str, Any]) -> dict[str, Any]:
    """Arrays of tables concatenate; tables merge, the including file winning on scalars."""
    out = dict(extra)
    for key, value in base.items():
        if key in out and isinstance(value, list) and isinstance(out[key], list):
            out[key] = out[key] + value
        elif key in out and isinstance(value, dict) and isinstance(out[key], dict):
            out[key] = _merge(value, out[key])
        else:
            out[key] = value
    return out


_PATH = re.compile(r" - at `\$(?P<path>[^`]*)`$")


def explain_validation(message: str) -> tuple[str, str]:
    """Turn msgspec's ``... - at `$.regions[0].center``` into (where, what to do)."""
    where = ""
    match = _PATH.search(message)
    if match:
        where = match.group("path").lstrip(".")
        message = message[: match.start()]
    unknown = re.match(r"Object contains unknown field `(?P<f>[^`]+)`", message)
    if unknown:
        field = unknown.group("f")
        where = f"{where}.{field}" if where else field
        return where, f"unknown key {field!r}; check its spelling against docs/world.md"
    missing = re.match(r"Object missing required field `(?P<f>[^`]+)`", message)
    if missing:
        field = missing.group("f")
        where = f"{where}.{field}" if where else field
        return where, f"required key {field!r} is missing; add it"
    return where or "(top level)", f"{message[0].lower()}{message[1:]}" if message else "invalid value"


# --- checks -----------------------------------------------------------------------------


def validate(world: World) -> None:
    """Raise ``WorldError`` on the first problem a schema cannot see."""
    src = world.source
    _check_numbers(world)
    resources = _unique(src, "resources", [r.name for r in world.resources], "name")
    regions = _unique(src, "regions", [r.id for r in world.regions], "id")
    _unique(src, "robots", [r.id for r in world.robots], "id")
    if not world.regions:
        raise WorldError(src, "regions", "a site needs at least one region; add a [[regions]] table")

    for i, declared in enumerate(world.resources):
        if not declared.name.isidentifier():
            raise WorldError(
                src, f"resources[{i}].name", f"{declared.name!r} must be a plain identifier (letters, digits, _)"
            )

    for i, region in enumerate(world.regions):
        where = f"regions[{i}] ({region.id})"
        if not re.fullmatch(r"[a-z][a-z0-9_]*", region.id):
            raise WorldError(src, f"regions[{i}].id", f"{region.id!r} must be a lower-case identifier such as 'p1'")
        for res, amount in region.resources.items():
            if res not in resources:
                raise WorldError(
                    src, f"{where}.resources.{res}", f"unknown resource {res!r}; declare it in [[resources]]"
                )
            if amount < 0:
                raise WorldError(src, f"{where}.resources.{res}", f"amount {amount} is negative; use 0 or more")
        for res in region.thresholds:
            if res not in resources:
                raise WorldError(
                    src, f"{where}.thresholds.{res}", f"unknown resource {res!r}; declare it in [[resources]]"
                )
            if res not in region.resources:
                raise WorldError(
                    src,
                    f"{where}.thresholds.{res}",
                    f"threshold on {res!r}, which the region cannot hold; add {res} = <amount> to its resources",
                )

    def region_ref(table: str, i: int, field: str, rid: str) -> None:
        if rid not in regions:
            raise WorldError(src, f"{table}[{i}].{field}", f"unknown region {rid!r}; known regions: {_names(regions)}")

    def resource_ref(table: str, i: int, field: str, name: str) -> None:
        if name not in resources:
            raise WorldError(src, f"{table}[{i}].{field}", f"unknown resource {name!r}; known: {_names(resources)}")

    for i, s in enumerate(world.suppliers):
        region_ref("suppliers", i, "region", s.region)
        resource_ref("suppliers", i, "resource", s.resource)
        if s.resource not in world.region(s.region).resources:
            raise WorldError(
                src,
                f"suppliers[{i}]",
                f"{s.region} supplies {s.resource} but holds none; add it to that region's resources",
            )
        if s.keep < 0:
            raise WorldError(src, f"suppliers[{i}].keep", "must be 0 or more")
    for i, a in enumerate(world.acceptors):
        region_ref("acceptors", i, "region", a.region)
        resource_ref("acceptors", i, "resource", a.resource)
        if a.capacity is not None and a.capacity < 0:
            raise WorldError(src, f"acceptors[{i}].capacity", "must be 0 or more (or left out for no limit)")
    for i, c in enumerate(world.converters):
        region_ref("converters", i, "region", c.region)
        resource_ref("converters", i, "input", c.input)
        resource_ref("converters", i, "output", c.output)
        if c.ratio <= 0:
            raise WorldError(src, f"converters[{i}].ratio", "must be greater than 0")
        if c.input not in world.region(c.region).resources:
            raise WorldError(
                src,
                f"converters[{i}]",
                f"{c.region} converts {c.input} but holds none; add it to that region's resources",
            )
    for i, rule in enumerate(world.rules):
        region_ref("rules", i, "visit", rule.visit)
        if (rule.before_fetching is None) == (rule.before_visiting is None):
            raise WorldError(
                src, f"rules[{i}]", "give exactly one of before_fetching = <resource> or before_visiting = <region>"
            )
        if rule.before_fetching is not None:
            resource_ref("rules", i, "before_fetching", rule.before_fetching)
        if rule.before_visiting is not None:
            region_ref("rules", i, "before_visiting", rule.before_visiting)

    capabilities = {r.capability_name for r in world.resources}
    for i, robot in enumerate(world.robots):
        where = f"robots[{i}] ({robot.id})"
        if robot.speed <= 0:
            raise WorldError(src, f"{where}.speed", f"speed {robot.speed} must be greater than 0")
        _check_capabilities(src, where, robot.capabilities, capabilities)
    for i, fleet in enumerate(world.fleets):
        where = f"fleets[{i}]"
        if fleet.count < 1:
            raise WorldError(src, f"{where}.count", "must be at least 1")
        if not 0 < fleet.speed[0] <= fleet.speed[1]:
            raise WorldError(src, f"{where}.speed", "must be [low, high] with 0 < low <= high")
        for name, (lo, hi) in fleet.capabilities.items():
            _check_capabilities(src, where, {name: lo}, capabilities)
            if hi < lo:
                raise WorldError(src, f"{where}.capabilities.{name}", "must be [low, high] with low <= high")
        if any(lo > hi for lo, hi in zip(fleet.spawn.min, fleet.spawn.max, strict=True)):
            raise WorldError(src, f"{where}.spawn", "min must not exceed max in x or y")
    if world.robot_count == 0:
        raise WorldError(src, "robots", "the site has no robots; add [[robots]] or [[fleets]]")
    fleet_ids = [f.prefix for f in world.fleets]
    if len(set(fleet_ids)) != len(fleet_ids):
        raise WorldError(src, "fleets", "two fleets generate the same ids; give each a distinct id_prefix")

    for i, obstacle in enumerate(world.obstacles):
        if any(lo > hi for lo, hi in zip(obstacle.min, obstacle.max, strict=True)):
            raise WorldError(src, f"obstacles[{i}]", "min must not exceed max in x or y")
        for region in world.regions:
            (x, y), (x0, y0), (x1, y1) = region.center, obstacle.min, obstacle.max
            if x0 < x < x1 and y0 < y < y1:
                raise WorldError(
                    src, f"obstacles[{i}]", f"covers the centre of region {region.id}; robots could never reach it"
                )
    if world.site.standby is not None and world.site.standby not in regions:
        raise WorldError(src, "site.standby", f"unknown region {world.site.standby!r}; known: {_names(regions)}")
    deadline = world.site.plan_deadline
    if deadline is not None and not 0.0 <= deadline <= 3600.0:
        raise WorldError(src, "site.plan_deadline", f"{deadline:g} s is out of range; give seconds from 0 to 3600")
    _validate_environment(world, regions)


# Numbers that are not quantities of the site: any integer is a valid seed.
_UNBOUNDED = {"seed"}


def _check_numbers(world: World) -> None:
    """Every number of the site is finite and at most ``MAX_MAGNITUDE`` in size.

    TOML has ``nan`` and ``inf`` literals, and a sensor-fed include may hold anything; a
    NaN compares false with every threshold, so it would pass every check below and be
    "verified". Signs are checked field by field afterwards.
    """
    for where, value in _numbers(world, ""):
        problem = value_problem(value)
        if problem is not None:
            raise WorldError(world.source, where, problem)


def _numbers(obj: object, where: str) -> Iterable[tuple[str, float]]:
    if isinstance(obj, bool) or obj is None or isinstance(obj, str):
        return
    if isinstance(obj, int | float):
        yield where, obj
    elif isinstance(obj, msgspec.Struct):
        # Paths use the TOML spelling of a field (``class``, not ``robot_class``).
        for name, spelled in zip(obj.__struct_fields__, obj.__struct_encode_fields__, strict=True):
            if name not in _UNBOUNDED:
                yield from _numbers(getattr(obj, name), f"{where}.{spelled}" if where else spelled)
    elif isinstance(obj, dict):
        if all_good(obj.values()):
            return  # a large table (10^4 capabilities per robot) is checked in one pass
        for key, value in obj.items():
            yield from _numbers(value, f"{where}.{key}")
    elif isinstance(obj, list | tuple):
        for i, item in enumerate(obj):
            label = f" ({item.id})" if isinstance(getattr(item, "id", None), str) else ""
            # A pair such as centre = [x, y] reads better as centre[0] than as a table row.
            yield from _numbers(item, f"{where}[{i}]{label}")


def _check_capabilities(src: str, where: str, caps: Mapping[str, float], known: set[str]) -> None:
    if not caps:
        raise WorldError(
            src, f"{where}.capabilities", "a robot needs at least one capability, e.g. { carry_water = 5 }"
        )
    if caps.keys() <= known and min(caps.values()) >= 0:
        return  # the usual case, checked in C: 10^4 capabilities x 10^2 robots took seconds one by one
    for name, value in caps.items():
        if name not in known:
            raise WorldError(
                src,
                f"{where}.capabilities.{name}",
                f"no resource is moved by {name!r}; known capabilities: {_names(known)}",
            )
        if value < 0:
            raise WorldError(src, f"{where}.capabilities.{name}", f"capability {value} is negative; use 0 or more")


def _validate_environment(world: World, regions: set[str]) -> None:
    src, env = world.source, world.environment
    if env.suffix_cycles < 1:
        raise WorldError(src, "environment.suffix_cycles", "n_s must be at least 1")
    if env.verification_cost <= 0:
        raise WorldError(src, "environment.verification_cost", "c_v must be greater than 0")
    if not env.propositions:
        raise WorldError(src, "environment.propositions", 'bind at least one proposition, e.g. pi1 = "p1"')
    for prop, region in env.propositions.items():
        if not re.fullmatch(r"[a-z][a-z0-9_]*", prop):
            raise WorldError(src, f"environment.propositions.{prop}", "must be a lower-case identifier such as 'pi1'")
        if prop in regions:
            raise WorldError(src, f"environment.propositions.{prop}", "clashes with a region id; name it pi<k>")
        if region not in regions:
            raise WorldError(
                src, f"environment.propositions.{prop}", f"bound to unknown region {region!r}; known: {_names(regions)}"
            )
    try:
        ltl.parse(env.ltl, known=set(env.propositions))
    except LTLError as exc:
        raise WorldError(src, "environment.ltl", str(exc)) from None


def _unique(src: str, table: str, values: list[str], field: str) -> set[str]:
    seen: set[str] = set()
    for i, value in enumerate(values):
        if value in seen:
            raise WorldError(src, f"{table}[{i}].{field}", f"duplicate {field} {value!r}; every {field} must be unique")
        seen.add(value)
    return seen


def _names(values: Iterable[str]) -> str:
    return ", ".join(sorted(values)) or "(none)"


# --- overrides from the command line ------------------------------------------------------

_OVERRIDE = re.compile(r"^(?P<region>[^.=\s]+)\.(?P<resource>[^.=\s]+)=(?P<value>.+)$")


def parse_override(text: str, flag: str = "--set") -> tuple[str, str, float]:
    match = _OVERRIDE.match(text.strip())
    if not match:
        raise OverrideError(f"{flag} {text!r}: expected REGION.RESOURCE=VALUE, e.g. {flag} p1.water=3")
    try:
        value = float(match.group("value"))
    except ValueError:
        raise OverrideError(f"{flag} {text!r}: {match.group('value')!r} is not a number") from None
    return match.group("region"), match.group("resource"), value


def apply_overrides(world: World, sets: Iterable[str] = (), thresholds: Iterable[str] = ()) -> World:
    """A copy of ``world`` with readings (``--set``) and thresholds (``--threshold``) replaced."""
    regions = {r.id: r for r in world.regions}
    for flag, items in (("--set", sets), ("--threshold", thresholds)):
        for text in items:
            rid, res, value = parse_override(text, flag)
            problem = value_problem(value, non_negative=flag == "--set")
            if problem is not None:
                raise OverrideError(f"{flag} {text!r}: {problem}")
            if rid not in regions:
                raise OverrideError(f"{flag} {text!r}: unknown region {rid!r}; known: {_names(regions)}")
            if res not in world.resource_by_name:
                raise OverrideError(
                    f"{flag} {text!r}: unknown resource {res!r}; known: {_names(world.resource_by_name)}"
                )
            region = regions[rid]
            if flag == "--set":
                regions[rid] = msgspec.structs.replace(region, resources={**region.resources, res: value})
            else:
                if res not in region.resources:
                    raise OverrideError(f"{flag} {text!r}: {rid} holds no {res}; --set {rid}.{res}=<amount> first")
                regions[rid] = msgspec.structs.replace(region, thresholds={**region.thresholds, res: value})
    return msgspec.structs.replace(world, regions=list(regions.values()))
