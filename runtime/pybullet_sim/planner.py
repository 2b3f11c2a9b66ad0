"""The low-level path planner: an occupancy grid of the floor and 8-connected A*.

The floor is rasterised once from the obstacles, inflated by the largest robot radius
plus a margin so that a path of cell centres keeps every body clear of walls. Paths are
then shortened by line-of-sight so robots drive straight across open rooms instead of
zig-zagging along the grid. Temporary blocks (a stopped robot in a doorway) are passed
per query, so the grid itself never changes after construction.
"""

from __future__ import annotations

import heapq
import itertools
import math
from collections.abc import Iterable, Sequence
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

Point = tuple[float, float]
Cell = tuple[int, int]

_SQRT2 = math.sqrt(2.0)
_MOVES: tuple[tuple[int, int, float], ...] = (
    (1, 0, 1.0),
    (-1, 0, 1.0),
    (0, 1, 1.0),
    (0, -1, 1.0),
    (1, 1, _SQRT2),
    (1, -1, _SQRT2),
    (-1, 1, _SQRT2),
    (-1, -1, _SQRT2),
)


@dataclass(frozen=True)
class Obstacle:
    """An axis-aligned box on the floor (a wall, a bench), corners ``min`` and ``max`` in metres."""

    min: Point
    max: Point
    height: float = 1.0
    name: str = ""

    def __post_init__(self) -> None:
        if not (self.max[0] > self.min[0] and self.max[1] > self.min[1]):
            raise ValueError(
                f"obstacle {self.name or self.min}: max {self.max} must exceed min {self.min} on both axes"
            )

    @property
    def centre(self) -> Point:
        return ((self.min[0] + self.max[0]) / 2, (self.min[1] + self.max[1]) / 2)

    @property
    def half_extents(self) -> Point:
        return ((self.max[0] - self.min[0]) / 2, (self.max[1] - self.min[1]) / 2)


@dataclass(frozen=True)
class Disc:
    """Another robot, for one query: paths stay out of ``soft`` (a comfortable distance)
    unless the start is already inside it, and always out of ``hard`` (contact), except
    for a first step away from it when a robot starts pressed against another."""

    centre: Point
    soft: float
    hard: float


class OccupancyGrid:
    """Free/blocked cells over a rectangle of the floor, and A* between points on it."""

    def __init__(
        self,
        bounds: tuple[float, float, float, float],
        obstacles: Sequence[Obstacle] = (),
        resolution: float = 0.25,
        inflate: float = 0.35,
    ) -> None:
        self.x0, self.y0, x1, y1 = bounds
        self.resolution = resolution
        self.nx = max(1, math.ceil((x1 - self.x0) / resolution))
        self.ny = max(1, math.ceil((y1 - self.y0) / resolution))
        self.blocked: npt.NDArray[np.bool_] = np.zeros((self.nx, self.ny), dtype=bool)
        self.inflate = inflate
        xs = self.x0 + (np.arange(self.nx) + 0.5) * resolution
        ys = self.y0 + (np.arange(self.ny) + 0.5) * resolution
        gx, gy = np.meshgrid(xs, ys, indexing="ij")
        for ob in obstacles:
            # Distance from each cell centre to the box, so the inflation is round at corners.
            dx = np.maximum(np.maximum(ob.min[0] - gx, gx - ob.max[0]), 0.0)
            dy = np.maximum(np.maximum(ob.min[1] - gy, gy - ob.max[1]), 0.0)
            self.blocked |= np.hypot(dx, dy) < inflate

    # --- coordinates ------------------------------------------------------------------
    def cell(self, point: Point) -> Cell:
        i = int((point[0] - self.x0) / self.resolution)
        j = int((point[1] - self.y0) / self.resolution)
        return (min(max(i, 0), self.nx - 1), min(max(j, 0), self.ny - 1))

    def centre(self, cell: Cell) -> Point:
        return (self.x0 + (cell[0] + 0.5) * self.resolution, self.y0 + (cell[1] + 0.5) * self.resolution)

    def is_free(self, point: Point) -> bool:
        return not self.blocked[self.cell(point)]

    def cells_near(self, point: Point, radius: float) -> set[Cell]:
        """Cells whose centre lies within ``radius`` of ``point`` (a robot's disc, for temporary blocks)."""
        ci, cj = self.cell(point)
        reach = math.ceil(radius / self.resolution) + 1
        out: set[Cell] = set()
        for i in range(max(0, ci - reach), min(self.nx, ci + reach + 1)):
            for j in range(max(0, cj - reach), min(self.ny, cj + reach + 1)):
                cx, cy = self.centre((i, j))
                if math.hypot(cx - point[0], cy - point[1]) <= radius:
                    out.add((i, j))
        return out

    # --- search -------------------------------------------------------------------------
    def plan(
        self, start: Point, goal: Point, avoid: Iterable[Cell] = (), discs: Sequence[Disc] = ()
    ) -> list[Point] | None:
        """Waypoints from ``start`` to ``goal`` (both included), or ``None`` when no path exists.

        ``avoid`` marks extra cells as blocked for this query only; ``discs`` keep paths
        away from other robots (see ``Disc``). The start cell is always usable, and a goal
        inside a blocked cell moves to the nearest free cell.
        """
        s = self.cell(start)
        extra = set(avoid) | self._disc_cells(start, discs)
        extra.discard(s)
        g = self._nearest_free(self.cell(goal), extra)
        if g is None:
            return None
        cells = self._astar(s, g, extra)
        if cells is None:
            return None
        points = [start] + [self.centre(c) for c in cells[1:-1]] + [goal if self.cell(goal) == g else self.centre(g)]
        return self._shorten(points, extra)

    def _disc_cells(self, start: Point, discs: Sequence[Disc]) -> set[Cell]:
        out: set[Cell] = set()
        near_start = 1.5 * self.resolution
        for disc in discs:
            inside = math.dist(start, disc.centre)
            core = disc.hard + self.resolution / 2
            for cell in self.cells_near(disc.centre, max(disc.soft, core)):
                d = math.dist(self.centre(cell), disc.centre)
                if d >= core and inside < disc.soft:
                    continue  # already in the soft ring: brushing past is fine
                if d < core and math.dist(self.centre(cell), start) <= near_start and d >= inside - self.resolution:
                    continue  # the first step out of a tight spot, away from the robot
                out.add(cell)
        return out

    def _free(self, c: Cell, extra: set[Cell]) -> bool:
        return 0 <= c[0] < self.nx and 0 <= c[1] < self.ny and not self.blocked[c] and c not in extra

    def _nearest_free(self, c: Cell, extra: set[Cell]) -> Cell | None:
        if self._free(c, extra):
            return c
        best: tuple[float, Cell] | None = None
        for radius in range(1, max(self.nx, self.ny)):
            for i in range(c[0] - radius, c[0] + radius + 1):
                for j in (c[1] - radius, c[1] + radius):
                    best = self._closer(best, c, (i, j), extra)
            for j in range(c[1] - radius + 1, c[1] + radius):
                for i in (c[0] - radius, c[0] + radius):
                    best = self._closer(best, c, (i, j), extra)
            if best is not None:
                return best[1]
        return None

    def _closer(
        self, best: tuple[float, Cell] | None, c: Cell, other: Cell, extra: set[Cell]
    ) -> tuple[float, Cell] | None:
        if not self._free(other, extra):
            return best
        d = math.hypot(other[0] - c[0], other[1] - c[1])
        return (d, other) if best is None or d < best[0] else best

    def _astar(self, s: Cell, g: Cell, extra: set[Cell]) -> list[Cell] | None:
        def h(c: Cell) -> float:
            dx, dy = abs(c[0] - g[0]), abs(c[1] - g[1])
            return (dx + dy) + (_SQRT2 - 2) * min(dx, dy)

        frontier: list[tuple[float, float, Cell]] = [(h(s), 0.0, s)]
        came: dict[Cell, Cell] = {}
        cost: dict[Cell, float] = {s: 0.0}
        while frontier:
            _, g_cost, c = heapq.heappop(frontier)
            if c == g:
                path = [c]
                while c in came:
                    c = came[c]
                    path.append(c)
                return path[::-1]
            if g_cost > cost.get(c, math.inf):
                continue
            for di, dj, step in _MOVES:
                n = (c[0] + di, c[1] + dj)
                if not self._free(n, extra):
                    continue
                # No corner cutting: a diagonal needs both side cells free, or bodies clip wall ends.
                if di and dj and not (self._free((c[0] + di, c[1]), extra) and self._free((c[0], c[1] + dj), extra)):
                    continue
                new = g_cost + step
                if new < cost.get(n, math.inf):
                    cost[n] = new
                    came[n] = c
                    heapq.heappush(frontier, (new + h(n), new, n))
        return None

    def segment_free(self, a: Point, b: Point, extra: set[Cell] | None = None) -> bool:
        """Is the straight segment a-b clear (sampled at a quarter cell)?"""
        extra = extra or set()
        length = math.hypot(b[0] - a[0], b[1] - a[1])
        steps = max(1, math.ceil(length / (self.resolution / 4)))
        start = self.cell(a)
        for k in range(steps + 1):
            t = k / steps
            c = self.cell((a[0] + (b[0] - a[0]) * t, a[1] + (b[1] - a[1]) * t))
            if c != start and not self._free(c, extra):
                return False
        return True

    def _shorten(self, points: list[Point], extra: set[Cell]) -> list[Point]:
        if len(points) <= 2:
            return points
        out = [points[0]]
        i = 0
        while i < len(points) - 1:
            j = len(points) - 1
            while j > i + 1 and not self.segment_free(points[i], points[j], extra):
                j -= 1
            out.append(points[j])
            i = j
        return out


def path_length(points: Sequence[Point]) -> float:
    return sum(math.hypot(b[0] - a[0], b[1] - a[1]) for a, b in itertools.pairwise(points))
