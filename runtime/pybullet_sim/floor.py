"""A site's floor plan for path planning, shared by both engines (no PyBullet here).

``site_floor(world)`` gives the floor's bounds, its obstacles and the occupancy grid that
``OccupancyGrid.plan`` searches. The PyBullet simulator builds its scene on the same
bounds and obstacles, and the kinematic engine plans on the same grid, so a robot of
either engine drives around the same walls along the same kind of path.
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass
from typing import Any

from mrta.core.fleet import fleet_of
from mrta.core.world import Region, World
from mrta.plugins.robots import RobotType, robot_type
from mrta.runtime.pybullet_sim.planner import Obstacle, OccupancyGrid

# Extra clearance beyond the largest robot's footprint when walls are inflated.
WALL_MARGIN = 0.1


@dataclass(frozen=True)
class Bounds:
    xmin: float
    ymin: float
    xmax: float
    ymax: float

    @property
    def centre(self) -> tuple[float, float]:
        return ((self.xmin + self.xmax) / 2, (self.ymin + self.ymax) / 2)

    @property
    def span(self) -> float:
        return max(self.xmax - self.xmin, self.ymax - self.ymin)

    def as_tuple(self) -> tuple[float, float, float, float]:
        return (self.xmin, self.ymin, self.xmax, self.ymax)


@dataclass(frozen=True)
class Floor:
    bounds: Bounds
    obstacles: tuple[Obstacle, ...]
    grid: OccupancyGrid


def floor_bounds(
    regions: Sequence[Region],
    obstacles: Sequence[Obstacle],
    robots: Sequence[tuple[float, float]],
    zone: float,
    margin: float,
) -> Bounds:
    xs = [r.center[0] for r in regions] + [x for x, _ in robots]
    ys = [r.center[1] for r in regions] + [y for _, y in robots]
    pad = zone + margin
    # Obstacles widen the floor but get no margin: a wall drawn to the edge of the site
    # closes it off, rather than leaving a way round its end.
    ox = [v for ob in obstacles for v in (ob.min[0], ob.max[0])]
    oy = [v for ob in obstacles for v in (ob.min[1], ob.max[1])]
    return Bounds(
        min([min(xs) - pad, *ox]), min([min(ys) - pad, *oy]), max([max(xs) + pad, *ox]), max([max(ys) + pad, *oy])
    )


def footprint(kind: RobotType) -> float:
    """The radius of the disc a robot's body fits in."""
    return kind.radius * (math.sqrt(2) if kind.shape == "box" else 1.0)


def site_floor(
    world: World,
    extra: Iterable[Obstacle | Mapping[str, Any]] = (),
    *,
    resolution: float = 0.25,
    zone_size: float = 1.0,
) -> Floor:
    """The site's floor: bounds, obstacles (the world's plus ``extra``) and the planning grid.

    Walls are inflated by the largest robot footprint of the fleet plus ``WALL_MARGIN``, so a
    path of cell centres keeps every body clear of them.
    """
    fleet = fleet_of(world)
    obstacles = obstacles_of(world, extra)
    bounds = floor_bounds(world.regions, obstacles, [tuple(x) for x in fleet.positions], zone_size, 1.0)
    biggest = max((footprint(robot_type(c)) for c in fleet.classes), default=0.25)
    grid = OccupancyGrid(bounds.as_tuple(), obstacles, resolution, inflate=biggest + WALL_MARGIN)
    return Floor(bounds=bounds, obstacles=obstacles, grid=grid)


def obstacles_of(world: World, extra: Iterable[Obstacle | Mapping[str, Any]] = ()) -> tuple[Obstacle, ...]:
    """The site's own obstacles plus those passed in (a scenario's), as planner obstacles."""
    out: list[Obstacle] = []
    for ob in [*getattr(world, "obstacles", []), *extra]:
        if isinstance(ob, Obstacle):
            out.append(ob)
        elif isinstance(ob, Mapping):
            out.append(
                Obstacle(
                    min=tuple(ob["min"]), max=tuple(ob["max"]), height=ob.get("height", 1.0), name=ob.get("name", "")
                )
            )
        else:  # a msgspec Struct from the world schema
            out.append(
                Obstacle(
                    min=tuple(ob.min),
                    max=tuple(ob.max),
                    height=getattr(ob, "height", 1.0),
                    name=getattr(ob, "name", ""),
                )
            )
    return tuple(out)


def segment_hits_box(a: tuple[float, float], b: tuple[float, float], ob: Obstacle) -> bool:
    """Does the segment a-b pass through the inside of the box (Liang-Barsky clipping)?"""
    t0, t1 = 0.0, 1.0
    dx, dy = b[0] - a[0], b[1] - a[1]
    for p_, q_ in ((-dx, a[0] - ob.min[0]), (dx, ob.max[0] - a[0]), (-dy, a[1] - ob.min[1]), (dy, ob.max[1] - a[1])):
        if abs(p_) < 1e-12:
            if q_ <= 0:
                return False
            continue
        t = q_ / p_
        if p_ < 0:
            t0 = max(t0, t)
        else:
            t1 = min(t1, t)
        if t0 >= t1:
            return False
    return True
