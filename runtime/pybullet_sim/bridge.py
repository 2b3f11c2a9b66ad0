"""Between the simulator and the bus: messages in, engine calls; engine records, messages out.

The runtime's ``sim`` process (``mrta sim --engine pybullet``) is meant to hold one
``BusBridge`` and call, from its own thread (never from a bus callback):

    bridge.on_plan(plan)            for each AllocationPlan (a higher revision replaces a task's team)
    bridge.on_failure(failure)      for each RobotFailure (and a ``fail_robot`` command)
    bridge.on_disturbance(d)        for each Disturbance
    bridge.pump(dt)                 every tick: steps the engine, returns (key, message) pairs to publish

``pump`` returns readings that changed, robot states, and ExecutionProgress
(``started``, ``visited`` per region, ``completed`` or ``aborted`` with the remainder
in ``detail``) — readings before progress, so the monitor always sees an effect first.
"""

from __future__ import annotations

import json
from typing import Any

from mrta.core.issue import describe
from mrta.core.world import EPSILON, World
from mrta.runtime import messages as m
from mrta.runtime.keys import Keys
from mrta.runtime.pybullet_sim.engine import PyBulletSimulator
from mrta.runtime.pybullet_sim.records import EventKind, RobotStatus, SimEvent, TaskStatus
from mrta.runtime.pybullet_sim.task import Task

_STATUS = {
    RobotStatus.IDLE: "idle",
    RobotStatus.MOVING: "moving",
    RobotStatus.WAITING: "moving",
    RobotStatus.SERVICING: "working",
    RobotStatus.FAILED: "failed",
}


class BusBridge:
    def __init__(self, world: World, sim: PyBulletSimulator) -> None:
        self.world = world
        self.sim = sim
        self.keys = Keys(world.site.name)
        self._published: dict[tuple[str, str], float] = {}
        # Bus task id -> (revision, engine task id).
        self._tasks: dict[str, tuple[int, str]] = {}
        self._bus_id: dict[str, str] = {}
        self._visited: dict[str, list[str]] = {}

    # --- messages in ----------------------------------------------------------------------
    def on_plan(self, plan: m.AllocationPlan) -> Task | None:
        known = self._tasks.get(plan.task_id)
        if known is not None and known[0] >= plan.revision:
            return None  # a repeat or a late older revision
        state = self.sim.readings()
        issue = describe(self.world, state, plan.region)
        if issue is None:
            return None  # already restored (another task, or a sensor correction)
        robots = [r for r in plan.robots if self.sim.robot(r).status is not RobotStatus.FAILED]
        if not robots:
            return None
        # A new revision starts over from the region's current need with the full visit
        # sequence: the new team carries nothing yet, so it must visit the sources again.
        visits = plan.task_visits or plan.visits
        task = Task.from_issue(self.world, state, issue, robots, visits, formula=plan.formula)
        self.sim.execute(task)
        self._tasks[plan.task_id] = (plan.revision, task.id)
        self._bus_id[task.id] = plan.task_id
        return task

    def on_failure(self, failure: m.RobotFailure) -> None:
        self.sim.fail_robot(failure.robot, reason=failure.reason or "reported on the bus")

    def on_disturbance(self, d: m.Disturbance) -> None:
        held = self.sim.readings().get(d.region, {}).get(d.resource, 0.0)
        delta = d.amount - held if d.mode == "set" else d.amount
        self.sim.disturb(d.region, d.resource, delta, reason=f"bus ({d.mode})")

    # --- messages out ---------------------------------------------------------------------
    def pump(self, dt: float) -> list[tuple[str, m.Message]]:
        events = self.sim.step(dt)
        out: list[tuple[str, m.Message]] = self.readings()
        out += [(self.keys.robot_state(r.id), self._robot_state(r.id)) for r in self.sim.robots()]
        out += self.progress(events)
        return out

    def readings(self, everything: bool = False) -> list[tuple[str, m.Message]]:
        out: list[tuple[str, m.Message]] = []
        for region, held in self.sim.readings().items():
            for resource, amount in held.items():
                last = self._published.get((region, resource))
                if everything or last is None or abs(last - amount) > EPSILON:
                    self._published[(region, resource)] = amount
                    unit = self.world.resource_by_name[resource].unit if resource in self.world.resource_by_name else ""
                    out.append(
                        (
                            self.keys.resource(region),
                            m.ResourceReading(region=region, resource=resource, amount=amount, unit=unit),
                        )
                    )
        return out

    def _robot_state(self, robot_id: str) -> m.RobotState:
        r = self.sim.robot(robot_id)
        return m.RobotState(
            robot=r.id,
            status=_STATUS[r.status],  # type: ignore[arg-type]
            position=r.position,
            task_id=self._bus_id.get(r.task, r.task),
            sim_time=self.sim.time,
        )

    def progress(self, events: list[SimEvent]) -> list[tuple[str, m.Message]]:
        out: list[tuple[str, m.Message]] = []
        for e in events:
            bus_id = self._bus_id.get(e.task)
            if bus_id is None:
                continue
            outcome = self.sim.task(e.task)
            common: dict[str, Any] = {
                "task_id": bus_id,
                "revision": self._tasks[bus_id][0],
                "region": outcome.region,
                "robots": list(outcome.robots),
                "sim_time": e.t,
            }
            if e.kind is EventKind.TASK_STARTED:
                out.append(
                    (
                        self.keys.progress(bus_id),
                        m.ExecutionProgress(status="started", remaining=list(outcome.visits), **common),
                    )
                )
            elif e.kind is EventKind.ROBOT_DONE or (e.kind is EventKind.ARRIVED and e.region):
                visited = self._visited.setdefault(e.task, [])
                if e.kind is EventKind.ARRIVED and e.region not in visited:
                    visited.append(e.region)
                    remaining = [v for v in outcome.visits if v not in visited]
                    out.append(
                        (
                            self.keys.progress(bus_id),
                            m.ExecutionProgress(status="visited", visited=list(visited), remaining=remaining, **common),
                        )
                    )
            elif e.kind in (EventKind.TASK_FINISHED, EventKind.TASK_INCOMPLETE):
                done = outcome.status is TaskStatus.FINISHED
                detail = "" if done or outcome.remainder is None else json.dumps(outcome.remainder.to_dict())
                out.append(
                    (
                        self.keys.progress(bus_id),
                        m.ExecutionProgress(
                            status="completed" if done else "aborted",
                            visited=list(self._visited.get(e.task, [])),
                            delivered=outcome.delivered,
                            removed=outcome.removed,
                            detail=detail,
                            **common,
                        ),
                    )
                )
        return out
