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
from dataclasses import dataclass, field

from mrta.core.world import EPSILON
from mrta.plugins.robots import RobotType
from mrta.runtime.pybullet_sim.planner import Point
from mrta.runtime.pybullet_sim.records import RobotStatus
from mrta.runtime.pybullet_sim.task import Action

ARRIVAL_TOLERANCE = 0.02
# Closest two bodies may come while passing (metres between their footprints).
CONTACT_MARGIN = 0.04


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
    service_left: float = 0.0
    waited: float = 0.0
    # Task id -> resource -> amount on board for that task.
    cargo: dict[str, dict[str, float]] = field(default_factory=dict)
    trace: list[tuple[float, float, float]] = field(default_factory=list)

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

    def blocked_by(self, target: Point, others: list[SimRobot], margin: float) -> SimRobot | None:
        """The robot this step would crowd, if any.

        Entering another robot's clearance disc (radii + ``margin``) while closing in is not
        allowed; inside it (robots parked close together) a robot may still move as long as
        it stays clear of contact, so neighbours can always leave a tight parking row.
        """
        for other in others:
            if other is self:
                continue
            touching = self.radius + other.radius + CONTACT_MARGIN
            clearance = self.radius + other.radius + margin
            now = math.dist(self.position, other.position)
            then = math.dist(target, other.position)
            if then >= now - 1e-9:
                continue
            if then < touching or (then < clearance and now >= clearance):
                return other
        return None
