"""The kinematic executor: robots move at their speed along a plan's visits.

Until the PyBullet simulator lands behind the same messages, this is the site: it holds
the resource state (from the world file, then sensors' readings and disturbances),
moves each robot of a plan straight towards the next region at its own speed in
simulated time (``--speedup`` × wall time), and counts a visit when the whole team is
there. When the last visit is made, the repair's resource effects are applied with
``mrta.core.logistics.apply`` over the task's full visit sequence — resources are
accounted at completion, not in transit — and the new readings are published before
the ``completed`` progress, so the monitor always sees the effect first.

Failures: a ``RobotFailure`` (or a ``fail_robot`` command) stops a robot where it is;
its team carries on with the old plan until the allocator sends the next revision.
A ``standby`` command sends the free robots to the standby region.
"""

from __future__ import annotations

import argparse
import math
import threading
import time
from dataclasses import dataclass, field

from mrta.core import logistics
from mrta.core.fleet import fleet_of
from mrta.core.world import EPSILON, World
from mrta.runtime import messages as m
from mrta.runtime.bus.base import Bus
from mrta.runtime.process import Process

STATE_PERIOD = 0.25  # wall seconds between robot-state publications
READINGS_PERIOD = 2.0  # wall seconds between full republications of the readings


@dataclass
class SimRobot:
    id: str
    position: tuple[float, float]
    speed: float
    status: str = "idle"
    task_id: str = ""
    target: str | None = None


@dataclass
class Execution:
    plan: m.AllocationPlan
    index: int = 0
    done: list[str] = field(default_factory=list)


class SimProcess(Process):
    kind = "sim"

    def __init__(self, world: World, bus: Bus, process_id: str | None = None, *, speedup: float = 10.0) -> None:
        super().__init__(world, bus, process_id)
        self.speedup = speedup
        fleet = fleet_of(world)
        self.robots = {
            rid: SimRobot(rid, (float(p[0]), float(p[1])), float(s))
            for rid, p, s in zip(fleet.ids, fleet.positions, fleet.speeds, strict=True)
        }
        self.state: dict[str, dict[str, float]] = world.initial_state()
        self.executions: dict[str, Execution] = {}
        self.completed: set[str] = set()
        self.sim_time = 0.0
        self.seq = 0
        self._last_wall = time.monotonic()
        self._last_states = 0.0
        self._last_readings = 0.0
        self._lock = threading.Lock()  # guards the snapshots the queryables read
        self._snapshot: dict[str, list[tuple[str, bytes]]] = {"resource": [], "plan": [], "robot": []}

    def on_setup(self) -> None:
        k = self.keys
        self.listen(k.plan(), {m.AllocationPlan: self.on_plan})
        self.listen(k.disturbance(), {m.Disturbance: self.on_disturbance})
        self.listen(k.resource(), {m.ResourceReading: self.on_reading})
        self.listen(k.robot_failure(), {m.RobotFailure: self.on_failure})
        self.listen(k.command(), {m.SupervisorCommand: self.on_command})
        self.declare(self.bus.queryable(k.resource(), lambda _s: self._snap("resource")))
        self.declare(self.bus.queryable(k.plan(), lambda _s: self._snap("plan")))
        self.declare(self.bus.queryable(k.robot_state(), lambda _s: self._snap("robot")))
        self._publish_all_readings()
        self._publish_robot_states()

    def _snap(self, what: str) -> list[tuple[str, bytes]]:
        with self._lock:
            return list(self._snapshot[what])

    def _refresh_snapshot(self, what: str, items: list[tuple[str, m.Message]]) -> None:
        encoded = [(key, m.encode(m.stamp(msg, self.id))) for key, msg in items]
        with self._lock:
            self._snapshot[what] = encoded

    # --- readings ----------------------------------------------------------------------
    def _reading(self, region: str, resource: str) -> m.ResourceReading:
        unit = self.world.resource_by_name[resource].unit if resource in self.world.resource_by_name else ""
        self.seq += 1
        return m.ResourceReading(
            region=region, resource=resource, amount=self.state[region].get(resource, 0.0), unit=unit, seq=self.seq
        )

    def _publish_readings(self, changed: list[tuple[str, str]]) -> list[m.ResourceReading]:
        sent = []
        for region, resource in changed:
            reading = self._reading(region, resource)
            self.publish(self.keys.resource(region), reading)
            sent.append(m.stamp(reading, self.id))
        self._refresh_readings()
        return sent

    def _refresh_readings(self) -> None:
        self._refresh_snapshot(
            "resource",
            [
                (self.keys.resource(region), self._reading(region, res))
                for region, held in self.state.items()
                for res in held
            ],
        )

    def _publish_all_readings(self) -> None:
        self._publish_readings([(r, res) for r, held in self.state.items() for res in held])

    def on_disturbance(self, d: m.Disturbance, _key: str) -> None:
        if d.region not in self.state or d.resource not in self.world.resource_by_name:
            self.log.warning("disturbance names unknown %s/%s; ignored", d.region, d.resource)
            return
        held = self.state[d.region]
        held[d.resource] = d.amount if d.mode == "set" else held.get(d.resource, 0.0) + d.amount
        self.log.info("disturbance at %s: %s %s %g", d.region, d.resource, d.mode, d.amount)
        self._publish_readings([(d.region, d.resource)])

    def on_reading(self, r: m.ResourceReading, _key: str) -> None:
        # Readings from sensors are the truth about the site; our own come back to us too.
        if r.source == self.id or r.region not in self.state:
            return
        if abs(self.state[r.region].get(r.resource, math.nan) - r.amount) > EPSILON:
            self.state[r.region][r.resource] = r.amount
            self._refresh_readings()

    # --- plans -------------------------------------------------------------------------
    def on_plan(self, plan: m.AllocationPlan, _key: str) -> None:
        if plan.task_id in self.completed:
            return
        old = self.executions.get(plan.task_id)
        if old is not None and old.plan.revision >= plan.revision:
            return  # a repeat, or an older revision arriving late
        unknown = [r for r in plan.robots if r not in self.robots]
        if unknown or any(v not in self.world.region_by_id for v in plan.visits):
            self.log.warning("plan %s names unknown robots or regions; ignored", plan.task_id)
            return
        if old is not None:
            for rid in old.plan.robots:
                if rid not in plan.robots and self.robots[rid].task_id == plan.task_id:
                    self._release(self.robots[rid])
        for rid in plan.robots:
            robot = self.robots[rid]
            if robot.status == "failed":
                continue
            if robot.task_id and robot.task_id != plan.task_id:
                self.log.warning("robot %s taken from %s for %s", rid, robot.task_id, plan.task_id)
            robot.task_id, robot.status = plan.task_id, "moving"
        self.executions[plan.task_id] = Execution(plan=plan, done=list(plan.done))
        self.publish(
            self.keys.progress(plan.task_id),
            m.ExecutionProgress(
                task_id=plan.task_id,
                revision=plan.revision,
                region=plan.region,
                status="started",
                visited=list(plan.done),
                remaining=list(plan.visits),
                robots=list(plan.robots),
                sim_time=self.sim_time,
            ),
        )
        self._refresh_plans()
        self._publish_robot_states()

    def _refresh_plans(self) -> None:
        self._refresh_snapshot("plan", [(self.keys.plan(tid), msg_with_done(e)) for tid, e in self.executions.items()])

    def _release(self, robot: SimRobot) -> None:
        robot.task_id, robot.target = "", None
        if robot.status != "failed":
            robot.status = "idle"

    # --- failures and commands ------------------------------------------------------------
    def on_failure(self, f: m.RobotFailure, _key: str) -> None:
        if f.source == self.id:
            return
        self._fail(f.robot, f.reason or "injected")

    def _fail(self, robot_id: str, reason: str) -> None:
        robot = self.robots.get(robot_id)
        if robot is None or robot.status == "failed":
            return
        robot.status, robot.target = "failed", None
        self.log.warning("robot %s failed (%s) on %s", robot_id, reason, robot.task_id or "no task")
        self._publish_robot_states()

    def on_command(self, c: m.SupervisorCommand, _key: str) -> None:
        if c.action == "fail_robot" and c.robot:
            self._fail(c.robot, c.reason or "commanded")
        elif c.action == "repair_robot" and c.robot in self.robots:
            robot = self.robots[c.robot]
            robot.status, robot.task_id = "idle", ""
            self._publish_robot_states()
        elif c.action == "standby":
            region = c.region or self.world.site.standby
            if region in self.world.region_by_id:
                for robot in self.robots.values():
                    if not robot.task_id and robot.status != "failed":
                        robot.status, robot.target = "standby", region

    # --- time -----------------------------------------------------------------------------
    def on_tick(self, now: float) -> None:
        dt = (now - self._last_wall) * self.speedup
        self._last_wall = now
        self.sim_time += dt
        for robot in self.robots.values():
            if robot.status == "standby" and robot.target:
                self._move(robot, robot.target, dt)
        for task_id, execution in list(self.executions.items()):
            self._advance(task_id, execution, dt)
        if now - self._last_states >= STATE_PERIOD:
            self._publish_robot_states()
        if now - self._last_readings >= READINGS_PERIOD:
            self._last_readings = now
            self._publish_all_readings()

    def _move(self, robot: SimRobot, region: str, dt: float) -> bool:
        """Move towards ``region``'s centre; True once there."""
        tx, ty = self.world.region(region).center
        x, y = robot.position
        dist = math.hypot(tx - x, ty - y)
        step = robot.speed * dt
        if dist <= step or dist < 1e-9:
            robot.position = (tx, ty)
            return True
        robot.position = (x + (tx - x) * step / dist, y + (ty - y) * step / dist)
        return False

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
        self.publish(
            self.keys.progress(task_id),
            m.ExecutionProgress(
                task_id=task_id,
                revision=e.plan.revision,
                region=e.plan.region,
                status="visited",
                visited=list(e.done),
                remaining=remaining,
                robots=[r.id for r in team],
                sim_time=self.sim_time,
            ),
        )
        if remaining:
            self._refresh_plans()
            return
        self._complete(task_id, e, team)

    def _complete(self, task_id: str, e: Execution, team: list[SimRobot]) -> None:
        issue = e.plan.issue.to_issue()
        visits = list(e.plan.task_visits or e.done)
        before = {r: dict(v) for r, v in self.state.items()}
        outcome = logistics.apply(self.world, self.state, issue, visits)
        self.state = {r: dict(v) for r, v in outcome.state.items()}
        changed = [
            (r, res)
            for r, held in self.state.items()
            for res, amount in held.items()
            if abs(before.get(r, {}).get(res, math.nan) - amount) > EPSILON or res not in before.get(r, {})
        ]
        # Readings first: whoever sees "completed" has already seen what it changed.
        readings = self._publish_readings(changed)
        for robot in team:
            self._release(robot)
        del self.executions[task_id]
        self.completed.add(task_id)
        self.publish(
            self.keys.progress(task_id),
            m.ExecutionProgress(
                task_id=task_id,
                revision=e.plan.revision,
                region=e.plan.region,
                status="completed",
                visited=list(e.done),
                remaining=[],
                robots=[r.id for r in team],
                delivered=dict(outcome.delivered),
                removed=dict(outcome.removed),
                sim_time=self.sim_time,
                readings=readings,
            ),
        )
        self.log.info(
            "task %s completed at t=%.1f: delivered %s removed %s",
            task_id,
            self.sim_time,
            outcome.delivered or "-",
            outcome.removed or "-",
        )
        self._refresh_plans()
        self._publish_robot_states()

    def _publish_robot_states(self) -> None:
        self._last_states = time.monotonic()
        items = []
        for robot in self.robots.values():
            state = m.RobotState(
                robot=robot.id,
                status=robot.status,
                position=robot.position,  # type: ignore[arg-type]
                task_id=robot.task_id,
                sim_time=self.sim_time,
            )
            self.publish(self.keys.robot_state(robot.id), state)
            items.append((self.keys.robot_state(robot.id), state))
        self._refresh_snapshot("robot", items)

    def status(self) -> str:
        return f"t={self.sim_time:.1f}, running {len(self.executions)}, completed {len(self.completed)}"


def msg_with_done(e: Execution) -> m.AllocationPlan:
    """The running plan as the allocator should see it after a restart: visits made so far in ``done``."""
    import msgspec

    return msgspec.structs.replace(e.plan, done=list(e.done))


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--speedup", type=float, default=10.0, help="simulated seconds per wall second")


def build(world: World, bus: Bus, args: argparse.Namespace) -> Process:
    return SimProcess(world, bus, args.id, speedup=args.speedup)
