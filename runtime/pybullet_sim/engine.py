"""The PyBullet simulator: a site's floor, its robots, and the tasks they execute.

Lifecycle: ``PyBulletSimulator(world)`` builds the scene (DIRECT mode, no display) →
``execute(task)`` hands robots their visits → ``step(dt)`` / ``run()`` advance simulated
time → ``readings()``, ``robots()``, ``tasks()``, ``drain_events()`` report → ``close()``.
Faults and disturbances come from calls (``fail_robot``, ``disturb``, ``dry_supplier``)
or from a scenario (``schedule``). Nothing here knows the bus: the runtime's ``sim``
process turns bus messages into these calls and the records into messages.

Time runs as fast as the CPU allows unless ``time_factor`` is set: with ``time_factor=10``
ten simulated seconds take one wall-clock second (``step`` sleeps to keep pace).
"""

from __future__ import annotations

import math
import time
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import msgspec
import pybullet as p

from mrta.core.fleet import fleet_of
from mrta.core.issue import Issue, describe
from mrta.core.world import EPSILON, World
from mrta.plugins.robots import robot_type
from mrta.runtime import runlog
from mrta.runtime.pybullet_sim import scene
from mrta.runtime.pybullet_sim.floor import site_floor
from mrta.runtime.pybullet_sim.planner import Disc, Obstacle, Point
from mrta.runtime.pybullet_sim.records import (
    EventKind,
    Remainder,
    RobotState,
    RobotStatus,
    SimEvent,
    Stranded,
    TaskOutcome,
    TaskStatus,
)
from mrta.runtime.pybullet_sim.robot import CONTACT_MARGIN, Leg, SimRobot
from mrta.runtime.pybullet_sim.scenario import (
    ANY_ROBOT,
    Disturbance,
    RobotFailure,
    Scenario,
    ScenarioEvent,
    SupplierDry,
)
from mrta.runtime.pybullet_sim.task import Action, SimInputError, Task, TaskError, fleet_actions, robot_shares

TRACE_INTERVAL = 0.25  # seconds of simulated time between recorded path points
# How far a straight line between published positions may stray from the track (metres):
# far less than the clearance the planner keeps from walls.
CORNER_TOLERANCE = 0.03
# Simulated seconds between path searches of a robot backing out of a tight spot.
HEMMED_REPLAN = 0.2
# Simulated seconds a robot may stay boxed in before it fails with "no path", when even the
# robots that will not move (parked or broken) leave it no way out: a broken robot stays for
# good and a parked one moves only when a task needs it. The allocator then reallocates.
HEMMED_GIVE_UP = 30.0
# A moving robot that has not come STALL_PROGRESS metres closer to its goal for STALL_TIME
# simulated seconds (plus a little, different per robot) plans round everyone.
STALL_PROGRESS = 0.05
STALL_TIME = 6.0


@dataclass
class _TaskRun:
    task: Task
    started: float
    planned: list[list[Action]]
    status: TaskStatus = TaskStatus.RUNNING
    ended: float | None = None
    delivered: dict[str, float] = field(default_factory=dict)
    removed: dict[str, float] = field(default_factory=dict)
    failed: dict[str, tuple[str, ...]] = field(default_factory=dict)  # robot -> visits it never made
    loaded: dict[str, float] = field(default_factory=dict)
    recovered: dict[str, float] = field(default_factory=dict)
    lost: dict[str, float] = field(default_factory=dict)
    # Planned recoveries that found less on the broken robot (repaired and written off meanwhile).
    short: dict[str, float] = field(default_factory=dict)

    def planned_total(self, kind: str, region_is_dest: bool) -> dict[str, float]:
        out: dict[str, float] = {}
        for visit in self.planned:
            for a in visit:
                if a.kind == kind and (a.region == self.task.region) == region_is_dest:
                    out[a.resource] = out.get(a.resource, 0.0) + a.amount
        return out


@dataclass
class _Pending:
    event: ScenarioEvent
    due: float | None  # None until its ``after_task`` has started
    task: Task | None = None  # the task that armed it


class PyBulletSimulator:
    def __init__(
        self,
        world: World,
        *,
        obstacles: Iterable[Obstacle | Mapping[str, Any]] = (),
        state: Mapping[str, Mapping[str, float]] | None = None,
        gui: bool = False,
        time_step: float = 0.05,
        time_factor: float = 0.0,
        service_time: float = 1.0,
        resolution: float = 0.25,
        zone_size: float = 1.0,
        clearance_margin: float = 0.15,
        patience: float = 1.5,
    ) -> None:
        self.world = world
        self.time_step = time_step
        self.time_factor = time_factor
        self.service_time = service_time
        self.clearance_margin = clearance_margin
        self.patience = patience
        self.zone_size = zone_size
        self.time = 0.0
        self._state: dict[str, dict[str, float]] = {
            r: dict(v) for r, v in (state if state is not None else world.initial_state()).items()
        }
        for region in world.regions:
            self._state.setdefault(region.id, {})
        self._events: list[SimEvent] = []
        self._undrained = 0
        self._tasks: dict[str, _TaskRun] = {}
        self._pending: list[_Pending] = []
        self._history: list[tuple[float, dict[str, dict[str, float]]]] = [(0.0, self.readings())]
        self._segments: list[runlog.Segment] = []
        self._open_segment: dict[str, tuple[str, float, str, str]] = {}
        self._collisions = 0
        self._corners: dict[str, list[tuple[float, float, float]]] = {}
        self._touching: set[tuple[int, int]] = set()
        self._wall_start: float | None = None
        self._sim_start = 0.0

        self.client = int(p.connect(p.GUI if gui else p.DIRECT))
        p.setGravity(0, 0, -9.81, physicsClientId=self.client)
        p.setPhysicsEngineParameter(fixedTimeStep=time_step, physicsClientId=self.client)

        fleet = fleet_of(world)
        kinds = [robot_type(c) for c in fleet.classes]
        floor = site_floor(world, obstacles, resolution=resolution, zone_size=zone_size)
        self.obstacles, self.bounds, self.grid = floor.obstacles, floor.bounds, floor.grid
        scene.add_floor(self.client, self.bounds)
        for i, region in enumerate(world.regions):
            scene.add_zone(self.client, region.center, zone_size, scene.region_colour(i))
        for ob in self.obstacles:
            scene.add_obstacle(self.client, ob)
        self._robots: dict[str, SimRobot] = {}
        for i, rid in enumerate(fleet.ids):
            pos = (float(fleet.positions[i, 0]), float(fleet.positions[i, 1]))
            body = scene.add_robot(self.client, kinds[i], pos)
            self._robots[rid] = SimRobot(
                id=rid,
                robot_class=fleet.classes[i],
                kind=kinds[i],
                body=body,
                speed=float(fleet.speeds[i]) or kinds[i].speed,
                capabilities=fleet.capabilities_of(i) or dict(kinds[i].capabilities),
                position=pos,
                trace=[(0.0, pos[0], pos[1])],
            )
        self._slots = _slot_offsets(len(self._robots), zone_size)
        # More spots round each region than robots: where to stop when one's own is taken.
        self._spare_slots = _slot_offsets(2 * len(self._robots) + 12, zone_size)

    # --- lifecycle ----------------------------------------------------------------------
    def close(self) -> None:
        if self.client >= 0 and p.isConnected(self.client):
            p.disconnect(self.client)
        self.client = -1

    def __enter__(self) -> PyBulletSimulator:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    # --- commands -------------------------------------------------------------------------
    def execute(self, plan: Task | Mapping[str, Any], recover: Sequence[Stranded] = ()) -> Task:
        """Start a task (or a solver repair dict: region, visits, allocation[].robot); returns it.

        ``recover``: cargo stranded on broken robots (``stranded()``) that this task's team
        picks up first, each robot driving to the broken one, and takes where it was going
        (the region, or for a surplus an acceptor on the visits). The team loads that much
        less at the suppliers. What the team has no room for is written off as lost.
        """
        task = plan if isinstance(plan, Task) else Task.from_repair(self.world, self._state, plan)
        self._check_task(task)
        team = {rid: self._robots[rid].capabilities for rid in task.robots}
        to_dest, to_acceptor = self._split_stranded(recover)
        bound = _totals(to_dest)
        capacity = {res: sum(c.get(self.world.capability_for(res), 0.0) for c in team.values()) for res in bound}
        covered = {res: min(amount, capacity[res]) for res, amount in bound.items()}
        # Planned on what the suppliers hold less what running teams are still on their way to
        # load there: two repairs inferred from the same readings must not count on the same water.
        planned = fleet_actions(self.world, self._unclaimed(), _less(task.issue, covered, capacity), task.visits)
        shares = robot_shares(self.world, team, planned)
        self._tasks[task.id] = _TaskRun(task=task, started=self.time, planned=planned)
        self._emit(EventKind.TASK_STARTED, task=task.id, region=task.region, detail=" -> ".join(task.visits))
        pickups = self._plan_recovery(task, team, shares, planned, to_dest, to_acceptor)
        for rid in task.robots:
            robot = self._robots[rid]
            for source, actions in pickups.get(rid, {}).items():
                if source == rid:  # its own cargo, of an earlier task: nowhere to drive
                    for action in actions:
                        self._recover(robot, self._tasks[task.id], action)
                    continue
                robot.legs.append(Leg(task.id, -1, "", self._beside(robot, self._robots[source]), actions))
            for k, region in enumerate(task.visits):
                robot.legs.append(Leg(task.id, k, region, self._goal(robot, region), shares[rid][k]))
            robot.cargo.setdefault(task.id, {})
        for pending in self._pending:
            if pending.due is None and pending.event.after_task == task.region:
                pending.due = self.time + pending.event.at
                pending.task = task
        return task

    def reassign(self, task_id: str, robots: Sequence[str], visits: Sequence[str] | None = None) -> Task:
        """Give what a task left undone to ``robots``: a new task for the region's current issue."""
        run = self._run(task_id)
        issue = describe(self.world, self._state, run.task.region)
        if issue is None:
            raise TaskError(f"{task_id}: nothing remains at {run.task.region}; its thresholds are met")
        task = Task.from_issue(self.world, self._state, issue, robots, visits, formula=run.task.formula)
        return self.execute(task, recover=self.stranded([task_id]))

    # --- cargo on broken robots ---------------------------------------------------------------
    def stranded(self, task_ids: Iterable[str], working_too: bool = False) -> list[Stranded]:
        """Cargo on broken robots that was loaded for one of ``task_ids`` (with ``working_too``,
        also on working robots that are not executing that task any more)."""
        wanted = set(task_ids)
        out: list[Stranded] = []
        for robot in self._robots.values():
            busy = {leg.task for leg in robot.legs}
            if robot.alive and not working_too:
                continue
            for task_id, load in robot.cargo.items():
                cargo = {r: a for r, a in load.items() if a > EPSILON}
                if task_id in wanted and cargo and task_id not in busy:
                    out.append(Stranded(robot.id, task_id, cargo, robot.position))
        return out

    def load_cargo(self, robot_id: str, key: str, cargo: Mapping[str, float], issue: Issue) -> None:
        """Put ``cargo`` on a robot, as loaded for a task ``key`` of ``issue`` (a restarted
        simulator resuming what its robots carried): a later task recovers it as above."""
        robot = self._robot(robot_id)
        run = self._tasks.get(key)
        if run is None:
            task = Task(region=issue.region, issue=issue, visits=(), robots=(robot_id,), id=key)
            run = self._tasks[key] = _TaskRun(task=task, started=self.time, planned=[], status=TaskStatus.FINISHED)
            run.ended = self.time
        load = robot.cargo.setdefault(key, {})
        for res, amount in cargo.items():
            if amount > EPSILON:
                load[res] = _tidy(load.get(res, 0.0) + amount)
                run.loaded[res] = _tidy(run.loaded.get(res, 0.0) + amount)
                self._emit(EventKind.LOADED, robot=robot_id, task=key, resource=res, amount=amount, detail="resumed")

    def cargo_tasks(self, robot_id: str) -> list[str]:
        """The tasks a robot carries cargo for."""
        return [t for t, load in self._robot(robot_id).cargo.items() if any(a > EPSILON for a in load.values())]

    def carried(self, task_ids: Iterable[str]) -> dict[str, float]:
        """Resource -> amount on board any robot (broken or not) for one of ``task_ids``."""
        out: dict[str, float] = {}
        wanted = set(task_ids)
        for robot in self._robots.values():
            for task_id, load in robot.cargo.items():
                if task_id in wanted:
                    for res, amount in load.items():
                        if amount > EPSILON:
                            out[res] = _tidy(out.get(res, 0.0) + amount)
        return out

    def write_off(self, robot_id: str, task_id: str, amounts: Mapping[str, float] | None = None, why: str = "") -> None:
        """Count ``amounts`` (default: all) of what ``robot_id`` carries for ``task_id`` as lost."""
        load = self._robot(robot_id).cargo.get(task_id, {})
        run = self._run(task_id)
        for res, amount in (dict(amounts) if amounts is not None else dict(load)).items():
            amount = min(amount, load.get(res, 0.0))
            if amount <= EPSILON:
                continue
            load[res] = _tidy(load.get(res, 0.0) - amount)
            run.lost[res] = _tidy(run.lost.get(res, 0.0) + amount)
            self._emit(EventKind.CARGO_LOST, robot=robot_id, task=task_id, resource=res, amount=amount, detail=why)

    def repair_robot(self, robot_id: str) -> bool:
        """A broken robot works again, where it stands; what it still carried is written off."""
        robot = self._robot(robot_id)
        if robot.alive:
            return False
        for task_id in list(robot.cargo):
            self.write_off(robot_id, task_id, why="robot repaired; its cargo was not recovered")
        robot.cargo.clear()
        p.changeDynamics(robot.body, -1, mass=robot.kind.mass, physicsClientId=self.client)
        p.changeVisualShape(robot.body, -1, rgbaColor=robot.kind.colour, physicsClientId=self.client)
        self._set_status(robot, RobotStatus.IDLE)
        self._emit(EventKind.ROBOT_REPAIRED, robot=robot_id)
        return True

    def _split_stranded(self, recover: Sequence[Stranded]) -> tuple[list[tuple[Stranded, str, float]], ...]:
        """Stranded cargo as (where from, resource, amount): bound for the region, or for an acceptor."""
        to_dest: list[tuple[Stranded, str, float]] = []
        to_acceptor: list[tuple[Stranded, str, float]] = []
        for s in recover:
            surplus = self._run(s.task).task.issue.surpluses
            for res, amount in s.cargo.items():
                (to_acceptor if res in surplus else to_dest).append((s, res, amount))
        return to_dest, to_acceptor

    def _plan_recovery(
        self,
        task: Task,
        team: Mapping[str, Mapping[str, float]],
        shares: dict[str, list[list[Action]]],
        planned: list[list[Action]],
        to_dest: list[tuple[Stranded, str, float]],
        to_acceptor: list[tuple[Stranded, str, float]],
    ) -> dict[str, dict[str, list[Action]]]:
        """Which team robot picks up which stranded cargo (robot -> broken robot -> actions).

        Each robot takes what it has room for (its capability less its own loads), nearest
        robot first; the cargo is unloaded at the region's last visit (or, for a surplus, the
        first acceptor of it on the visits), added to the robot's share and the team's plan.
        """
        room = {
            rid: {
                res: caps.get(self.world.capability_for(res), 0.0)
                - sum(a.amount for visit in shares[rid] for a in visit if a.kind == "load" and a.resource == res)
                for _, res, _ in [*to_dest, *to_acceptor]
            }
            for rid, caps in team.items()
        }
        acceptors = {a.region for a in self.world.acceptors}
        pickups: dict[str, dict[str, list[Action]]] = {}
        for bound, (s, res, amount) in [("dest", x) for x in to_dest] + [("acceptor", x) for x in to_acceptor]:
            if bound == "dest":
                where = [k for k, v in enumerate(task.visits) if v == task.region][-1:]
            else:
                where = [
                    k
                    for k, v in enumerate(task.visits)
                    if v in acceptors and any(a.resource == res for a in self.world.acceptors if a.region == v)
                ][:1]
            left = amount
            nearest = sorted(team, key=lambda rid: math.dist(self._robots[rid].position, s.position))
            for rid in nearest if where else ():
                take = min(left, max(0.0, room[rid][res]))
                if take <= EPSILON:
                    continue
                room[rid][res] -= take
                left -= take
                pickups.setdefault(rid, {}).setdefault(s.robot, []).append(
                    Action("recover", "", res, take, source_robot=s.robot, source_task=s.task)
                )
                unload = Action("unload", task.visits[where[0]], res, take)
                shares[rid][where[0]].append(unload)
                planned[where[0]].append(unload)
                if left <= EPSILON:
                    break
            if left > EPSILON:
                why = f"{task.id}: no room on the new team" if where else f"{task.id} does not go where it was bound"
                self.write_off(s.robot, s.task, {res: left}, why=why)
        return pickups

    def _beside(self, robot: SimRobot, broken: SimRobot) -> Point:
        """Where ``robot`` stops to take cargo off ``broken``: next to it, on ``robot``'s side."""
        gap = robot.radius + broken.radius + self.clearance_margin + self.grid.resolution
        bx, by = broken.position
        toward = math.atan2(robot.position[1] - by, robot.position[0] - bx)
        for turn in (0.0, 45.0, -45.0, 90.0, -90.0, 135.0, -135.0, 180.0):
            a = toward + math.radians(turn)
            spot = (bx + gap * math.cos(a), by + gap * math.sin(a))
            if self.grid.is_free(spot):
                return spot
        return broken.position  # the planner moves a blocked goal to the nearest free cell

    def fail_robot(self, robot_id: str, reason: str = "") -> None:
        robot = self._robot(robot_id)
        if not robot.alive:
            return
        left: dict[str, list[str]] = {}
        for leg in robot.legs:
            regions = left.setdefault(leg.task, [])
            if leg.region:  # not a pickup from a broken robot
                regions.append(leg.region)
        for task_id, regions in left.items():
            self._tasks[task_id].failed[robot_id] = tuple(regions)
        robot.legs.clear()
        robot.path.clear()
        self._set_status(robot, RobotStatus.FAILED)
        # A broken robot is a static obstacle now: zero mass stops anything from pushing it around.
        p.resetBaseVelocity(robot.body, (0, 0, 0), (0, 0, 0), physicsClientId=self.client)
        p.changeDynamics(robot.body, -1, mass=0.0, physicsClientId=self.client)
        p.changeVisualShape(robot.body, -1, rgbaColor=scene.FAILED_COLOUR, physicsClientId=self.client)
        where = f"at ({robot.position[0]:.2f}, {robot.position[1]:.2f})"
        cargo = ", ".join(f"{r} {a:g}" for r, a in robot.total_cargo().items()) or "nothing"
        todo = "; ".join(f"{t}: {' -> '.join(v)}" for t, v in left.items()) or "no task"
        self._emit(
            EventKind.ROBOT_FAILED,
            robot=robot_id,
            task=next(iter(left), ""),
            detail=f"{reason + '; ' if reason else ''}{where} carrying {cargo}; left undone {todo}",
        )

    def place(self, robot_id: str, position: Point) -> None:
        """Put an idle robot at ``position`` (a restarted simulator resuming a site)."""
        robot = self._robot(robot_id)
        z = robot.kind.radius if robot.kind.shape == "sphere" else robot.kind.height / 2
        p.resetBasePositionAndOrientation(
            robot.body, (position[0], position[1], z + 0.002), (0, 0, 0, 1), physicsClientId=self.client
        )
        robot.position = (float(position[0]), float(position[1]))
        robot.anchor = robot.previous = None
        robot.trace.append((self.time, *robot.position))

    def disturb(self, region: str, resource: str, delta: float, reason: str = "") -> float:
        """An outside change: ``region`` gains (delta > 0) or loses (< 0) ``resource``; returns the new amount."""
        self._check_region_resource(region, resource)
        if not math.isfinite(delta):
            raise SimInputError(f"disturbance of {resource} at {region}: {delta} is not a finite number")
        held = self._state[region]
        new = max(0.0, held.get(resource, 0.0) + delta)
        actual = new - held.get(resource, 0.0)
        held[resource] = new
        self._emit(EventKind.DISTURBANCE, region=region, resource=resource, amount=actual, detail=reason)
        self._sample()
        return new

    def dry_supplier(self, region: str, resource: str) -> None:
        """The supplier's stock of ``resource`` drops to zero (a reservoir runs dry)."""
        self._check_region_resource(region, resource)
        if not any(s.region == region for s in self.world.suppliers_of(resource)):
            raise SimInputError(f"{region} does not supply {resource}")
        lost = self._state[region].get(resource, 0.0)
        self._state[region][resource] = 0.0
        self._emit(EventKind.SUPPLIER_DRY, region=region, resource=resource, amount=-lost)
        self._sample()

    def schedule(self, scenario: Scenario | Iterable[ScenarioEvent]) -> None:
        """Apply the scenario's events when their time comes (counted from now, or from ``after_task``)."""
        events = scenario.events if isinstance(scenario, Scenario) else tuple(scenario)
        for event in events:
            self._pending.append(_Pending(event, None if event.after_task else self.time + event.at))

    # --- time -----------------------------------------------------------------------------
    def step(self, dt: float | None = None) -> list[SimEvent]:
        """Advance simulated time by ``dt`` (default one physics step); returns the events it produced."""
        first = len(self._events)
        ticks = max(1, round((dt if dt is not None else self.time_step) / self.time_step))
        for _ in range(ticks):
            self._tick()
        return self._events[first:]

    def run(self, until: float | None = None, max_time: float = 3600.0) -> list[SimEvent]:
        """Step until every task is over and no scenario event is due (or ``until``); returns the events."""
        first = len(self._events)
        limit = self.time + max_time if until is None else until
        while self.time < limit - 1e-9:
            if until is None and self.idle and not any(e.due is not None for e in self._pending):
                break
            self._tick()
        return self._events[first:]

    def run_task(self, task: Task | Mapping[str, Any], max_time: float = 3600.0) -> TaskOutcome:
        """Execute one task and step until it is over."""
        started = self.execute(task)
        limit = self.time + max_time
        while self._tasks[started.id].status is TaskStatus.RUNNING and self.time < limit:
            self._tick()
        return self.task(started.id)

    @property
    def idle(self) -> bool:
        return all(run.status is not TaskStatus.RUNNING for run in self._tasks.values())

    # --- queries ------------------------------------------------------------------------
    def readings(self) -> dict[str, dict[str, float]]:
        return {r: dict(v) for r, v in self._state.items()}

    def robot(self, robot_id: str) -> RobotState:
        r = self._robot(robot_id)
        leg = r.leg
        return RobotState(
            id=r.id,
            robot_class=r.robot_class,
            position=r.position,
            heading=r.heading,
            status=r.status,
            task=leg.task if leg else "",
            target=leg.region if leg else "",
            cargo=r.total_cargo(),
        )

    def robots(self) -> list[RobotState]:
        return [self.robot(rid) for rid in self._robots]

    def task(self, task_id: str) -> TaskOutcome:
        run = self._run(task_id)
        return TaskOutcome(
            id=run.task.id,
            region=run.task.region,
            robots=run.task.robots,
            visits=run.task.visits,
            formula=run.task.formula,
            status=run.status,
            started=run.started,
            ended=run.ended,
            delivered=dict(run.delivered),
            removed=dict(run.removed),
            remainder=self.remainder(task_id) if run.status is TaskStatus.INCOMPLETE else None,
            loaded=dict(run.loaded),
            recovered=dict(run.recovered),
            lost=dict(run.lost),
        )

    def tasks(self) -> list[TaskOutcome]:
        return [self.task(t) for t in self._tasks]

    def remainder(self, task_id: str) -> Remainder:
        run = self._run(task_id)
        want_in = run.planned_total("unload", region_is_dest=True)
        want_out = run.planned_total("unload", region_is_dest=False)
        return Remainder(
            task=task_id,
            region=run.task.region,
            failed_robots=tuple(run.failed),
            undelivered=_minus(want_in, run.delivered),
            not_removed=_minus(want_out, run.removed),
            visits_left=dict(run.failed),
            stranded={s.robot: dict(s.cargo) for s in self.stranded([task_id])},
            still_broken=self.world.region(run.task.region).violations(self._state[run.task.region]),
        )

    @property
    def events(self) -> list[SimEvent]:
        return list(self._events)

    def drain_events(self) -> list[SimEvent]:
        """Events since the last drain (what the ``sim`` process publishes)."""
        out = self._events[self._undrained :]
        self._undrained = len(self._events)
        return out

    def drain_corners(self) -> dict[str, list[tuple[float, float, float]]]:
        """Robot -> (t, x, y) where its track turned a corner since the last drain (``SimRobot.turned``)."""
        out, self._corners = self._corners, {}
        return out

    @property
    def collisions(self) -> int:
        """How many times two robot bodies came into contact (the planner should keep this at 0)."""
        return self._collisions

    def trajectories(self) -> dict[str, list[tuple[float, float, float]]]:
        return {rid: list(r.trace) for rid, r in self._robots.items()}

    def history(self) -> list[tuple[float, dict[str, dict[str, float]]]]:
        return list(self._history)

    def snapshot(self, path: str | Path, width: int = 800, height: int = 560, labels: bool = True) -> Path:
        """Render the scene off-screen (TinyRenderer) and save it as a PNG."""
        cam = scene.camera(self.bounds, width, height)
        image = scene.render(self.client, cam)
        marks: list[tuple[str, float, float]] = []
        if labels:
            marks += [(r.id, r.center[0], r.center[1] + self.zone_size * 0.75) for r in self.world.regions]
            marks += [(rid, r.position[0], r.position[1] - 0.55) for rid, r in self._robots.items()]
        return scene.save_png(image, Path(path), cam, marks)

    def run_log(self, **extra: Any) -> runlog.RunLog:
        """Everything ``mrta report`` draws, as a run log (see docs/report.md)."""
        self._close_segments()
        return runlog.RunLog(
            site=self.world.site.name,
            title=self.world.site.title,
            units={r.name: r.unit for r in self.world.resources},
            regions=[
                runlog.RegionInfo(id=r.id, name=r.name, center=r.center, thresholds=dict(r.thresholds))
                for r in self.world.regions
            ],
            robots=[
                runlog.RobotInfo(id=r.id, robot_class=r.robot_class, colour=r.kind.colour, radius=r.radius)
                for r in self._robots.values()
            ],
            obstacles=[runlog.ObstacleInfo(min=o.min, max=o.max, name=o.name) for o in self.obstacles],
            bounds=self.bounds.as_tuple(),
            samples=[runlog.Sample(t=t, readings=s) for t, s in self._history],
            tracks={rid: [tuple(pt) for pt in r.trace] for rid, r in self._robots.items()},  # type: ignore[misc]
            segments=list(self._segments),
            tasks=[_task_record(o) for o in self.tasks()],
            events=[runlog.EventRecord(**e.to_dict()) for e in self._events],
            **extra,
        )

    # --- one physics tick -------------------------------------------------------------------
    def _tick(self) -> None:
        self._pace()
        dt = self.time_step
        self._fire_due()
        robots = list(self._robots.values())
        for robot in robots:
            if robot.alive:
                self._advance(robot, robots, dt)
        for robot in robots:
            if robot.alive and robot.status is RobotStatus.MOVING:
                x0, y0 = robot.position
                target, robot.target = robot.target, None
                if target is not None:
                    v = ((target[0] - x0) / dt, (target[1] - y0) / dt, 0.0)
                    p.resetBaseVelocity(robot.body, v, (0, 0, 0), physicsClientId=self.client)
            elif robot.alive:
                p.resetBaseVelocity(robot.body, (0, 0, 0), (0, 0, 0), physicsClientId=self.client)
        p.stepSimulation(physicsClientId=self.client)
        self.time += dt
        self._sync_bodies(robots)
        self._finish_tasks()

    def _advance(self, robot: SimRobot, robots: list[SimRobot], dt: float) -> None:
        leg = robot.leg
        if leg is None:
            if robot.status is not RobotStatus.IDLE:
                self._set_status(robot, RobotStatus.IDLE)
            return
        if robot.status is RobotStatus.SERVICING:
            robot.service_left -= dt
            if robot.service_left <= 1e-9:
                self._serve(robot, leg)
                robot.legs.popleft()
                nxt = robot.leg
                if nxt is None or nxt.task != leg.task:
                    self._emit(EventKind.ROBOT_DONE, robot=robot.id, task=leg.task, region=leg.region)
                self._set_status(robot, RobotStatus.IDLE)
            return
        if robot.status is RobotStatus.IDLE and not self._start_leg(robot, leg):
            return
        if robot.hemmed and not self._escape(robot, robots, leg, dt):
            return
        self._unstall(robot, robots, leg, dt)
        target = robot.proposed_step(dt)
        if target is None:
            self._emit(EventKind.ARRIVED, robot=robot.id, task=leg.task, region=leg.region)
            robot.service_left = self.service_time
            self._set_status(robot, RobotStatus.SERVICING, leg)
            return
        blocker = robot.blocked_by(target, robots, self.clearance_margin)
        if blocker is None and robot.detoured:
            # Back on course after sidestepping: the old waypoints may now cut a wall corner.
            robot.detoured = False
            self._replan(robot, leg, only_parked=not robot.around)
            target = robot.proposed_step(dt) or target
            blocker = robot.blocked_by(target, robots, self.clearance_margin)
        if blocker is None:
            robot.target = target
            robot.waited = 0.0
            if robot.status is RobotStatus.WAITING:
                self._set_status(robot, RobotStatus.MOVING, leg)
            return
        side = robot.sidestep(target, robots, self.clearance_margin, self.grid.is_free)
        if side is not None:
            robot.target = side
            robot.detoured = True
            if robot.status is RobotStatus.WAITING:
                self._set_status(robot, RobotStatus.MOVING, leg)
            return
        if robot.status is not RobotStatus.WAITING:
            self._emit(
                EventKind.WAITING, robot=robot.id, task=leg.task, region=leg.region, detail=f"yielding to {blocker.id}"
            )
            self._set_status(robot, RobotStatus.WAITING, leg)
        robot.waited += dt
        # A parked or broken robot will not make way: go around it at once. A moving one
        # probably will, so give it ``patience`` seconds first.
        parked = blocker.status in (RobotStatus.IDLE, RobotStatus.FAILED) and not blocker.legs
        if parked and self._retarget(robot, leg):
            return  # it stood on this robot's spot: stop at another one
        if parked or robot.waited >= self.patience:
            robot.waited = 0.0
            # No way round from here (a robot parked in the middle of a tight row): back out first.
            robot.hemmed = not self._replan_around(robot, robots, leg)

    def _unstall(self, robot: SimRobot, robots: list[SimRobot], leg: Leg, dt: float) -> None:
        """Two robots dancing round each other (each sidestepping onto the other's way) make no
        headway: after a while one of them — robots differ in how long they bear it — plans a
        path round all the others, moving ones included, and keeps to it for the rest of the leg."""
        d = math.dist(robot.position, leg.goal)
        if d < robot.best - STALL_PROGRESS:
            robot.best, robot.stalled = d, 0.0
            return
        robot.stalled += dt
        if robot.stalled < STALL_TIME + 0.3 * (sum(map(ord, robot.id)) % 7):
            return
        robot.best, robot.stalled = d, 0.0
        robot.around, robot.detoured = True, False
        robot.hemmed = not self._replan_around(robot, robots, leg)

    def _retarget(self, robot: SimRobot, leg: Leg) -> bool:
        """Move ``leg``'s goal to the nearest clear spot of its region if a parked or broken robot
        stands on it (it will not make way). True when the goal moved (and the path with it)."""
        if not leg.region:
            return False  # beside a broken robot: that spot was chosen clear
        parked = [
            o
            for o in self._robots.values()
            if o is not robot and not o.legs and o.status in (RobotStatus.IDLE, RobotStatus.FAILED)
        ]

        # Where the others are heading is taken too, or two robots circle one spot for ever.
        heading = [(o, o.legs[0].goal) for o in self._robots.values() if o is not robot and o.legs]

        def clear(spot: Point) -> bool:
            return (
                self.grid.is_free(spot)
                and all(math.dist(spot, o.position) >= robot.radius + o.radius + self.clearance_margin for o in parked)
                and all(math.dist(spot, g) >= robot.radius + o.radius + self.clearance_margin for o, g in heading)
            )

        if clear(leg.goal):
            return False
        cx, cy = self.world.region(leg.region).center
        spots = [(cx + dx, cy + dy) for dx, dy in self._spare_slots]
        best = min((q for q in spots if clear(q)), key=lambda q: math.dist(q, leg.goal), default=None)
        if best is None:
            return False
        leg.goal = best
        self._replan(robot, leg)
        return True

    def _start_leg(self, robot: SimRobot, leg: Leg) -> bool:
        robot.best, robot.stalled, robot.around, robot.hemmed_for = math.inf, 0.0, False, 0.0
        self._retarget(robot, leg)
        path = self.grid.plan(robot.position, leg.goal, discs=self._discs(robot, only_parked=True))
        if path is None:
            path = self.grid.plan(robot.position, leg.goal)
        if path is None:
            self._no_path(robot, leg, "no path on the floor plan")
            return False
        robot.path = path[1:]
        self._emit(EventKind.DEPARTED, robot=robot.id, task=leg.task, region=leg.region)
        self._set_status(robot, RobotStatus.MOVING, leg)
        return True

    def _no_path(self, robot: SimRobot, leg: Leg, why: str) -> None:
        """The robot cannot reach its goal: it fails, so the allocator reallocates its share."""
        self._emit(EventKind.NO_PATH, robot=robot.id, task=leg.task, region=leg.region, detail=why)
        self.fail_robot(robot.id, reason=f"no path to {leg.region}")

    def _discs(self, robot: SimRobot, only_parked: bool) -> list[Disc]:
        """Other robots near ``robot`` as discs for the planner (parked ones only, or all)."""
        moving = (RobotStatus.MOVING, RobotStatus.WAITING)
        return [
            Disc(
                other.position,
                soft=robot.radius + other.radius + self.clearance_margin + self.grid.resolution / 2,
                hard=robot.radius + other.radius + CONTACT_MARGIN,
            )
            for other in self._robots.values()
            if other is not robot
            and math.dist(other.position, robot.position) < 4.0
            and not (only_parked and other.status in moving)
        ]

    def _replan(self, robot: SimRobot, leg: Leg, only_parked: bool = True) -> None:
        path = self.grid.plan(robot.position, leg.goal, discs=self._discs(robot, only_parked=only_parked))
        if path is not None:
            robot.path = path[1:]

    def _replan_around(self, robot: SimRobot, robots: list[SimRobot], leg: Leg) -> bool:
        path = self.grid.plan(robot.position, leg.goal, discs=self._discs(robot, only_parked=False))
        if path is None:
            return False
        robot.path = path[1:]
        self._emit(EventKind.REPLANNED, robot=robot.id, task=leg.task, region=leg.region)
        return True

    def _way_past_parked(self, robot: SimRobot, leg: Leg) -> bool:
        """Is there a path to the goal round the robots that will not move (moving ones ignored)?"""
        return self.grid.plan(robot.position, leg.goal, discs=self._discs(robot, only_parked=True)) is not None

    def _escape(self, robot: SimRobot, robots: list[SimRobot], leg: Leg, dt: float) -> bool:
        """A hemmed-in robot: True once a path round the others exists; until then it backs
        out, one step at a time, in the direction that leaves it the most room."""
        robot.waited += dt
        robot.hemmed_for += dt
        if robot.waited >= HEMMED_REPLAN:  # A* is dear: try again a few times a second, not every tick
            robot.waited = 0.0
            if self._replan_around(robot, robots, leg):
                robot.hemmed, robot.hemmed_for = False, 0.0
                return True
            if robot.hemmed_for >= HEMMED_GIVE_UP and not self._way_past_parked(robot, leg):
                self._no_path(robot, leg, f"boxed in by parked or broken robots for {robot.hemmed_for:.0f} s")
                return False
        step = robot.speed * dt
        near = [o for o in robots if o is not robot and math.dist(o.position, robot.position) < 2.0]
        best: tuple[float, Point] | None = None
        for k in range(16):
            a = 2 * math.pi * k / 16
            spot = (robot.position[0] + step * math.cos(a), robot.position[1] + step * math.sin(a))
            if not self.grid.is_free(spot) or robot.blocked_by(spot, robots, self.clearance_margin) is not None:
                continue
            room = min((math.dist(spot, o.position) - robot.radius - o.radius for o in near), default=math.inf)
            if best is None or room > best[0]:
                best = (room, spot)
        if best is not None:
            robot.target = best[1]
            if robot.status is RobotStatus.WAITING:
                self._set_status(robot, RobotStatus.MOVING, leg)
        return False

    def _serve(self, robot: SimRobot, leg: Leg) -> None:
        """Apply this robot's share of the visit, limited by what is really there now."""
        run = self._tasks[leg.task]
        load = robot.cargo.setdefault(leg.task, {})
        if not leg.region:  # beside a broken robot, taking its cargo over
            for action in leg.actions:
                self._recover(robot, run, action)
            return
        held = self._state[leg.region]
        changed = False
        for action in leg.actions:
            if action.kind == "load":
                factor = 1.0
                for res, cost in action.costs.items():
                    if cost > EPSILON:
                        factor = min(factor, self._available(leg.region, res) / cost)
                factor = max(0.0, factor)
                for res, cost in action.costs.items():
                    held[res] = _tidy(held.get(res, 0.0) - cost * factor)
                amount = action.amount * factor
                load[action.resource] = _tidy(load.get(action.resource, 0.0) + amount)
                run.loaded[action.resource] = _tidy(run.loaded.get(action.resource, 0.0) + amount)
                kind = EventKind.LOADED
            else:
                amount = min(action.amount, load.get(action.resource, 0.0))
                load[action.resource] = _tidy(load.get(action.resource, 0.0) - amount)
                held[action.resource] = _tidy(held.get(action.resource, 0.0) + amount)
                bucket = run.delivered if leg.region == run.task.region else run.removed
                bucket[action.resource] = _tidy(bucket.get(action.resource, 0.0) + amount)
                kind = EventKind.UNLOADED
            changed = changed or amount > EPSILON
            short = "" if amount >= action.amount - 1e-6 else f"planned {action.amount:g}, only {amount:g} available"
            self._emit(
                kind,
                robot=robot.id,
                task=leg.task,
                region=leg.region,
                resource=action.resource,
                amount=amount,
                detail=short,
            )
        if changed:
            self._sample()

    def _recover(self, robot: SimRobot, run: _TaskRun, action: Action) -> None:
        """Take ``action.amount`` off the broken robot next to ``robot`` (less if it has less now)."""
        source = self._robots[action.source_robot].cargo.get(action.source_task, {})
        amount = min(action.amount, source.get(action.resource, 0.0))
        source[action.resource] = _tidy(source.get(action.resource, 0.0) - amount)
        load = robot.cargo.setdefault(run.task.id, {})
        load[action.resource] = _tidy(load.get(action.resource, 0.0) + amount)
        run.recovered[action.resource] = _tidy(run.recovered.get(action.resource, 0.0) + amount)
        if action.amount - amount > 1e-6:
            run.short[action.resource] = run.short.get(action.resource, 0.0) + action.amount - amount
        self._emit(
            EventKind.CARGO_RECOVERED,
            robot=robot.id,
            task=run.task.id,
            resource=action.resource,
            amount=amount,
            detail=f"from {action.source_robot} ({action.source_task})",
        )

    def _unclaimed(self) -> dict[str, dict[str, float]]:
        """The site state less what working robots of running tasks will still take at suppliers
        and converters (their legs to come); a task's own region (a surplus picked up) is its own."""
        state = {r: dict(v) for r, v in self._state.items()}
        for robot in self._robots.values():
            if robot.status is RobotStatus.FAILED:
                continue  # a broken robot loads nothing more
            for leg in robot.legs:
                run = self._tasks.get(leg.task)
                if run is None or run.status is not TaskStatus.RUNNING or leg.region == run.task.region:
                    continue
                for action in leg.actions:
                    if action.kind == "load":
                        held = state.setdefault(action.region, {})
                        for resource, cost in action.costs.items():
                            held[resource] = max(0.0, held.get(resource, 0.0) - cost)
        return state

    def _available(self, region: str, resource: str) -> float:
        for s in self.world.suppliers_of(resource):
            if s.region == region:
                return self.world.spare(s, self._state)
        return max(0.0, self._state[region].get(resource, 0.0))

    def _finish_tasks(self) -> None:
        for run in self._tasks.values():
            if run.status is not TaskStatus.RUNNING:
                continue
            busy = any(
                leg.task == run.task.id
                for rid in run.task.robots
                for leg in self._robots[rid].legs
                if self._robots[rid].alive
            )
            if busy:
                continue
            run.ended = self.time
            # A recovery that found less than planned (written off meanwhile) is not a shortfall
            # of this task's own: the loss is accounted already.
            got_in = _plus(run.delivered, run.short)
            got_out = _plus(run.removed, run.short)
            missed = _minus(run.planned_total("unload", True), got_in) or _minus(
                run.planned_total("unload", False), got_out
            )
            if run.failed or missed:
                run.status = TaskStatus.INCOMPLETE
                rem = self.remainder(run.task.id)
                detail = (
                    f"failed: {', '.join(rem.failed_robots) or 'none'}; undelivered {rem.undelivered}; "
                    f"not removed {rem.not_removed}; still broken {rem.still_broken}"
                )
                self._emit(EventKind.TASK_INCOMPLETE, task=run.task.id, region=run.task.region, detail=detail)
            else:
                run.status = TaskStatus.FINISHED
                self._emit(EventKind.TASK_FINISHED, task=run.task.id, region=run.task.region)
            for rid in run.task.robots:
                cargo = self._robots[rid].cargo
                if rid not in run.failed and not any(v > EPSILON for v in cargo.get(run.task.id, {}).values()):
                    cargo.pop(run.task.id, None)

    def _fire_due(self) -> None:
        due = [e for e in self._pending if e.due is not None and e.due <= self.time + 1e-9]
        for pending in due:
            self._pending.remove(pending)
            event = pending.event
            if isinstance(event, RobotFailure):
                robot = event.robot
                if robot == ANY_ROBOT:
                    alive = [r for r in (pending.task.robots if pending.task else ()) if self._robots[r].alive]
                    if not alive:
                        continue
                    robot = alive[0]
                self.fail_robot(robot, reason="scenario")
            elif isinstance(event, Disturbance):
                self.disturb(event.region, event.resource, event.delta, reason="scenario")
            elif isinstance(event, SupplierDry):
                self.dry_supplier(event.region, event.resource)

    def _sync_bodies(self, robots: list[SimRobot]) -> None:
        for robot in robots:
            pos, _ = p.getBasePositionAndOrientation(robot.body, physicsClientId=self.client)
            robot.position = (float(pos[0]), float(pos[1]))
            if robot.alive:
                # Keep bodies upright and facing their heading; physics only handles contacts.
                z = robot.kind.radius if robot.kind.shape == "sphere" else robot.kind.height / 2
                orn = p.getQuaternionFromEuler((0, 0, robot.heading))
                p.resetBasePositionAndOrientation(
                    robot.body, (pos[0], pos[1], z + 0.002), orn, physicsClientId=self.client
                )
            corner = robot.turned(CORNER_TOLERANCE)
            if corner is not None:
                self._corners.setdefault(robot.id, []).append((self.time - self.time_step, *corner))
                robot.trace.append((self.time - self.time_step, *corner))
            last = robot.trace[-1]
            if robot.status is RobotStatus.MOVING and self.time - last[0] >= TRACE_INTERVAL - 1e-9:
                robot.trace.append((self.time, *robot.position))
        bodies = {r.body for r in robots}
        touching = {
            (min(c[1], c[2]), max(c[1], c[2]))
            for c in p.getContactPoints(physicsClientId=self.client)
            if c[1] in bodies and c[2] in bodies and c[1] != c[2] and c[8] < 0
        }
        # Count a collision when two robots come into contact, not for every step they stay so.
        self._collisions += len(touching - self._touching)
        self._touching = touching

    def _pace(self) -> None:
        if self.time_factor <= 0:
            return
        now = time.monotonic()
        if self._wall_start is None:
            self._wall_start, self._sim_start = now, self.time
        ahead = (self.time - self._sim_start) / self.time_factor - (now - self._wall_start)
        if ahead > 0:
            time.sleep(ahead)

    # --- bookkeeping ------------------------------------------------------------------------
    def _emit(self, kind: EventKind, **fields: Any) -> None:
        self._events.append(SimEvent(t=round(self.time, 6), kind=kind, **fields))

    def _sample(self) -> None:
        self._history.append((round(self.time, 6), self.readings()))

    def _set_status(self, robot: SimRobot, status: RobotStatus, leg: Leg | None = None) -> None:
        if robot.status is status and status is RobotStatus.IDLE:
            return
        travel = {RobotStatus.MOVING, RobotStatus.WAITING}
        # Waiting for another robot is part of travelling: it flickers tick by tick in a
        # crowd, and one Gantt bar per flicker would bury the picture (and the run log).
        if not (robot.status in travel and status in travel):
            self._close_segment(robot.id)
            if status is not RobotStatus.IDLE:
                kind = "moving" if status in travel else str(status)
                self._open_segment[robot.id] = (kind, self.time, leg.task if leg else "", leg.region if leg else "")
            robot.trace.append((self.time, *robot.position))
        robot.status = status

    def _close_segment(self, robot_id: str) -> None:
        opened = self._open_segment.pop(robot_id, None)
        if opened is None:
            return
        status, start, task, region = opened
        if self.time > start or status == "failed":
            self._segments.append(
                runlog.Segment(robot=robot_id, status=status, start=start, end=self.time, task=task, region=region)
            )

    def _close_segments(self) -> None:
        for rid in list(self._open_segment):
            status, start, task, region = self._open_segment[rid]
            self._segments.append(
                runlog.Segment(robot=rid, status=status, start=start, end=self.time, task=task, region=region)
            )
            self._open_segment[rid] = (status, self.time, task, region)

    def _goal(self, robot: SimRobot, region: str) -> Point:
        cx, cy = self.world.region(region).center
        dx, dy = self._slots[list(self._robots).index(robot.id)]
        return (cx + dx, cy + dy)

    def _robot(self, robot_id: str) -> SimRobot:
        try:
            return self._robots[robot_id]
        except KeyError:
            raise SimInputError(f"unknown robot {robot_id!r}; known: {', '.join(list(self._robots)[:12])}") from None

    def _run(self, task_id: str) -> _TaskRun:
        try:
            return self._tasks[task_id]
        except KeyError:
            raise SimInputError(f"unknown task {task_id!r}") from None

    def _check_region_resource(self, region: str, resource: str) -> None:
        if region not in self.world.region_by_id:
            raise SimInputError(f"unknown region {region!r}; known: {', '.join(self.world.region_by_id)}")
        if resource not in self.world.resource_by_name:
            raise SimInputError(f"unknown resource {resource!r}; known: {', '.join(self.world.resource_by_name)}")

    def _check_task(self, task: Task) -> None:
        for region in (task.region, *task.visits):
            if region not in self.world.region_by_id:
                raise TaskError(f"{task.id}: unknown region {region!r}")
        if not task.robots:
            raise TaskError(f"{task.id}: no robots allocated")
        for rid in task.robots:
            if not self._robot(rid).alive:
                raise TaskError(f"{task.id}: robot {rid} has failed; allocate another")
        if task.id in self._tasks:
            raise TaskError(f"{task.id} was already executed")


def _slot_offsets(n: int, zone_size: float) -> list[Point]:
    """A parking spot per robot around every region's centre, so a team never fights for one point."""
    out: list[Point] = []
    radius, spacing = 0.8, 0.8
    while len(out) < n:
        count = max(1, int(2 * math.pi * radius / spacing))
        for k in range(count):
            angle = 2 * math.pi * k / count + math.pi / 2
            out.append((radius * math.cos(angle), radius * math.sin(angle)))
        radius += spacing
    del zone_size  # slots may spill past the painted zone for big fleets; that is fine
    return out[:n]


def _totals(items: Iterable[tuple[Stranded, str, float]]) -> dict[str, float]:
    out: dict[str, float] = {}
    for _, res, amount in items:
        out[res] = out.get(res, 0.0) + amount
    return out


def _less(issue: Issue, covered: Mapping[str, float], capacity: Mapping[str, float]) -> Issue:
    """``issue`` with its deficits reduced by what recovered cargo will bring.

    Recovery comes first: a team short of room loads less at the suppliers rather than
    leave cargo behind on a broken robot.
    """
    deficits = {r: round(d - covered.get(r, 0.0), 9) for r, d in issue.deficits.items()}
    for r in deficits.keys() & capacity.keys():
        deficits[r] = min(deficits[r], round(capacity[r] - covered.get(r, 0.0), 9))
    return msgspec.structs.replace(issue, deficits={r: d for r, d in deficits.items() if d > EPSILON})


def _tidy(amount: float) -> float:
    """Amounts to nine decimals: shares of a team's load (5 x 4/9 ...) must add up to what was planned."""
    return round(amount, 9)


def _plus(a: Mapping[str, float], b: Mapping[str, float]) -> dict[str, float]:
    return {r: a.get(r, 0.0) + b.get(r, 0.0) for r in {*a, *b}}


def _minus(want: Mapping[str, float], got: Mapping[str, float]) -> dict[str, float]:
    return {r: round(w - got.get(r, 0.0), 9) for r, w in want.items() if w - got.get(r, 0.0) > 1e-6}


def _task_record(o: TaskOutcome) -> runlog.TaskRecord:
    return runlog.TaskRecord(
        id=o.id,
        region=o.region,
        robots=list(o.robots),
        visits=list(o.visits),
        formula=o.formula,
        status=str(o.status),
        started=o.started,
        ended=o.ended,
        delivered=o.delivered,
        removed=o.removed,
        remainder=o.remainder.to_dict() if o.remainder else None,
    )
