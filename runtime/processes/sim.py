"""The simulator process: executes allocation plans and is the site's resource state.

The work is done by an engine (``--engine kinematic|pybullet``, see ``mrta.runtime.engine``);
this module is what both share on the bus:

* plans, robot failures, supervisor commands, disturbances and sensors' readings arrive
  by subscription and are handed to the engine on the process thread;
* every tick the engine advances by wall time × ``--speedup`` and returns what to publish:
  readings (sequenced here, so the monitor can drop a stale one), robot states (a robot's
  change at once, movement at most every ``STATE_PERIOD``, every robot every
  ``ALL_STATES_PERIOD`` so the allocator never takes a busy one for silent) and progress,
  whose ``completed``/``aborted`` carries the readings of the regions it touched;
* the queryables answer the latest readings, running plans and robot states
  (what a restarted monitor or allocator asks for), from snapshots kept under a lock
  because queries are answered on the bus thread.
"""

from __future__ import annotations

import argparse
import threading
import time

import msgspec

from mrta.core.world import EPSILON, World
from mrta.runtime import messages as m
from mrta.runtime.bus.base import Bus
from mrta.runtime.engine import DEFAULT_ENGINE, ENGINES, Engine, make_engine
from mrta.runtime.process import Process
from mrta.runtime.security.trust import refuse, task_refusal

STATE_PERIOD = 0.1  # wall seconds between robot-state publications of a moving robot
ALL_STATES_PERIOD = 1.0  # wall seconds between publications of every robot's state
READINGS_PERIOD = 2.0  # wall seconds between full republications of the readings
PLAN_WAIT = 5.0  # wall seconds a plan may wait for its task to be heard before it is refused
MAX_STEP = 0.5  # wall seconds one tick may advance at most (a stalled process does not leap)


class SimProcess(Process):
    kind = "sim"

    def __init__(
        self,
        world: World,
        bus: Bus,
        process_id: str | None = None,
        *,
        speedup: float = 10.0,
        engine: str | Engine = DEFAULT_ENGINE,
    ) -> None:
        super().__init__(world, bus, process_id)
        self.speedup = speedup
        self.engine: Engine = make_engine(engine, world, speedup) if isinstance(engine, str) else engine
        self.seq = 0
        self.completed = 0
        self._last_wall = time.monotonic()
        self._last_readings = 0.0
        self._last_all_states = 0.0
        self._readings: dict[tuple[str, str], m.ResourceReading] = {}  # the latest sent, per cell
        self._states: dict[str, tuple[m.RobotState, float]] = {}  # the latest sent, and when
        self._lock = threading.Lock()  # guards the snapshots the queryables read
        self._snapshot: dict[str, list[tuple[str, bytes]]] = {"resource": [], "plan": [], "robot": []}
        self._verified: dict[str, str] = {}  # task id -> formula, of tasks verified here
        self._refused_tasks: set[str] = set()
        self._pending: dict[str, list[tuple[m.AllocationPlan, str, float]]] = {}  # plans awaiting their task
        self._asked: dict[str, float] = {}  # task id -> when the bus was last asked for it

    def on_setup(self) -> None:
        k = self.keys
        # A plan is executed only for a task heard and verified here (a plan that comes
        # first waits for its task, see ``_plan_trusted``).
        self.listen(k.task(), {m.VerifiedTask: self.on_task})
        self.listen(k.plan(), {m.AllocationPlan: self.on_plan})
        self.listen(k.disturbance(), {m.Disturbance: self.on_disturbance})
        self.listen(k.resource(), {m.ResourceReading: self.on_reading})
        self.listen(k.robot_failure(), {m.RobotFailure: self.on_failure})
        self.listen(k.command(), {m.SupervisorCommand: self.on_command})
        self.declare(self.bus.queryable(k.resource(), lambda _s: self._snap("resource")))
        self.declare(self.bus.queryable(k.plan(), lambda _s: self._snap("plan")))
        self.declare(self.bus.queryable(k.robot_state(), lambda _s: self._snap("robot")))
        self._publish_all_readings()
        self._publish_robot_states(everyone=True)
        self.log.info("engine %s, speedup %g", self.engine.name, self.speedup)

    def on_shutdown(self) -> None:
        self.engine.close()

    # --- snapshots for the queryables ------------------------------------------------------
    def _snap(self, what: str) -> list[tuple[str, bytes]]:
        with self._lock:
            return list(self._snapshot[what])

    def _refresh(self, what: str, items: list[tuple[str, m.Message]]) -> None:
        encoded = [(key, m.encode(m.stamp(msg, self.id))) for key, msg in items]
        with self._lock:
            self._snapshot[what] = encoded

    def _refresh_plans(self) -> None:
        self._refresh("plan", [(self.keys.plan(p.task_id), p) for p in self.engine.plans()])

    # --- publishing what the engine says ---------------------------------------------------
    def _send(self, out: list[tuple[str, m.Message]]) -> None:
        """Publish an engine's output in order: readings, robot states, progress."""
        progressed = False
        for key, msg in out:
            if isinstance(msg, m.ResourceReading):
                self._send_reading(msg)
            elif isinstance(msg, m.RobotState):
                self._send_state(msg, time.monotonic())
            elif isinstance(msg, m.ExecutionProgress):
                progressed = True
                self.publish(key, self._with_readings(msg))
                if msg.status in {"completed", "aborted"}:
                    self.completed += 1
                    self.log.info(
                        "task %s %s at t=%.1f: delivered %s removed %s",
                        msg.task_id,
                        msg.status,
                        msg.sim_time,
                        msg.delivered or "-",
                        msg.removed or "-",
                    )
            else:
                self.publish(key, msg)
        if progressed:
            self._refresh_plans()
        self._refresh_robots()

    def _refresh_robots(self) -> None:
        self._refresh("robot", [(self.keys.robot_state(rid), s) for rid, (s, _) in self._states.items()])

    def _send_reading(self, reading: m.ResourceReading, force: bool = False) -> None:
        last = self._readings.get((reading.region, reading.resource))
        if not force and last is not None and abs(last.amount - reading.amount) <= EPSILON:
            return  # both engines and the disturbance path may report one change
        self.seq += 1
        sent = m.stamp(msgspec.structs.replace(reading, seq=self.seq), self.id)
        assert isinstance(sent, m.ResourceReading)
        self._readings[(sent.region, sent.resource)] = sent
        self.bus.publish(self.keys.resource(sent.region), m.encode(sent))
        self.published += 1
        with self._lock:
            self._snapshot["resource"] = [(self.keys.resource(r.region), m.encode(r)) for r in self._readings.values()]

    def _with_readings(self, p: m.ExecutionProgress) -> m.ExecutionProgress:
        # Zenoh orders messages per key only: the completion carries what it changed, so the
        # monitor judges the region on the new amounts whichever arrives first.
        if p.status not in {"completed", "aborted"}:
            return p
        regions = {p.region, *p.visited}
        touched = [r for (region, _), r in self._readings.items() if region in regions]
        return msgspec.structs.replace(p, readings=touched)

    def _send_state(self, state: m.RobotState, now: float, force: bool = False) -> None:
        last = self._states.get(state.robot)
        if last is not None and not force:
            before, when = last
            changed = (before.status, before.task_id) != (state.status, state.task_id)
            moved = before.position != state.position
            if not changed and not (moved and now - when >= STATE_PERIOD):
                self._states[state.robot] = (state, when)  # the snapshot still gets the latest
                return
        self._states[state.robot] = (state, now)
        self.publish(self.keys.robot_state(state.robot), state)

    def _publish_all_readings(self) -> None:
        state = self.engine.amounts()
        for region, held in state.items():
            for resource, amount in held.items():
                known = self.world.resource_by_name.get(resource)
                unit = known.unit if known else ""
                reading = m.ResourceReading(region=region, resource=resource, amount=amount, unit=unit)
                self._send_reading(reading, force=True)
        self._last_readings = time.monotonic()

    def _publish_robot_states(self, everyone: bool = False) -> None:
        now = time.monotonic()
        for state in self.engine.robot_states():
            self._send_state(state, now, force=everyone)
        if everyone:
            self._last_all_states = now
        self._refresh_robots()

    # --- inputs ----------------------------------------------------------------------------
    def on_task(self, task: m.VerifiedTask, key: str) -> None:
        if task.id in self._verified or task.id in self._refused_tasks:
            return
        refusal = task_refusal(self.world, task)
        if refusal is not None:
            self._refused_tasks.add(task.id)
            refuse(self.decoder, f"task {task.id}", key, refusal)
        else:
            self._verified[task.id] = task.formula
        self._asked.pop(task.id, None)
        for plan, plan_key, _since in self._pending.pop(task.id, []):
            self.on_plan(plan, plan_key)

    def _plan_trusted(self, plan: m.AllocationPlan, key: str) -> bool:
        """Is ``plan`` for a task verified here? A plan that overtook its task waits for it."""
        formula = self._verified.get(plan.task_id)
        if formula is not None and formula == plan.formula:
            return True
        if formula is not None or plan.task_id in self._refused_tasks:
            refuse(self.decoder, f"plan {plan.task_id}", key, "not the formula of a task verified here")
        else:
            if plan.task_id not in self._pending:
                self._ask_for_task(plan.task_id)
            self._pending.setdefault(plan.task_id, []).append((plan, key, time.monotonic()))
        return False

    def _ask_for_task(self, task_id: str) -> None:
        """Ask the bus for a task whose plan came first (after a restart, its publication is past).

        On a thread of its own: a query waits for its replies, the process thread must not.
        """

        self._asked[task_id] = time.monotonic()

        def ask() -> None:
            # Every open task: the queryables answer all they hold, whatever the selector.
            for sample in self.bus.query(self.keys.task(), timeout=1.0):
                if self.keys.last_chunk(sample.key) == task_id:
                    self.post(lambda s=sample: self._heard_task(s.payload, s.key))

        threading.Thread(target=ask, name=f"ask-{task_id}", daemon=True).start()

    def _heard_task(self, payload: bytes, key: str) -> None:
        task = self.decoder.decode(payload, key)
        if isinstance(task, m.VerifiedTask):
            self.on_task(task, key)

    def _expire_pending(self, now: float) -> None:
        for task_id in self._pending:
            # Ask again each second: the process that answers may be restarting too.
            if now - self._asked.get(task_id, 0.0) >= 1.0:
                self._ask_for_task(task_id)
        for task_id in [t for t, waiting in self._pending.items() if now - waiting[0][2] > PLAN_WAIT]:
            self._asked.pop(task_id, None)
            for _plan, key, _since in self._pending.pop(task_id):
                refuse(self.decoder, f"plan {task_id}", key, f"no verified task {task_id} heard within {PLAN_WAIT:g} s")

    def on_plan(self, plan: m.AllocationPlan, key: str) -> None:
        if not self._plan_trusted(plan, key):
            return
        robots = {s.robot for s in self.engine.robot_states()}
        if any(r not in robots for r in plan.robots) or any(
            v not in self.world.region_by_id for v in (plan.region, *plan.visits, *plan.task_visits)
        ):
            self.log.warning("plan %s names unknown robots or regions; ignored", plan.task_id)
            return
        self.engine.on_plan(plan)  # its "started" goes out with the next tick
        self._refresh_plans()

    def on_disturbance(self, d: m.Disturbance, _key: str) -> None:
        if d.region not in self.world.region_by_id or d.resource not in self.world.resource_by_name:
            self.log.warning("disturbance names unknown %s/%s; ignored", d.region, d.resource)
            return
        held = self.engine.amounts().get(d.region, {}).get(d.resource, 0.0)
        amount = d.amount if d.mode == "set" else held + d.amount
        self.engine.set_amount(d.region, d.resource, amount, reason=f"disturbance ({d.mode})")
        self.log.info("disturbance at %s: %s %s %g", d.region, d.resource, d.mode, d.amount)
        self._sync_readings()

    def on_reading(self, r: m.ResourceReading, _key: str) -> None:
        # Readings from sensors are the truth about the site; our own come back to us too.
        if r.source == self.id or r.region not in self.world.region_by_id:
            return
        if r.resource not in self.world.resource_by_name:
            return
        if abs(self.engine.amounts().get(r.region, {}).get(r.resource, float("nan")) - r.amount) > EPSILON:
            self.engine.set_amount(r.region, r.resource, r.amount, reason=f"reading from {r.source or 'a sensor'}")
            self._sync_readings()

    def _sync_readings(self) -> None:
        state = self.engine.amounts()
        changed = [
            m.ResourceReading(region=region, resource=res, amount=amount, unit=self._unit(res))
            for region, held in state.items()
            for res, amount in held.items()
            if (region, res) not in self._readings or abs(self._readings[(region, res)].amount - amount) > EPSILON
        ]
        for reading in changed:
            self._send_reading(reading)

    def _unit(self, resource: str) -> str:
        known = self.world.resource_by_name.get(resource)
        return known.unit if known else ""

    def on_failure(self, f: m.RobotFailure, _key: str) -> None:
        if f.source != self.id:
            self._fail(f.robot, f.reason or "injected")

    def _fail(self, robot_id: str, reason: str) -> None:
        task = next((s.task_id for s in self.engine.robot_states() if s.robot == robot_id), None)
        if task is None or not self.engine.fail_robot(robot_id, reason):
            return
        self.log.warning("robot %s failed (%s) on %s", robot_id, reason, task or "no task")
        self._publish_robot_states()

    def on_command(self, c: m.SupervisorCommand, _key: str) -> None:
        if c.action == "fail_robot" and c.robot:
            self._fail(c.robot, c.reason or "commanded")
        elif c.action == "repair_robot" and c.robot:
            if not self.engine.repair_robot(c.robot):
                self.log.warning("engine %s cannot repair robot %s", self.engine.name, c.robot)
            self._publish_robot_states()
        elif c.action == "standby":
            region = c.region or self.world.site.standby
            if region in self.world.region_by_id:
                self.engine.standby(region)

    # --- time --------------------------------------------------------------------------------
    def on_tick(self, now: float) -> None:
        dt = min(now - self._last_wall, MAX_STEP) * self.speedup
        self._last_wall = now
        self._send(self.engine.pump(dt))
        if self._pending:
            self._expire_pending(now)
        if now - self._last_all_states >= ALL_STATES_PERIOD:
            self._publish_robot_states(everyone=True)
        if now - self._last_readings >= READINGS_PERIOD:
            self._publish_all_readings()

    def status(self) -> str:
        running = len(self.engine.plans())
        return f"{self.engine.name} t={self.engine.sim_time:.1f}, running {running}, ended {self.completed}"


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--speedup", type=float, default=10.0, help="simulated seconds per wall second")
    parser.add_argument(
        "--engine",
        choices=ENGINES,
        default=DEFAULT_ENGINE,
        help=f"pybullet: physics, walls, A* paths, effects per robot; kinematic: straight moves, "
        f"effects at completion (default {DEFAULT_ENGINE})",
    )


def build(world: World, bus: Bus, args: argparse.Namespace) -> Process:
    return SimProcess(world, bus, args.id, speedup=args.speedup, engine=args.engine)
