"""The site as Foxglove draws it: a ``foxglove.SceneUpdate`` of the floor plan, and level rows.

``SiteScene(world)`` follows bus messages (``apply(msg)``) and knows, for every region,
its readings and whether it is *ok*, *violated* or *being repaired*; for every robot, its
position, status and path. ``update(ids, stamp)`` turns the entities that changed into a
``SceneUpdate`` (Foxglove replaces an entity by id, so only what changed is sent);
``update(None, stamp)`` is the whole scene, for a viewer that just subscribed.

Entities, all in frame ``site`` (metres, z up, the world file's x/y):

* ``floor``          the floor slab and the walls/obstacles, grey;
* ``region/<id>``    a flat tile at the region's centre, coloured by state, with a label
                     (id, name, state, readings against thresholds);
* ``robot/<id>``     a cylinder at the robot, coloured by status, labelled with its id;
* ``path/<id>``      the line the robot has driven.

``levels(region)`` is the row of one region's level channel: one number per resource,
the thresholds, the state word — what a Plot panel draws without any scripting.
"""

from __future__ import annotations

import math
from collections.abc import Iterable
from dataclasses import dataclass, field
from typing import Any

from foxglove.messages import (
    Color,
    CubePrimitive,
    CylinderPrimitive,
    LinePrimitive,
    LinePrimitiveLineType,
    Point3,
    Pose,
    Quaternion,
    SceneEntity,
    SceneUpdate,
    TextPrimitive,
    Timestamp,
    Vector3,
)

from mrta.core.fleet import fleet_of
from mrta.core.world import World
from mrta.runtime import messages as m

FRAME = "site"
TILE = 2.0  # metres: a region's tile, the same square the report draws
PATH_STEP = 0.05  # metres a robot moves before its path gets a new point
# Points of a path kept (the most recent): each update sends the whole line, so a path
# must not grow without bound over a long run (2000 points: 100 m of driving at least).
MAX_PATH = 2000

# Region states and their colours (RGBA 0..1); "free" regions have no thresholds.
OK, VIOLATED, REPAIRING, FREE = "ok", "violated", "being repaired", "no thresholds"
STATE_COLOURS = {
    OK: (0.17, 0.63, 0.17, 0.55),
    VIOLATED: (0.84, 0.15, 0.16, 0.65),
    REPAIRING: (1.0, 0.62, 0.11, 0.65),
    FREE: (0.55, 0.7, 0.85, 0.35),
}
ROBOT_COLOURS = {
    "idle": (0.35, 0.35, 0.35, 1.0),
    "standby": (0.35, 0.35, 0.35, 1.0),
    "moving": (0.12, 0.47, 0.71, 1.0),
    "working": (1.0, 0.5, 0.05, 1.0),
    "failed": (0.1, 0.1, 0.1, 1.0),
}

# matplotlib's Dark2, as the report's floor plan draws the paths.
PATH_COLOURS = (
    (0.11, 0.62, 0.47),
    (0.85, 0.37, 0.01),
    (0.46, 0.44, 0.70),
    (0.91, 0.16, 0.54),
    (0.40, 0.65, 0.12),
    (0.90, 0.67, 0.01),
    (0.65, 0.46, 0.11),
    (0.40, 0.40, 0.40),
)


def _colour(rgba: tuple[float, float, float, float]) -> Color:
    return Color(r=rgba[0], g=rgba[1], b=rgba[2], a=rgba[3])


def _pose(x: float, y: float, z: float = 0.0) -> Pose:
    return Pose(position=Vector3(x=x, y=y, z=z), orientation=Quaternion(x=0.0, y=0.0, z=0.0, w=1.0))


def timestamp(ns: int) -> Timestamp:
    return Timestamp(sec=ns // 1_000_000_000, nsec=ns % 1_000_000_000)


@dataclass
class RobotView:
    position: tuple[float, float]
    status: str = "idle"
    task: str = ""
    path: list[tuple[float, float]] = field(default_factory=list)


class SiteScene:
    """What the bus says about the site, as scene entities and level rows."""

    def __init__(self, world: World) -> None:
        self.world = world
        self.readings: dict[str, dict[str, float]] = {r.id: dict(r.resources) for r in world.regions}
        self.pending: set[str] = set()  # regions the monitor has a repair under way for
        self.running: dict[str, str] = {}  # task id -> region, from plan until completed/aborted
        self.robots: dict[str, RobotView] = {}
        fleet = fleet_of(world)
        for rid, pos in zip(fleet.ids, fleet.positions, strict=True):
            x, y = float(pos[0]), float(pos[1])
            self.robots[rid] = RobotView(position=(x, y), path=[(x, y)])
        self.bounds = self._bounds()

    def _bounds(self) -> tuple[float, float, float, float]:
        xs = [r.center[0] for r in self.world.regions] + [v.position[0] for v in self.robots.values()]
        ys = [r.center[1] for r in self.world.regions] + [v.position[1] for v in self.robots.values()]
        for ob in self.world.obstacles:
            xs += [ob.min[0], ob.max[0]]
            ys += [ob.min[1], ob.max[1]]
        margin = TILE
        return (min(xs) - margin, min(ys) - margin, max(xs) + margin, max(ys) + margin)

    # --- following the bus ---------------------------------------------------------
    def apply(self, msg: m.Message) -> set[str]:
        """Take one message into account; the ids of the entities it changed."""
        if isinstance(msg, m.ResourceReading):
            if msg.region not in self.world.region_by_id:
                return set()  # a sensor of another site layout: nothing of ours to colour
            held = self.readings.setdefault(msg.region, {})
            if held.get(msg.resource) == msg.amount:
                return set()
            held[msg.resource] = msg.amount
            return {f"region/{msg.region}"}
        changed: set[str] = set()
        if isinstance(msg, m.VerificationState):
            changed = {f"region/{r}" for r in self.pending ^ set(msg.pending)}
            self.pending = set(msg.pending)
            for region, held in msg.readings.items():
                if region in self.world.region_by_id and self.readings.get(region) != held:
                    self.readings[region] = dict(held)
                    changed.add(f"region/{region}")
            return changed
        if isinstance(msg, m.AllocationPlan):
            if msg.region not in self.world.region_by_id:
                return set()
            self.running[msg.task_id] = msg.region
            return {f"region/{msg.region}"}
        if isinstance(msg, m.ExecutionProgress):
            if msg.status in ("completed", "aborted") and self.running.pop(msg.task_id, None) is not None:
                changed.add(f"region/{msg.region}")
            for reading in msg.readings:
                changed |= self.apply(reading)
            return changed
        if isinstance(msg, m.RobotState):
            x, y = float(msg.position[0]), float(msg.position[1])
            if msg.robot not in self.robots:  # a robot the world file does not list: draw it too
                self.robots[msg.robot] = RobotView(position=(x, y), status="")
            view = self.robots[msg.robot]
            if (msg.status, msg.task_id) != (view.status, view.task) or (x, y) != view.position:
                changed.add(f"robot/{msg.robot}")
            view.position, view.status, view.task = (x, y), msg.status, msg.task_id
            last = view.path[-1] if view.path else None
            if last is None or math.dist(last, (x, y)) >= PATH_STEP:
                view.path.append((x, y))
                del view.path[:-MAX_PATH]
                changed.add(f"path/{msg.robot}")
            return changed
        if isinstance(msg, m.RobotFailure):
            failed = self.robots.get(msg.robot)
            if failed is None or failed.status == "failed":
                return set()
            failed.status = "failed"
            return {f"robot/{msg.robot}"}
        return set()

    # --- what a region is ----------------------------------------------------------
    def state(self, region_id: str) -> str:
        region = self.world.region(region_id)
        repairing = region_id in self.pending or region_id in self.running.values()
        if repairing:
            return REPAIRING
        if not region.thresholds:
            return FREE
        return VIOLATED if region.violations(self.readings.get(region_id, {})) else OK

    def levels(self, region_id: str) -> dict[str, Any]:
        region = self.world.region(region_id)
        held = self.readings.get(region_id, {})
        row: dict[str, Any] = {res: float(held.get(res, 0.0)) for res in self.level_resources(region_id)}
        row["thresholds"] = {res: abs(v) for res, v in region.thresholds.items() if v}
        row["state"] = self.state(region_id)
        return row

    def level_resources(self, region_id: str) -> list[str]:
        region = self.world.region(region_id)
        return sorted(set(region.resources) | set(region.thresholds) | set(self.readings.get(region_id, {})))

    def level_schema(self, region_id: str) -> dict[str, Any]:
        """The JSON Schema of ``levels(region_id)`` rows (fixed properties: Foxglove lists them)."""
        region = self.world.region(region_id)
        units = {r.name: r.unit for r in self.world.resources}
        props: dict[str, Any] = {
            res: {"type": "number", "description": f"{res} held [{units.get(res, '')}]".replace(" []", "")}
            for res in self.level_resources(region_id)
        }
        props["thresholds"] = {
            "type": "object",
            "description": "threshold per resource (its absolute value; the sign is in the world file)",
            "properties": {res: {"type": "number"} for res, v in region.thresholds.items() if v},
        }
        props["state"] = {"type": "string", "enum": [OK, VIOLATED, REPAIRING, FREE]}
        return {"type": "object", "title": f"mrta.Levels.{region_id}", "properties": props}

    # --- the scene ---------------------------------------------------------------------
    def entity_ids(self) -> list[str]:
        ids = ["floor"] + [f"region/{r.id}" for r in self.world.regions]
        for rid in self.robots:
            ids += [f"robot/{rid}", f"path/{rid}"]
        return ids

    def update(self, ids: Iterable[str] | None, stamp_ns: int) -> SceneUpdate:
        wanted = self.entity_ids() if ids is None else sorted(set(ids))
        stamp = timestamp(stamp_ns)
        return SceneUpdate(entities=[e for i in wanted if (e := self.entity(i, stamp)) is not None])

    def entity(self, entity_id: str, stamp: Timestamp) -> SceneEntity | None:
        kind, _, name = entity_id.partition("/")
        if kind == "floor":
            return self._floor(stamp)
        if kind == "region":
            return self._region(name, stamp)
        if kind in ("robot", "path") and name in self.robots:
            return self._robot(name, stamp) if kind == "robot" else self._path(name, stamp)
        return None

    def _floor(self, stamp: Timestamp) -> SceneEntity:
        x0, y0, x1, y1 = self.bounds
        cubes = [
            CubePrimitive(
                pose=_pose((x0 + x1) / 2, (y0 + y1) / 2, -0.03),
                size=Vector3(x=x1 - x0, y=y1 - y0, z=0.05),
                color=_colour((0.93, 0.92, 0.89, 1.0)),
            )
        ]
        for ob in self.world.obstacles:
            height = float(getattr(ob, "height", 1.0) or 1.0)
            cubes.append(
                CubePrimitive(
                    pose=_pose((ob.min[0] + ob.max[0]) / 2, (ob.min[1] + ob.max[1]) / 2, height / 2),
                    size=Vector3(x=ob.max[0] - ob.min[0], y=ob.max[1] - ob.min[1], z=height),
                    color=_colour((0.33, 0.33, 0.33, 1.0)),
                )
            )
        return SceneEntity(timestamp=stamp, frame_id=FRAME, id="floor", cubes=cubes)

    def _region(self, region_id: str, stamp: Timestamp) -> SceneEntity | None:
        region = self.world.region_by_id.get(region_id)
        if region is None:
            return None
        state = self.state(region_id)
        x, y = region.center
        held = self.readings.get(region_id, {})
        units = {r.name: r.unit for r in self.world.resources}
        lines = [f"{region.id} {region.name}".strip(), state]
        for res in self.level_resources(region_id):
            threshold = region.thresholds.get(res, 0.0)
            bound = f" (≥{threshold:g})" if threshold > 0 else f" (≤{-threshold:g})" if threshold < 0 else ""
            lines.append(f"{res} {held.get(res, 0.0):g} {units.get(res, '')}".rstrip() + bound)
        return SceneEntity(
            timestamp=stamp,
            frame_id=FRAME,
            id=f"region/{region_id}",
            cubes=[
                CubePrimitive(
                    pose=_pose(x, y, 0.02), size=Vector3(x=TILE, y=TILE, z=0.04), color=_colour(STATE_COLOURS[state])
                )
            ],
            texts=[
                TextPrimitive(
                    pose=_pose(x, y, 0.3),
                    billboard=True,
                    font_size=13.0,
                    scale_invariant=True,
                    color=_colour((0.1, 0.1, 0.1, 1.0)),
                    text="\n".join(lines),
                )
            ],
        )

    def _robot(self, robot_id: str, stamp: Timestamp) -> SceneEntity:
        view = self.robots[robot_id]
        x, y = view.position
        label = robot_id + (f" · {view.task}" if view.task else "") + (" · FAILED" if view.status == "failed" else "")
        return SceneEntity(
            timestamp=stamp,
            frame_id=FRAME,
            id=f"robot/{robot_id}",
            cylinders=[
                CylinderPrimitive(
                    pose=_pose(x, y, 0.2),
                    size=Vector3(x=0.45, y=0.45, z=0.4),
                    bottom_scale=1.0,
                    top_scale=1.0,
                    color=_colour(ROBOT_COLOURS.get(view.status, ROBOT_COLOURS["idle"])),
                )
            ],
            texts=[
                TextPrimitive(
                    pose=_pose(x, y, 0.7),
                    billboard=True,
                    font_size=12.0,
                    scale_invariant=True,
                    color=_colour((0.05, 0.05, 0.3, 1.0)),
                    text=label,
                )
            ],
        )

    def _path_colour(self, robot_id: str) -> tuple[float, float, float, float]:
        index = list(self.robots).index(robot_id)
        r, g, b = PATH_COLOURS[index % len(PATH_COLOURS)]
        return (r, g, b, 0.85)

    def _path(self, robot_id: str, stamp: Timestamp) -> SceneEntity:
        view = self.robots[robot_id]
        points = [Point3(x=px, y=py, z=0.06) for px, py in view.path]
        lines = (
            [
                LinePrimitive(
                    type=LinePrimitiveLineType.LineStrip,
                    thickness=3.0,
                    scale_invariant=True,
                    points=points,
                    color=_colour(self._path_colour(robot_id)),
                )
            ]
            if len(points) > 1
            else []
        )
        return SceneEntity(timestamp=stamp, frame_id=FRAME, id=f"path/{robot_id}", lines=lines)
