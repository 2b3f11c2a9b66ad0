"""Between the simulator and the bus: messages in, engine calls; engine records, messages out.

The runtime's ``sim`` process (``mrta sim --engine pybullet``) holds one ``BusBridge`` and
calls it from its own thread (never from a bus callback); it is an engine in the sense of
``mrta.runtime.engine``:

    bridge.on_plan(plan)            for each AllocationPlan (a higher revision replaces a task's team)
    bridge.on_failure(failure)      for each RobotFailure (``fail_robot`` for a command)
    bridge.on_disturbance(d)        for each Disturbance (``set_amount`` for a sensor's reading)
    bridge.pump(dt)                 every tick: steps the engine, returns (key, message) pairs to publish

``pump`` returns readings that changed, robot states, and ExecutionProgress — readings
before progress, so the monitor always sees an effect first.

One bus task may take several engine tasks. When robots of a task fail, the engine task
ends ``incomplete`` once its survivors have delivered their shares; the allocator's next
revision then starts a new engine task for what the region still lacks (with the full
visit sequence). Cargo on the broken robots stays theirs until then: the new team first
drives to each broken robot and takes its cargo over, and loads that much less at the
suppliers; what it has no room for, and what is still stranded when the task ends, is
written off as ``lost`` (docs/semantics.md, "Cargo on a robot that breaks down").
A revision that arrives while the old engine task still runs waits for it. The bus sees
one ``started`` per revision and one ``completed`` at the end — or ``aborted`` (the
remainder in ``detail``) when the task cannot go on: a supplier ran dry, or no revision
came within ``revision_wait`` seconds. Every progress message carries the task's cargo
accounting so far (``loaded`` = ``delivered`` + ``removed`` + ``lost`` + ``carried``).
"""

from __future__ import annotations

import json
import logging
from dataclasses import dataclass, field
from typing import Any

import msgspec

from mrta.core.issue import Issue, describe
from mrta.core.world import World
from mrta.runtime import messages as m
from mrta.runtime.engine.base import Outgoing, ReadingTracker, bad_amount
from mrta.runtime.keys import Keys
from mrta.runtime.pybullet_sim.engine import PyBulletSimulator
from mrta.runtime.pybullet_sim.records import EventKind, RobotStatus, SimEvent, TaskOutcome, TaskStatus
from mrta.runtime.pybullet_sim.task import SimInputError, Task

log = logging.getLogger("mrta.sim")

_STATUS = {
    RobotStatus.IDLE: "idle",
    RobotStatus.MOVING: "moving",
    RobotStatus.WAITING: "moving",
    RobotStatus.SERVICING: "working",
    RobotStatus.FAILED: "failed",
}


@dataclass
class _BusTask:
    plan: m.AllocationPlan  # the latest revision received
    engine_task: str = ""  # the engine task running for it ("" between engine tasks)
    pending: m.AllocationPlan | None = None  # a revision waiting for the running engine task to end
    held_since: float | None = None  # robots failed: waiting (sim time) for the next revision
    engine_tasks: list[str] = field(default_factory=list)  # every engine task it took, in order
    visited: list[str] = field(default_factory=list)


class BusBridge:
    name = "pybullet"

    def __init__(self, world: World, sim: PyBulletSimulator, *, revision_wait: float = 60.0) -> None:
        self.world = world
        self.sim = sim
        self.keys = Keys(world.site.name)
        self.revision_wait = revision_wait
        self._tracker = ReadingTracker(world, self.keys)
        self._tasks: dict[str, _BusTask] = {}
        self._bus_id: dict[str, str] = {}  # engine task id -> bus task id
        self._visited: dict[str, list[str]] = {}  # engine task id -> regions reached, in order
        self._standby: set[str] = set()  # engine tasks that only park robots
        # Robots sent to standby stay ``standby`` until a plan takes them (as in the kinematic
        # engine), not only while their parking task runs: once there, the engine calls them idle.
        self._parked: set[str] = set()
        self._done: set[str] = set()  # bus tasks that had their completed/aborted
        # Cargo the robots carried for a bus task in the last life of a restarted simulator.
        self._aboard: dict[str, list[tuple[str, dict[str, float]]]] = {}
        self._progress: Outgoing = []

    @property
    def sim_time(self) -> float:
        return self.sim.time

    # --- messages in ----------------------------------------------------------------------
    def on_plan(self, plan: m.AllocationPlan) -> Task | None:
        """Follow a plan; the engine task it started now, if any."""
        known = self._tasks.get(plan.task_id)
        if plan.task_id in self._done or (known is not None and known.plan.revision >= plan.revision):
            return None  # over already, a repeat, or a late older revision
        for rid in plan.robots:
            self.sim.robot(rid)  # SimInputError for a robot the site does not have
        if known is None:
            known = self._tasks[plan.task_id] = _BusTask(plan=plan)
        known.plan, known.held_since = plan, None
        if known.engine_task and self.sim.task(known.engine_task).status is TaskStatus.RUNNING:
            # The survivors are still delivering their shares: the new team starts after them.
            known.pending = plan
            return None
        return self._start(known, plan)

    def on_failure(self, failure: m.RobotFailure) -> None:
        self.fail_robot(failure.robot, failure.reason or "reported on the bus")

    def on_disturbance(self, d: m.Disturbance) -> None:
        held = self.sim.readings().get(d.region, {}).get(d.resource, 0.0)
        self.set_amount(d.region, d.resource, d.amount if d.mode == "set" else held + d.amount, f"bus ({d.mode})")

    def fail_robot(self, robot_id: str, reason: str = "") -> bool:
        if self.sim.robot(robot_id).status is RobotStatus.FAILED:
            return False
        self.sim.fail_robot(robot_id, reason=reason)
        return True

    def repair_robot(self, robot_id: str) -> bool:
        """The robot works again where it stands; cargo it still held is written off (lost)."""
        return self.sim.repair_robot(robot_id)

    def standby(self, region: str) -> None:
        free = [r.id for r in self.sim.robots() if r.status is RobotStatus.IDLE and not r.task]
        if not free:
            return
        task = Task(region=region, issue=Issue(region=region), visits=(region,), robots=tuple(free))
        self.sim.execute(task)
        self._standby.add(task.id)
        self._parked.update(free)

    def restore(self, sim_time: float, robots: list[m.RobotState]) -> None:
        """A restarted simulator: robots where the last life left them, failed ones failed, its clock,
        and what they carried back on board once their task resumes (so nothing is loaded twice)."""
        self.sim.time = max(self.sim.time, sim_time)
        for s in robots:
            self.sim.place(s.robot, (float(s.position[0]), float(s.position[1])))
            if s.status == "failed":
                self.fail_robot(s.robot, "failed before the restart")
            cargo = {r: a for r, a in s.cargo.items() if a > 1e-9}
            if cargo and s.task_id:
                self._aboard.setdefault(s.task_id, []).append((s.robot, cargo))
                log.info(
                    "%s carried %s for %s before the restart; back on board when it resumes", s.robot, cargo, s.task_id
                )

    def set_amount(self, region: str, resource: str, amount: float, reason: str = "") -> None:
        problem = bad_amount(amount)
        if problem is not None:
            log.warning("%s amount at %s refused (%s): %s", resource, region, reason or "set", problem)
            return
        held = self.sim.readings().get(region, {}).get(resource, 0.0)
        self.sim.disturb(region, resource, amount - held, reason=reason)

    # --- messages out ---------------------------------------------------------------------
    def pump(self, dt: float) -> Outgoing:
        self.sim.step(dt)
        # Drained, not step's own list: execute() and fail_robot() emit between steps too.
        self._progress += self.progress(self.sim.drain_events())
        self._give_up_waiting()
        progress, self._progress = self._progress, []
        out: Outgoing = self.readings()
        out += self._corner_states()
        out += [(self.keys.robot_state(s.robot), s) for s in self.robot_states()]
        return out + progress

    def _corner_states(self) -> Outgoing:
        """A state at each path corner a robot turned since the last pump (``waypoint``)."""
        out: Outgoing = []
        for robot_id, corners in self.sim.drain_corners().items():
            now = self._robot_state(robot_id)
            for t, x, y in corners:
                state = msgspec.structs.replace(now, position=(x, y), sim_time=t, waypoint=True)
                out.append((self.keys.robot_state(robot_id), state))
        return out

    def readings(self, everything: bool = False) -> Outgoing:
        """Readings that changed since they were last returned (all of them with ``everything``)."""
        return self._tracker.changed(self.sim.readings(), everything)

    def amounts(self) -> dict[str, dict[str, float]]:
        return self.sim.readings()

    def robot_states(self) -> list[m.RobotState]:
        return [self._robot_state(r.id) for r in self.sim.robots()]

    def _robot_state(self, robot_id: str) -> m.RobotState:
        r = self.sim.robot(robot_id)
        parking = r.id in self._parked and (not r.task or r.task in self._standby)
        task = r.task
        if r.status is RobotStatus.FAILED and not task and r.cargo:
            # Stranded: a broken robot stays on the task it carries cargo for (a restart resumes it).
            task = next(iter(self.sim.cargo_tasks(robot_id)), "")
        return m.RobotState(
            robot=r.id,
            status="standby" if parking and r.status is not RobotStatus.FAILED else _STATUS[r.status],  # type: ignore[arg-type]
            position=r.position,
            task_id="" if parking else self._bus_id.get(task, task),
            sim_time=self.sim.time,
            cargo=dict(r.cargo),
        )

    def plans(self) -> list[m.AllocationPlan]:
        """Plans not over yet, with the regions reached so far in ``done`` (for a restarted allocator)."""
        return [
            msgspec.structs.replace(t.plan, done=list(t.visited))
            for tid, t in self._tasks.items()
            if tid not in self._done
        ]

    def progress(self, events: list[SimEvent]) -> Outgoing:
        out: Outgoing = []
        for e in events:
            bus_id = self._bus_id.get(e.task)
            if bus_id is None:
                continue
            bus_task = self._tasks[bus_id]
            outcome = self.sim.task(e.task)
            common = self._common(bus_task, outcome.robots, e.t)
            if e.kind is EventKind.CARGO_LOST:
                log.warning(
                    "task %s: %g %s on %s written off as lost (%s)", bus_id, e.amount, e.resource, e.robot, e.detail
                )
            elif e.kind is EventKind.CARGO_RECOVERED:
                log.info("task %s: %s took %g %s over %s", bus_id, e.robot, e.amount, e.resource, e.detail)
            elif e.kind is EventKind.TASK_STARTED:
                out.append(self._message(bus_id, status="started", remaining=list(outcome.visits), **common))
            elif e.kind is EventKind.ARRIVED and e.region:
                visited = self._visited.setdefault(e.task, [])
                if e.region not in visited:
                    visited.append(e.region)
                    bus_task.visited = list(visited)
                    remaining = [v for v in outcome.visits if v not in visited]
                    out.append(
                        self._message(bus_id, status="visited", visited=list(visited), remaining=remaining, **common)
                    )
            elif e.kind in (EventKind.TASK_FINISHED, EventKind.TASK_INCOMPLETE):
                out += self._engine_task_ended(bus_task, outcome, e.t)
        return out

    # --- one bus task over several engine tasks -------------------------------------------
    def _start(self, bus_task: _BusTask, plan: m.AllocationPlan) -> Task | None:
        bus_task.pending, bus_task.engine_task = None, ""
        state = self.sim.readings()
        issue = describe(self.world, state, plan.region)
        for robot, cargo in self._aboard.pop(plan.task_id, []):
            key = f"{plan.task_id}@resumed"
            self.sim.load_cargo(robot, key, cargo, plan.issue.to_issue())
            self._bus_id[key] = plan.task_id
            if key not in bus_task.engine_tasks:
                bus_task.engine_tasks.append(key)
        stranded = self.sim.stranded(bus_task.engine_tasks, working_too=True)
        if issue is None and not stranded:
            # Already restored (by the survivors, another task, or a sensor correction).
            self._progress.append(self._finish(bus_task, "completed", self.sim.time))
            return None
        robots = [r for r in plan.robots if self.sim.robot(r).status is not RobotStatus.FAILED]
        if not robots:
            bus_task.held_since = self.sim.time  # the whole team is down: wait for a revision
            return None
        visits = plan.task_visits or [*plan.done, *plan.visits]  # the whole sequence: loads are planned on it
        # Restored but with cargo stranded (a surplus taken away, not yet at the acceptor): the
        # new team only takes the cargo where it was going.
        issue = issue or Issue(region=plan.region)
        task = Task.from_issue(self.world, state, issue, robots, visits, formula=plan.formula)
        # The new team first takes over what the broken robots of this task still carry.
        self.sim.execute(task, recover=stranded)
        self._parked.difference_update(robots)
        bus_task.engine_task = task.id
        bus_task.engine_tasks.append(task.id)
        self._bus_id[task.id] = plan.task_id
        return task

    def _engine_task_ended(self, bus_task: _BusTask, outcome: TaskOutcome, t: float) -> Outgoing:
        if bus_task.pending is not None:
            self._start(bus_task, bus_task.pending)
            return []
        restored = describe(self.world, self.sim.readings(), outcome.region) is None
        if outcome.status is TaskStatus.FINISHED or (restored and not self.sim.stranded(bus_task.engine_tasks)):
            return [self._finish(bus_task, "completed", t)]
        if outcome.remainder is not None and outcome.remainder.failed_robots:
            bus_task.held_since = t  # the allocator is sending the next revision
            return []
        return [self._finish(bus_task, "aborted", t, outcome)]

    def _give_up_waiting(self) -> None:
        for bus_task in self._tasks.values():
            held = bus_task.held_since
            if (
                held is not None
                and bus_task.plan.task_id not in self._done
                and self.sim.time - held > self.revision_wait
            ):
                outcome = self.sim.task(bus_task.engine_task) if bus_task.engine_task else None
                self._progress.append(self._finish(bus_task, "aborted", self.sim.time, outcome))

    def _finish(
        self, bus_task: _BusTask, status: str, t: float, outcome: TaskOutcome | None = None
    ) -> tuple[str, m.Message]:
        bus_task.held_since = None
        self._done.add(bus_task.plan.task_id)
        # Over: what is still stranded on broken robots will not reach the region.
        for s in self.sim.stranded(bus_task.engine_tasks):
            self.sim.write_off(s.robot, s.task, why=f"task {status} with it still on board")
        detail = ""
        if outcome is not None and outcome.remainder is not None:
            detail = json.dumps(outcome.remainder.to_dict())
        robots = (
            list(self.sim.task(bus_task.engine_task).robots) if bus_task.engine_task else list(bus_task.plan.robots)
        )
        return self._message(
            bus_task.plan.task_id,
            status=status,
            visited=list(bus_task.visited),
            detail=detail,
            **self._common(bus_task, robots, t),
        )

    def _common(self, bus_task: _BusTask, robots: Any, t: float) -> dict[str, Any]:
        plan = bus_task.plan
        return {
            "revision": plan.revision,
            "region": plan.region,
            "robots": list(robots),
            "sim_time": t,
            **self.accounts(bus_task),
        }

    def accounts(self, bus_task: _BusTask) -> dict[str, dict[str, float]]:
        """The task's cargo accounting over all its engine tasks (the progress fields)."""
        sums: dict[str, dict[str, float]] = {k: {} for k in ("loaded", "delivered", "removed", "recovered", "lost")}
        for task_id in bus_task.engine_tasks:
            outcome = self.sim.task(task_id)
            for name, amounts in (
                ("loaded", outcome.loaded),
                ("delivered", outcome.delivered),
                ("removed", outcome.removed),
                ("recovered", outcome.recovered),
                ("lost", outcome.lost),
            ):
                for res, amount in amounts.items():
                    if amount > 1e-9:
                        sums[name][res] = round(sums[name].get(res, 0.0) + amount, 9)
        return {**sums, "carried": self.sim.carried(bus_task.engine_tasks)}

    def _message(self, bus_id: str, **fields: Any) -> tuple[str, m.Message]:
        return (self.keys.progress(fields["region"]), m.ExecutionProgress(task_id=bus_id, **fields))

    def close(self) -> None:
        self.sim.close()


__all__ = ["BusBridge", "SimInputError"]
