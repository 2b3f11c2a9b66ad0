"""Scenario files: faults and disturbances at given simulated times, and extra obstacles.

    [scenario]
    name = "paper story"

    [[obstacles]]                 # optional until the site schema has its own
    name = "wall p1|p2"
    min = [4.8, 7.6]
    max = [5.1, 11.0]
    height = 1.0

    [[events]]
    kind = "robot_failure"        # robot_failure | disturbance | supplier_dry
    at = 3.0                      # seconds of simulated time ...
    after_task = "p2"             # ... counted from the start of the first task at p2 (optional)
    robot = "r7"                  # or "any": the first robot of the after_task task

    [[events]]
    kind = "disturbance"          # a region gains (delta > 0) or loses (delta < 0) a resource
    at = 400.0
    region = "p3"
    resource = "water"
    delta = -10.0

    [[events]]
    kind = "supplier_dry"         # the supplier's stock drops to zero
    at = 5.0
    region = "p7"
    resource = "water"

``load_scenario`` raises ``ScenarioError`` naming the file and the field at fault.
"""

from __future__ import annotations

import tomllib
from pathlib import Path
from typing import Any

import msgspec

from mrta.core.errors import InputError
from mrta.core.world import World, value_problem
from mrta.runtime.pybullet_sim.planner import Obstacle

ANY_ROBOT = "any"


class ScenarioError(InputError):
    """A scenario file is malformed: ``file``, ``where`` (``events[1].robot``) and what to do."""

    def __init__(self, file: str, where: str, message: str) -> None:
        self.file, self.where, self.detail = file, where, message
        super().__init__(f"{file}: {where}: {message}" if where else f"{file}: {message}")


class _Event(msgspec.Struct, frozen=True, kw_only=True, forbid_unknown_fields=True, tag_field="kind"):
    at: float
    after_task: str | None = None


class RobotFailure(_Event, tag="robot_failure"):  # type: ignore[misc]
    # A robot id, or "any": the first robot allocated to the ``after_task`` task.
    robot: str


class Disturbance(_Event, tag="disturbance"):  # type: ignore[misc]
    region: str
    resource: str
    delta: float


class SupplierDry(_Event, tag="supplier_dry"):  # type: ignore[misc]
    region: str
    resource: str


ScenarioEvent = RobotFailure | Disturbance | SupplierDry


class _Header(msgspec.Struct, frozen=True, kw_only=True, forbid_unknown_fields=True):
    name: str = ""
    description: str = ""


class _ObstacleSpec(msgspec.Struct, frozen=True, kw_only=True, forbid_unknown_fields=True):
    min: tuple[float, float]
    max: tuple[float, float]
    height: float = 1.0
    name: str = ""


class _File(msgspec.Struct, frozen=True, kw_only=True, forbid_unknown_fields=True):
    scenario: _Header = _Header()
    obstacles: list[_ObstacleSpec] = []
    events: list[ScenarioEvent] = []


class Scenario(msgspec.Struct, frozen=True, kw_only=True):
    name: str = ""
    description: str = ""
    obstacles: tuple[Obstacle, ...] = ()
    events: tuple[ScenarioEvent, ...] = ()
    source: str = ""


def load_scenario(path: str | Path, world: World | None = None) -> Scenario:
    file = Path(path)
    try:
        raw = tomllib.loads(file.read_text(encoding="utf-8"))
    except OSError as exc:
        raise ScenarioError(str(file), "", f"cannot read: {exc.strerror}") from None
    except UnicodeDecodeError:
        raise ScenarioError(str(file), "", "not a text file; a scenario file is TOML") from None
    except tomllib.TOMLDecodeError as exc:
        raise ScenarioError(str(file), "", f"not valid TOML: {exc}") from None
    return scenario_from_dict(raw, source=str(file), world=world)


def scenario_from_dict(raw: dict[str, Any], source: str = "<dict>", world: World | None = None) -> Scenario:
    try:
        parsed = msgspec.convert(raw, _File, strict=False)
    except msgspec.ValidationError as exc:
        raise ScenarioError(source, *_explain(str(exc))) from None
    # NaN, ±inf and absurd numbers never enter the simulated site (mrta.core.world.value_problem).
    numbers = [(f"events[{i}].{f}", getattr(e, f, None)) for i, e in enumerate(parsed.events) for f in ("at", "delta")]
    numbers += [
        (f"obstacles[{i}].{f}", v)
        for i, o in enumerate(parsed.obstacles)
        for f in ("min", "max")
        for v in getattr(o, f)
    ]
    numbers += [(f"obstacles[{i}].height", o.height) for i, o in enumerate(parsed.obstacles)]
    for where, value in numbers:
        problem = None if value is None else value_problem(value)
        if problem is not None:
            raise ScenarioError(source, where, problem)
    obstacles = []
    for i, spec in enumerate(parsed.obstacles):
        try:
            obstacles.append(Obstacle(min=spec.min, max=spec.max, height=spec.height, name=spec.name))
        except ValueError as exc:
            raise ScenarioError(source, f"obstacles[{i}]", str(exc)) from None
    for i, event in enumerate(parsed.events):
        if event.at < 0:
            raise ScenarioError(source, f"events[{i}].at", f"time {event.at} is negative; use seconds >= 0")
    scenario = Scenario(
        name=parsed.scenario.name,
        description=parsed.scenario.description,
        obstacles=tuple(obstacles),
        events=tuple(sorted(parsed.events, key=lambda e: e.at)),
        source=source,
    )
    if world is not None:
        check_against(scenario, world, parsed.events)
    return scenario


def check_against(scenario: Scenario, world: World, events: list[ScenarioEvent] | None = None) -> None:
    """Every robot, region and resource an event names must exist in ``world``."""
    from mrta.core.fleet import fleet_of

    robots = set(fleet_of(world).ids)
    regions = set(world.region_by_id)
    resources = set(world.resource_by_name)
    for i, event in enumerate(events if events is not None else scenario.events):
        where = f"events[{i}]"
        if event.after_task is not None and event.after_task not in regions:
            raise ScenarioError(scenario.source, f"{where}.after_task", _unknown("region", event.after_task, regions))
        if isinstance(event, RobotFailure):
            if event.robot == ANY_ROBOT and event.after_task is None:
                raise ScenarioError(scenario.source, f"{where}.robot", '"any" needs after_task = "<region>"')
            if event.robot not in robots and event.robot != ANY_ROBOT:
                raise ScenarioError(scenario.source, f"{where}.robot", _unknown("robot", event.robot, robots))
            continue
        if event.region not in regions:
            raise ScenarioError(scenario.source, f"{where}.region", _unknown("region", event.region, regions))
        if event.resource not in resources:
            raise ScenarioError(scenario.source, f"{where}.resource", _unknown("resource", event.resource, resources))
        if isinstance(event, SupplierDry) and not any(
            s.region == event.region for s in world.suppliers_of(event.resource)
        ):
            suppliers = ", ".join(s.region for s in world.suppliers_of(event.resource)) or "none"
            raise ScenarioError(
                scenario.source,
                f"{where}.region",
                f"{event.region} does not supply {event.resource} (suppliers of {event.resource}: {suppliers})",
            )


def _unknown(what: str, name: str, known: set[str]) -> str:
    shown = ", ".join(sorted(known)[:12]) + (" ..." if len(known) > 12 else "")
    return f"unknown {what} {name!r}; known: {shown}"


def _explain(message: str) -> tuple[str, str]:
    """msgspec's ``... - at `$.events[0].at``` as (where, what)."""
    where = ""
    if " - at `$" in message:
        message, _, path = message.rpartition(" - at `$")
        where = path.rstrip("`").lstrip(".")
    if message.startswith("Object contains unknown field"):
        field = message.split("`")[1]
        return (
            f"{where}.{field}" if where else field
        ), f"unknown key {field!r}; see the scenario format in docs/report.md"
    if message.startswith("Object missing required field"):
        field = message.split("`")[1]
        return (f"{where}.{field}" if where else field), f"required key {field!r} is missing"
    if where.endswith(".kind"):
        return where, f"{message[:1].lower()}{message[1:]}; use robot_failure, disturbance or supplier_dry"
    return where or "(top level)", message[:1].lower() + message[1:]
