"""One simulated robot: its route through the visits of its tasks and its motion controller.

The controller follows A* waypoints at the robot's speed. Before each step it checks the
other robots: a step that would bring it inside another robot's clearance disc (and
closer than it already is) is not taken; the robot waits. After waiting ``patience``
seconds it replans around the robots near it, which resolves head-on meetings in
corridors and robots parked in a doorway. Moving away from a robot is always allowed,
so two waiting robots never lock each other forever.
"""

from __future__ import annotations

import math
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass, field

from mrta.core.world import EPSILON
from mrta.plugins.robots import RobotType
from mrta.runtime.pybullet_sim.planner import Point
from mrta.runtime.pybullet_sim.records import RobotStatus
from mrta.runtime.pybullet_sim.task import Action

ARRIVAL_TOLERANCE = 0.02
# Closest two bodies may come while passing (metres between their footprints).
CONTACT_MARGIN = 0.04
SIDESTEPS = (30.0, -30.0, 60.0, -60.0, 90.0, -90.0)


@dataclass
class Leg:
    """One visit of one robot for one task."""

    task: str
    index: int
    region: str
    goal: Point
    actions: list[Action]


@dataclass
class SimRobot:
    id: str
    robot_class: str
    kind: RobotType
    body: int
    speed: float
    capabilities: dict[str, float]
    position: Point
    heading: float = 0.0
    status: RobotStatus = RobotStatus.IDLE
    legs: deque[Leg] = field(default_factory=deque)
    path: list[Point] = field(default_factory=list)
    # The step the controller chose this tick, turned into a body velocity before stepping physics.
    target: Point | None = None
    # Took a sidestep around another robot since the path was planned.
    detoured: bool = False
    # Boxed in by parked robots with no path round them: backing out until there is one
    # (``hemmed_for`` simulated seconds so far; see ``HEMMED_GIVE_UP``).
    hemmed: bool = False
    hemmed_for: float = 0.0
    # Closest it came to its goal this leg, and for how long it has not come closer (see _unstall);
    # ``around``: it gave up on its course and keeps to a path round the moving robots too.
    best: float = math.inf
    stalled: float = 0.0
    around: bool = False
    service_left: float = 0.0
    waited: float = 0.0
    # Task id -> resource -> amount on board for that task.
    cargo: dict[str, dict[str, float]] = field(default_factory=dict)
    trace: list[tuple[float, float, float]] = field(default_factory=list)
    # The last corner of the robot's track and where it was one tick ago (see ``turned``).
    anchor: Point | None = None
    ray: tuple[float, float] | None = None
    previous: Point | None = None

    @property
    def radius(self) -> float:
        return self.kind.radius * (math.sqrt(2) if self.kind.shape == "box" else 1.0)

    @property
    def leg(self) -> Leg | None:
        return self.legs[0] if self.legs else None

    @property
    def alive(self) -> bool:
        return self.status is not RobotStatus.FAILED

    def total_cargo(self) -> dict[str, float]:
        out: dict[str, float] = {}
        for load in self.cargo.values():
            for res, amount in load.items():
                if amount > EPSILON:
                    out[res] = out.get(res, 0.0) + amount
        return out

    def turned(self, tolerance: float) -> Point | None:
        """Where the robot turned a corner, if it did in the last tick.

        From the last corner the track runs along a ray (the direction of its first few
        centimetres); once the robot is more than ``tolerance`` off that ray (a waypoint, a
        replan, a sidestep, a push), the point one tick ago is the next corner. Joining the
        corners (and any points between them) with straight lines stays that close to the track.
        """
        before, self.previous = self.previous, self.position
        if self.anchor is None or before is None:
            self.anchor, self.ray = self.position, None
            return None
        (ax, ay), (x, y) = self.anchor, self.position
        if self.ray is None:
            far = math.hypot(x - ax, y - ay)
            if far >= 2 * tolerance:
                self.ray = ((x - ax) / far, (y - ay) / far)
            return None
        ux, uy = self.ray
        off = abs(ux * (y - ay) - uy * (x - ax))
        along = ux * (x - ax) + uy * (y - ay)
        if off <= tolerance and along >= -tolerance:
            return None
        self.anchor, self.ray = before, None
        return before

    def proposed_step(self, dt: float) -> Point | None:
        """Where the controller would like to be after ``dt``, or ``None`` at the path's end."""
        while self.path:
            wx, wy = self.path[0]
            dx, dy = wx - self.position[0], wy - self.position[1]
            dist = math.hypot(dx, dy)
            if dist <= ARRIVAL_TOLERANCE:
                self.path.pop(0)
                continue
            step = min(self.speed * dt, dist)
            self.heading = math.atan2(dy, dx)
            return (self.position[0] + dx / dist * step, self.position[1] + dy / dist * step)
        return None

    def sidestep(
        self, target: Point, others: list[SimRobot], margin: float, is_free: Callable[[Point], bool]
    ) -> Point | None:
        """A step of the same length turned up to 90° off course that crowds nobody, if any.

        Every robot tries turning left first, so two robots meeting head-on pass each
        other on opposite sides; a robot in a tight parking row slides out along its
        neighbours. The planner takes over again once the way is clear.
        """
        dx, dy = target[0] - self.position[0], target[1] - self.position[1]
        for degrees in SIDESTEPS:
            a = math.radians(degrees)
            cand = (
                self.position[0] + dx * math.cos(a) - dy * math.sin(a),
                self.position[1] + dx * math.sin(a) + dy * math.cos(a),
            )
            if is_free(cand) and self.blocked_by(cand, others, margin) is None:
                return cand
        return None

    def blocked_by(self, target: Point, others: list[SimRobot], margin: float) -> SimRobot | None:
        """The robot this step would crowd, if any.

        Coming within contact distance of any robot is never allowed. Closing in on a
        robot that is itself on the move is stopped earlier, at its clearance disc (radii +
        ``margin``), so two robots meeting head-on both stop and one replans around the
        other. Past a parked robot a robot may brush by: the planner routes around it.
        """
        for other in others:
            if other is self:
                continue
            now = math.dist(self.position, other.position)
            then = math.dist(target, other.position)
            if then >= now - 1e-9:
                continue  # moving away (or sideways) is always allowed
            if then < self.radius + other.radius + CONTACT_MARGIN:
                return other
            moving = other.status in (RobotStatus.MOVING, RobotStatus.WAITING)
            if moving and then < self.radius + other.radius + margin <= now:
                return other
        return None
