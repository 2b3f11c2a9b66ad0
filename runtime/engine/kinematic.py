"""The kinematic engine: robots move at their speed along planned paths, no physics.

It holds the resource state (from the world file, then sensors' readings and
disturbances), moves each robot of a plan towards the next region at its own speed in
simulated time along the path the PyBullet engine's planner finds on the same floor plan
(``mrta.runtime.pybullet_sim.floor``: grid A* around the walls, shortened by line of
sight), and counts a visit when the whole team is there. Every corner of a path a robot
passes goes out as a robot state of its own (``waypoint``), so a track drawn from the
states follows the path and never cuts through a wall. When the last
visit is made, the repair's resource effects are applied with ``mrta.core.logistics.apply``
over the task's full visit sequence — resources are accounted at completion, not in
transit — so the changed readings go out together with the ``completed`` progress.

Failures: a failed robot stops where it is; its team carries on with the old plan until
the allocator sends the next revision. As nothing moves before completion, a failed robot
strands no cargo here (the PyBullet engine's robots carry theirs: docs/semantics.md).
A robot that has no path to its next region fails (``no path``), as in PyBullet.
``standby`` sends the free robots to a region.
"""

from __future__ import annotations

import logging
import math
from dataclasses import dataclass, field
from typing import Any, Literal

import msgspec

from mrta.core import logistics
from mrta.core.fleet import fleet_of
from mrta.core.world import World
from mrta.runtime import messages as m
from mrta.runtime.engine.base import Outgoing, ReadingTracker, bad_amount
from mrta.runtime.keys import Keys
from mrta.runtime.pybullet_sim.floor import site_floor

log = logging.getLogger("mrta.sim")

Status = Literal["started", "visited", "completed", "aborted"]


Point = tuple[float, float]


@dataclass
class KinematicRobot:
    id: str
    position: Point
    speed: float
    status: str = "idle"
    task_id: str = ""
    target: str | None = None
    # The region the current path leads to, and the waypoints still ahead on it.
    heading_to: str | None = None
    path: list[Point] = field(default_factory=list)
    # Path corners passed since the last pump (published as waypoint states).
    corners: list[tuple[Point, float]] = field(default_factory=list)


@dataclass
class Execution:
    plan: m.AllocationPlan
    index: int = 0
    done: list[str] = field(default_factory=list)


class KinematicEngine:
    name = "kinematic"

    def __init__(self, world: World) -> None:
        self.world = world
        self.keys = Keys(world.site.name)
        self.floor = site_floor(world)
        fleet = fleet_of(world)
        self.robots = {
            rid: KinematicRobot(rid, (float(p[0]), float(p[1])), float(s))
            for rid, p, s in zip(fleet.ids, fleet.positions, fleet.speeds, strict=True)
        }
        self.state: dict[str, dict[str, float]] = world.initial_state()
        self.executions: dict[str, Execution] = {}
        self.completed: set[str] = set()
        self._time = 0.0
        self._tracker = ReadingTracker(world, self.keys)
        self._tracker.changed(self.state)  # the initial state is what the process announces first
        self._progress: Outgoing = []

    @property
    def sim_time(self) -> float:
        return self._time

    # --- inputs -------------------------------------------------------------------------
    def on_plan(self, plan: m.AllocationPlan) -> Execution | None:
        if plan.task_id in self.completed:
            return None
        old = self.executions.get(plan.task_id)
        if old is not None and old.plan.revision >= plan.revision:
            return None  # a repeat, or an older revision arriving late
        if old is not None:
            for rid in old.plan.robots:
                if rid not in plan.robots and self.robots[rid].task_id == plan.task_id:
                    self._release(self.robots[rid])
        for rid in plan.robots:
            robot = self.robots[rid]
            if robot.status != "failed":
                robot.task_id, robot.status = plan.task_id, "moving"
        execution = Execution(plan=plan, done=list(plan.done))
        self.executions[plan.task_id] = execution
        self._report(execution, "started", list(plan.robots), remaining=list(plan.visits))
        return execution

    def fail_robot(self, robot_id: str, reason: str = "") -> bool:
        robot = self.robots.get(robot_id)
        if robot is None or robot.status == "failed":
            return False
        robot.status, robot.target = "failed", None
        robot.path, robot.heading_to = [], None
        return True

    def repair_robot(self, robot_id: str) -> bool:
        robot = self.robots.get(robot_id)
        if robot is None:
            return False
        robot.status, robot.task_id, robot.target = "idle", "", None
        robot.path, robot.heading_to = [], None
        return True

    def standby(self, region: str) -> None:
        for robot in self.robots.values():
            if not robot.task_id and robot.status != "failed":
                robot.status, robot.target = "standby", region

    def set_amount(self, region: str, resource: str, amount: float, reason: str = "") -> None:
        problem = bad_amount(amount)
        if problem is not None:
            log.warning("%s amount at %s refused (%s): %s", resource, region, reason or "set", problem)
            return
        self.state.setdefault(region, {})[resource] = max(0.0, amount)

    def restore(self, sim_time: float, robots: list[m.RobotState]) -> None:
        """A restarted simulator's robots stand where the last life left them, on its clock."""
        self._time = max(self._time, sim_time)
        for s in robots:
            robot = self.robots.get(s.robot)
            if robot is not None:
                robot.position = (float(s.position[0]), float(s.position[1]))
                robot.status = "failed" if s.status == "failed" else "idle"

    # --- time ---------------------------------------------------------------------------
    def pump(self, dt: float) -> Outgoing:
        self._time += dt
        for robot in self.robots.values():
            if robot.status == "standby" and robot.target:
                self._move(robot, robot.target, dt)
        for task_id, execution in list(self.executions.items()):
            self._advance(task_id, execution, dt)
        progress, self._progress = self._progress, []
        # Readings first: whoever sees "completed" has already seen what it changed.
        states: Outgoing = self._corner_states()
        states += [(self.keys.robot_state(s.robot), s) for s in self.robot_states()]
        return self._tracker.changed(self.state) + states + progress

    def _move(self, robot: KinematicRobot, region: str, dt: float) -> bool:
        """Move along the planned path towards ``region``'s centre; True once there."""
        goal = self.world.region(region).center
        if robot.heading_to != region:
            path = self.floor.grid.plan(robot.position, goal)
            if path is None:
                self._no_path(robot, region)
                return False
            robot.heading_to, robot.path = region, path[1:]
        step = robot.speed * dt
        t = self._time - dt
        while robot.path:
            wx, wy = robot.path[0]
            x, y = robot.position
            dist = math.hypot(wx - x, wy - y)
            if dist > step:
                robot.position = (x + (wx - x) * step / dist, y + (wy - y) * step / dist)
                return False
            # A corner (or the goal) within this step: stop there, then go on with what is left.
            robot.position = (wx, wy)
            step -= dist
            t += dist / robot.speed if robot.speed > 0 else 0.0
            robot.path.pop(0)
            robot.corners.append(((wx, wy), t))
        return True  # the path ends at the goal (or the free spot nearest to it)

    def _no_path(self, robot: KinematicRobot, region: str) -> None:
        """No way to ``region`` on the floor plan: the robot fails, and the allocator reallocates."""
        log.warning("robot %s has no path to %s on the floor plan; it fails", robot.id, region)
        robot.status, robot.target = "failed", None
        robot.path, robot.heading_to = [], None

    def _advance(self, task_id: str, e: Execution, dt: float) -> None:
        team = [
            self.robots[r]
            for r in e.plan.robots
            if self.robots[r].status != "failed" and self.robots[r].task_id == task_id
        ]
        if not team:
            return  # everyone failed: wait for the allocator's next revision
        target = e.plan.visits[e.index]
        arrived = [self._move(r, target, dt) for r in team]
        for r in team:
            r.target = target
        if not all(arrived):
            return
        e.done.append(target)
        e.index += 1
        remaining = list(e.plan.visits[e.index :])
        self._report(e, "visited", [r.id for r in team], remaining=remaining)
        if not remaining:
            self._complete(task_id, e, team)

    def _complete(self, task_id: str, e: Execution, team: list[KinematicRobot]) -> None:
        visits = list(e.plan.task_visits or e.done)
        outcome = logistics.apply(self.world, self.state, e.plan.issue.to_issue(), visits)
        self.state = {r: dict(v) for r, v in outcome.state.items()}
        for robot in team:
            self._release(robot)
        del self.executions[task_id]
        self.completed.add(task_id)
        loaded: dict[str, float] = {}
        for _src, dst, resource, amount in outcome.moves:
            if dst == "fleet":
                loaded[resource] = loaded.get(resource, 0.0) + amount
        # Nothing moves before completion, so nothing is stranded or lost here; what the fleet
        # picked up and could not drop is still on board.
        moved = {r: outcome.delivered.get(r, 0.0) + outcome.removed.get(r, 0.0) for r in loaded}
        carried = {r: a - moved[r] for r, a in loaded.items() if a - moved[r] > 1e-9}
        self._report(
            e,
            "completed",
            [r.id for r in team],
            delivered=dict(outcome.delivered),
            removed=dict(outcome.removed),
            loaded=loaded,
            carried=carried,
        )

    def _report(self, e: Execution, status: Status, robots: list[str], **fields: Any) -> None:
        """Queue an ``ExecutionProgress`` of ``e`` (the sim process publishes the queue)."""
        plan = e.plan
        self._progress.append(
            (
                self.keys.progress(plan.region),
                m.ExecutionProgress(
                    task_id=plan.task_id,
                    revision=plan.revision,
                    region=plan.region,
                    status=status,
                    visited=list(e.done),
                    robots=robots,
                    sim_time=self._time,
                    **fields,
                ),
            )
        )

    def _release(self, robot: KinematicRobot) -> None:
        robot.task_id, robot.target = "", None
        if robot.status != "failed":
            robot.status = "idle"

    def _corner_states(self) -> Outgoing:
        out: Outgoing = []
        for robot in self.robots.values():
            for corner, t in robot.corners:
                state = m.RobotState(
                    robot=robot.id,
                    status=robot.status,  # type: ignore[arg-type]
                    position=corner,
                    task_id=robot.task_id,
                    sim_time=t,
                    waypoint=True,
                )
                out.append((self.keys.robot_state(robot.id), state))
            robot.corners.clear()
        return out

    # --- queries ------------------------------------------------------------------------
    def amounts(self) -> dict[str, dict[str, float]]:
        return {r: dict(v) for r, v in self.state.items()}

    def robot_states(self) -> list[m.RobotState]:
        return [
            m.RobotState(
                robot=r.id,
                status=r.status,  # type: ignore[arg-type]
                position=r.position,
                task_id=r.task_id,
                sim_time=self._time,
            )
            for r in self.robots.values()
        ]

    def plans(self) -> list[m.AllocationPlan]:
        """Running plans as the allocator should see them after a restart: visits made so far in ``done``."""
        return [msgspec.structs.replace(e.plan, done=list(e.done)) for e in self.executions.values()]

    def close(self) -> None:
        pass
