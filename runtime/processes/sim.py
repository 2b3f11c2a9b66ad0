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
  because queries are answered on the bus thread;
* every plan is acknowledged (``PlanAck``), repeats included, so an allocator that heard
  no ack sends it again; a plan of a task that is over gets its final progress again.

A restarted simulator never forgets the site: it resumes from its journal (``--state-dir``,
``mrta.runtime.processes.journal``: amounts, robots, running plans with the visits made,
tasks ended) or, without one, from the bus (the monitor's readings, the allocator's
running plans and robot states). A completed repair is journaled before it is announced,
so a restart can never undo it; its readings carry a new epoch, so the monitor takes them.
"""

from __future__ import annotations

import argparse
import threading
import time

import msgspec

from mrta.core.issue import describe
from mrta.core.world import EPSILON, World, value_problem
from mrta.runtime import messages as m
from mrta.runtime.bus.base import Bus
from mrta.runtime.engine import DEFAULT_ENGINE, ENGINES, Engine, make_engine
from mrta.runtime.logbound import short
from mrta.runtime.process import Process
from mrta.runtime.processes.journal import Journal, add_state_argument, new_epoch, state_dir_from
from mrta.runtime.processes.reconcile import TaskStates
from mrta.runtime.security.senders import FUTURE
from mrta.runtime.security.trust import refuse, task_refusal

STATE_PERIOD = 0.1  # wall seconds between robot-state publications of a moving robot
ALL_STATES_PERIOD = 1.0  # wall seconds between publications of every robot's state
READINGS_PERIOD = 2.0  # wall seconds between full republications of the readings
PLAN_WAIT = 5.0  # wall seconds a plan may wait for its task to be heard before it is refused
MAX_STEP = 0.5  # wall seconds one tick may advance at most (a stalled process does not leap)
REPEAT_END_EVERY = 2.0  # wall seconds between repeats of one ended task's final progress
ENDED_KEPT = 200  # ended tasks remembered (a late or repeated plan of one is answered, not run)


class SimJournal(msgspec.Struct, kw_only=True):
    """What a simulator's next life resumes from."""

    epoch: int = 0
    seq: int = 0
    sim_time: float = 0.0
    amounts: dict[str, dict[str, float]] = {}
    robots: list[m.RobotState] = []
    plans: list[m.AllocationPlan] = []  # running, with the visits made so far in ``done``
    ended: dict[str, m.ExecutionProgress] = {}  # task id -> its final progress
    applied: dict[str, float] = {}  # "kind source" -> ``sent`` of the latest event applied from it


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
        state_dir: str | None = None,
    ) -> None:
        super().__init__(world, bus, process_id)
        self.speedup = speedup
        self.engine: Engine = make_engine(engine, world, speedup) if isinstance(engine, str) else engine
        self.journal = Journal(state_dir, self.keys.site, self.id)
        self.epoch = new_epoch()
        self.seq = 0
        self.ended: dict[str, m.ExecutionProgress] = {}
        self.states = TaskStates(self.keys)  # answers ``holding/*``: plans running, tasks ended
        # Events (disturbances, failures, commands, sensors' readings) applied, per kind and
        # source: a copy redelivered from a publisher's history is not applied twice.
        self.applied: dict[str, float] = {}
        self._floor = 0.0  # events sent before this are in the state we resumed from the bus
        self._repeated: dict[str, float] = {}  # task id -> when its end was last said again
        self.resumed = ""  # where this life's state came from: "", "journal" or "bus"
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
        # An engine with inputs of its own (the external engine: the robots' reports).
        for key, handlers in getattr(self.engine, "subscriptions", dict)().items():
            self.listen(key, handlers)
        self._resume()
        self._refresh_plans()  # the plans resumed are answered at once
        self.declare(self.bus.queryable(k.resource(), lambda _s: self._snap("resource")))
        self.declare(self.bus.queryable(k.plan(), lambda _s: self._snap("plan")))
        self.declare(self.bus.queryable(k.robot_state(), lambda _s: self._snap("robot")))
        # Receipts: a sensor (``mrta publish``) asks whether its disturbance got here.
        self.declare(self.bus.queryable(k.disturbance_ack(), self.gate.receipt))
        self.declare(self.bus.queryable(k.holding(), self.states.answer))
        self._publish_all_readings()
        self._publish_robot_states(everyone=True)
        self.log.info("engine %s, speedup %g", self.engine.name, self.speedup)

    def on_shutdown(self) -> None:
        self.journal.save(self._journal_state(), force=True)
        self.engine.close()

    # --- a new life ----------------------------------------------------------------------
    def _resume(self) -> None:
        """Take up the site where the last life left it: from the journal, else from the bus."""
        saved = self.journal.load(SimJournal)
        if saved is not None:
            self.epoch = new_epoch(saved.epoch)
            self.seq, self.ended, self.applied = saved.seq, dict(saved.ended), dict(saved.applied)
            self.states.restore(self.ended.values())
            amounts, robots, plans, sim_time, self.resumed = (
                saved.amounts,
                saved.robots,
                saved.plans,
                saved.sim_time,
                "journal",
            )
        else:
            amounts, robots, plans, self._floor = self._from_bus()
            sim_time = max((s.sim_time for s in robots), default=0.0)
            if not (amounts or plans or any(s.sim_time for s in robots)):
                self._floor = 0.0
                return  # nobody knows anything: a first start
            self.resumed = "bus"
        for region, held in amounts.items():
            for resource, amount in held.items():
                if region in self.world.region_by_id and resource in self.world.resource_by_name:
                    self.engine.set_amount(region, resource, amount, reason=f"resumed from the {self.resumed}")
        restore = getattr(self.engine, "restore", None)
        if restore is not None:
            restore(sim_time, [s for s in robots if s.robot in {r.robot for r in self.engine.robot_states()}])
        # A team with cargo on board goes on even if its region is fine: a surplus taken away
        # still has to reach its acceptor (or it would vanish with the old life).
        carrying = {s.task_id for s in robots if s.task_id and any(a > EPSILON for a in s.cargo.values())}
        resumed, over = [], []
        amounts = self.engine.amounts()  # resuming a plan moves nothing yet
        for plan in plans:
            if plan.task_id in self.ended or not self._valid(plan):
                continue
            if plan.task_id not in carrying and describe(self.world, amounts, plan.region) is None:
                over.append(plan)  # its region is fine and nothing of it is on board: it is over
            else:
                self._resume_plan(plan)
                resumed.append(plan)
        for plan in over:
            # Announced now, not left for the allocator to find out by sending the plan again.
            self._over_already(plan)
        self.log.info(
            "resumed from the %s: t=%.1f, %d plan(s) running%s, %d task(s) ended",
            self.resumed,
            sim_time,
            len(resumed),
            f" ({', '.join(p.task_id for p in resumed)})" if resumed else "",
            len(self.ended),
        )

    def _from_bus(self) -> tuple[dict[str, dict[str, float]], list[m.RobotState], list[m.AllocationPlan], float]:
        """The monitor's readings, the allocator's running plans and robot states (our queryables are not up yet)."""
        latest: dict[tuple[str, str], m.ResourceReading] = {}
        for sample in self.bus.query(self.keys.resource(), timeout=1.0):
            r = self.decoder.decode(sample.payload, sample.key)
            if isinstance(r, m.ResourceReading):
                held = latest.get((r.region, r.resource))
                if held is None or r.sent >= held.sent:
                    latest[(r.region, r.resource)] = r
        amounts: dict[str, dict[str, float]] = {}
        for (region, resource), r in latest.items():
            amounts.setdefault(region, {})[resource] = r.amount
        plans: dict[str, m.AllocationPlan] = {}
        for sample in self.bus.query(self.keys.plan(), timeout=1.0):
            p = self.decoder.decode(sample.payload, sample.key)
            if isinstance(p, m.AllocationPlan) and (p.task_id not in plans or p.revision > plans[p.task_id].revision):
                plans[p.task_id] = p
        robots = [
            s
            for sample in self.bus.query(self.keys.robot_state(), timeout=1.0)
            if isinstance(s := self.decoder.decode(sample.payload, sample.key), m.RobotState)
        ]
        # The readings' own time: events sent before it are in these amounts already.
        floor = max((r.sent for r in latest.values()), default=0.0)
        return amounts, robots, list(plans.values()), floor

    def _resume_plan(self, plan: m.AllocationPlan) -> None:
        """Go on with a plan of an earlier life: the visits not made yet, the effects still to come."""
        full, done = list(plan.task_visits or plan.visits), list(plan.done)
        remaining = full[len(done) :] if full[: len(done)] == done else [v for v in plan.visits if v not in done]
        # Every visit made but no completion yet: the last one again completes it.
        remaining = remaining or full[-1:]
        self.engine.on_plan(msgspec.structs.replace(plan, visits=remaining, done=done))

    def _journal_state(self) -> SimJournal:
        return SimJournal(
            epoch=self.epoch,
            seq=self.seq,
            sim_time=self.engine.sim_time,
            amounts=self.engine.amounts(),
            robots=self.engine.robot_states(),
            plans=self.engine.plans(),
            ended=self.ended,
            applied=self.applied,
        )

    def _fresh(self, msg: m.Message, bus_key: str) -> bool:
        """Apply this event? Not if it was (a copy from history, or older than what we resumed).

        Per key and source: one publisher's samples on one key come in order, history first.
        """
        sent = getattr(msg, "sent", 0.0)
        if not sent:
            return True
        if sent > time.time() + FUTURE:
            # A clock far ahead would otherwise hide every later event from that sender.
            self.gate.refuse(type(msg).__name__, bus_key, bus_key, "future", "sent ahead of this host's clock")
            return False
        if sent < self._floor:
            return False
        key = f"{bus_key} {getattr(msg, 'source', '')}"
        if sent <= self.applied.get(key, 0.0):
            return False
        self.applied[key] = sent
        self.journal.touch()
        return True

    def _ended(self, p: m.ExecutionProgress) -> None:
        self.ended[p.task_id] = p
        self.states.end(p)
        while len(self.ended) > ENDED_KEPT:
            del self.ended[next(iter(self.ended))]

    # --- snapshots for the queryables ------------------------------------------------------
    def _snap(self, what: str) -> list[tuple[str, bytes]]:
        with self._lock:
            return list(self._snapshot[what])

    def _refresh(self, what: str, items: list[tuple[str, m.Message]]) -> None:
        encoded = [(key, m.encode(m.stamp(msg, self.id))) for key, msg in items]
        with self._lock:
            self._snapshot[what] = encoded

    def _refresh_plans(self) -> None:
        self._refresh("plan", [(self.keys.plan(p.region), p) for p in self.engine.plans()])
        self.states.hold(self.engine.plans())

    # --- publishing what the engine says ---------------------------------------------------
    def _send(self, out: list[tuple[str, m.Message]]) -> None:
        """Publish an engine's output in order: readings, robot states, progress.

        A task's end is journaled before anything of it goes out: once the site has heard
        of a repair, no restart can undo it.
        """
        readings = [s for _, msg in out if isinstance(msg, m.ResourceReading) if (s := self._sequence(msg))]
        ends = {
            id(msg): self._with_readings(msg)
            for _, msg in out
            if isinstance(msg, m.ExecutionProgress) and msg.status in {"completed", "aborted"}
        }
        if ends:
            for p in ends.values():
                self._ended(p)
            self.journal.save(self._journal_state(), force=True)
        for reading in readings:
            self._publish_reading(reading)
        progressed = False
        for key, msg in out:
            if isinstance(msg, m.RobotState):
                # A path corner always goes out, so a track drawn from the states follows the path.
                self._send_state(msg, time.monotonic(), force=msg.waypoint)
            elif isinstance(msg, m.ExecutionProgress):
                progressed = True
                self.publish(key, ends.get(id(msg), msg))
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
            elif not isinstance(msg, m.ResourceReading):
                self.publish(key, msg)
        if progressed:
            self._refresh_plans()
        self._refresh_robots()

    def _refresh_robots(self) -> None:
        self._refresh("robot", [(self.keys.robot_state(rid), s) for rid, (s, _) in self._states.items()])

    def _send_reading(self, reading: m.ResourceReading, force: bool = False) -> None:
        sent = self._sequence(reading, force)
        if sent is not None:
            self._publish_reading(sent)

    def _sequence(self, reading: m.ResourceReading, force: bool = False) -> m.ResourceReading | None:
        """The reading numbered (epoch, seq) and held as the latest, or None when nothing changed."""
        last = self._readings.get((reading.region, reading.resource))
        if not force and last is not None and abs(last.amount - reading.amount) <= EPSILON:
            return None  # both engines and the disturbance path may report one change
        self.seq += 1
        sent = m.stamp(msgspec.structs.replace(reading, seq=self.seq, epoch=self.epoch), self.id)
        assert isinstance(sent, m.ResourceReading)
        self._readings[(sent.region, sent.resource)] = sent
        return sent

    def _publish_reading(self, sent: m.ResourceReading) -> None:
        self.bus.publish(self.keys.resource(sent.region, self.id), m.encode(sent))
        self.published += 1
        with self._lock:
            self._snapshot["resource"] = [
                (self.keys.resource(r.region, self.id), m.encode(r)) for r in self._readings.values()
            ]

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
                # The snapshot still gets the latest, numbered as the last one sent.
                self._states[state.robot] = (msgspec.structs.replace(state, seq=before.seq, epoch=self.epoch), when)
                return
        self.seq += 1
        state = msgspec.structs.replace(state, seq=self.seq, epoch=self.epoch)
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
        if formula is None:
            # A task this simulator already runs (from its journal, before a restart) was verified then.
            formula = next((p.formula for p in self.engine.plans() if p.task_id == plan.task_id), None)
        if formula is not None and formula == plan.formula:
            return True
        if formula is not None or plan.task_id in self._refused_tasks:
            refuse(self.decoder, f"plan {plan.task_id}", key, "not the formula of a task verified here")
            self._ack(plan, "rejected", -1)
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
                self.post(lambda s=sample: self._heard_task(s.payload, s.key, task_id))  # type: ignore[misc]

        threading.Thread(target=ask, name=f"ask-{task_id}", daemon=True).start()

    def _heard_task(self, payload: bytes, key: str, wanted: str) -> None:
        task = self.decoder.decode(payload, key)
        if isinstance(task, m.VerifiedTask) and task.id == wanted:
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

    def _valid(self, plan: m.AllocationPlan) -> bool:
        robots = {s.robot for s in self.engine.robot_states()}
        return all(r in robots for r in plan.robots) and all(
            v in self.world.region_by_id for v in (plan.region, *plan.visits, *plan.task_visits)
        )

    def on_plan(self, plan: m.AllocationPlan, key: str) -> None:
        # Idempotent: a repeat (resent, redelivered, recovered) is acknowledged again, never run twice.
        ended = self.ended.get(plan.task_id)
        if ended is not None:
            now = time.monotonic()
            if plan.sends > 1 and now - self._repeated.get(plan.task_id, -REPEAT_END_EVERY) >= REPEAT_END_EVERY:
                # Over already, and the allocator missed the end (it sent the plan again): say
                # it again — not for a copy redelivered from history, nor for every resend.
                self._repeated[plan.task_id] = now
                self.publish(self.keys.progress(plan.region), ended)
            self._ack(plan, "ended", ended.revision)
            return
        if not self._plan_trusted(plan, key):
            return
        if not self._valid(plan):
            self.limited.warning("bad-plan", "plan %s names unknown robots or regions; ignored", short(plan.task_id))
            self._ack(plan, "rejected", -1)
            return
        running = {p.task_id: p.revision for p in self.engine.plans()}
        if plan.task_id not in running and describe(self.world, self.engine.amounts(), plan.region) is None:
            # A task we do not run for a region that is fine (a plan of an earlier life
            # redelivered, or overtaken by a sensor): judged by the site, it is over.
            self._over_already(plan)
            self._ack(plan, "ended", plan.revision)
            return
        self.engine.on_plan(plan)  # its "started" goes out with the next tick
        # Journaled before the ack: a plan acknowledged is a plan a restart goes on with.
        self.journal.save(self._journal_state(), force=True)
        self._refresh_plans()
        running = {p.task_id: p.revision for p in self.engine.plans()}
        self._ack(plan, "running", running.get(plan.task_id, plan.revision))

    def _over_already(self, plan: m.AllocationPlan) -> None:
        """End a task we do not run whose region meets its thresholds: journaled, then announced."""
        over = self._with_readings(
            m.ExecutionProgress(
                task_id=plan.task_id,
                revision=plan.revision,
                region=plan.region,
                status="completed",
                robots=list(plan.robots),
                sim_time=self.engine.sim_time,
                detail=f"{plan.region} already meets its thresholds",
            )
        )
        self._ended(over)
        self.journal.save(self._journal_state(), force=True)
        self.publish(self.keys.progress(plan.region), over)
        self.log.info("plan %s: %s already meets its thresholds; nothing to do", plan.task_id, plan.region)

    def _ack(self, plan: m.AllocationPlan, status: str, executing: int) -> None:
        self.publish(
            self.keys.plan_ack(plan.region),
            m.PlanAck(task_id=plan.task_id, revision=plan.revision, status=status, executing=executing),  # type: ignore[arg-type]
        )

    def on_disturbance(self, d: m.Disturbance, key: str) -> None:
        admitted = self.gate.by_key(d, key)  # sender from the key, time from our clock
        if admitted is None:
            return
        d = admitted
        if d.region not in self.world.region_by_id or d.resource not in self.world.resource_by_name:
            self.gate.refuse_sample(d, key, "unknown", f"no {short(d.resource)} at {short(d.region)} in this site")
            return
        if not self._fresh(d, key):
            self.gate.took(d, key)  # a repeat of one taken (or refused) before: its receipt stands
            return
        held = self.engine.amounts().get(d.region, {}).get(d.resource, 0.0)
        amount = d.amount if d.mode == "set" else held + d.amount
        # The decoder refuses NaN and absurd values; a region still never holds less than nothing.
        problem = value_problem(max(0.0, amount), non_negative=True)
        if problem is not None:
            self.gate.refuse_sample(d, key, "value", problem)  # counted, logged once per sender
            return
        amount = max(0.0, amount)
        self.gate.took(d, key)  # the sender's receipt (``mrta publish`` waits for it)
        self.engine.set_amount(d.region, d.resource, amount, reason=f"disturbance ({d.mode})")
        self.journal.touch()
        self.log.info("disturbance at %s: %s %s %g", d.region, d.resource, d.mode, d.amount)
        self._sync_readings()

    def on_reading(self, r: m.ResourceReading, key: str) -> None:
        # Readings from sensors are the truth about the site; our own come back to us too.
        admitted = self.gate.by_key(r, key)  # sender from the key, time from our clock
        if admitted is None or admitted.source == self.id or r.region not in self.world.region_by_id:
            return
        r = admitted
        if r.resource not in self.world.resource_by_name or not self._fresh(r, key):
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

    def on_failure(self, f: m.RobotFailure, key: str) -> None:
        if f.source != self.id and self._fresh(f, key):
            self._fail(f.robot, f.reason or "injected")

    def _fail(self, robot_id: str, reason: str) -> None:
        task = next((s.task_id for s in self.engine.robot_states() if s.robot == robot_id), None)
        if task is None or not self.engine.fail_robot(robot_id, reason):
            return
        self.log.warning("robot %s failed (%s) on %s", robot_id, reason, task or "no task")
        self._publish_robot_states()

    def on_command(self, c: m.SupervisorCommand, key: str) -> None:
        if not self._fresh(c, key):
            return
        if c.action == "fail_robot" and c.robot:
            self._fail(c.robot, c.reason or "commanded")
        elif c.action == "repair_robot" and c.robot:
            if not self.engine.repair_robot(c.robot):
                self.limited.warning("repair", "engine %s cannot repair robot %s", self.engine.name, short(c.robot))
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
        self.journal.touch()  # the robots moved
        if self.journal.due(now):
            self.journal.save(self._journal_state(), force=True)
        if now - self._last_all_states >= ALL_STATES_PERIOD:
            self._publish_robot_states(everyone=True)
        if now - self._last_readings >= READINGS_PERIOD:
            self._publish_all_readings()

    def status(self) -> str:
        running = len(self.engine.plans())
        resumed = f", resumed from the {self.resumed}" if self.resumed else ""
        return f"{self.engine.name} t={self.engine.sim_time:.1f}, running {running}, ended {self.completed}{resumed}"


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--speedup", type=float, default=10.0, help="simulated seconds per wall second")
    parser.add_argument(
        "--engine",
        choices=ENGINES,
        default=DEFAULT_ENGINE,
        help=f"pybullet: physics, walls, A* paths, effects per robot; kinematic: the same paths without "
        f"physics, effects at completion; external: robots are processes of their own (mrta robot, "
        f"mrta.Robot), effects at completion (default {DEFAULT_ENGINE})",
    )
    add_state_argument(parser)


def build(world: World, bus: Bus, args: argparse.Namespace) -> Process:
    return SimProcess(
        world,
        bus,
        args.id,
        speedup=args.speedup,
        engine=args.engine,
        state_dir=state_dir_from(getattr(args, "state_dir", None)),  # type: ignore[arg-type]
    )
