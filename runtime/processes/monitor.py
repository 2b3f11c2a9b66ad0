"""The environment monitor (Environment Module): readings → violations and the verification state.

It keeps the latest reading of every resource at every region (starting from the world
file), and runs the resource planning tree over them on every change and every
``--period`` seconds. In live mode each violated region on the verification path is a
*pending* repair (``assume_restored``): the tree still finds the lasso, and each of
those regions is published once as a ``Violation`` and then tracked until its task
completes or aborts, or the region recovers by itself. An outstanding violation that no
task has picked up is published again, with the same id, every ``--republish`` seconds
(inference may have restarted). The ``VerificationState`` says whether the environment
LTL holds over the current readings for ``n_s`` suffix cycles without any repair.

Zenoh keeps order within one subscriber, not across keys, so the ``completed`` progress
of a task carries the readings it changed (sequenced per source): once a task is done the
next evaluation sees its effect, and a late older reading cannot undo it. Readings are
ordered by (epoch, seq) per source, so a restarted simulator's are taken at once.

A restarted monitor does not report the open regions again as new violations: it
resumes its journal (``--state-dir``) and asks the others what is under way —
``violation/*`` (inference answers the violations it handles), ``task/*`` (open tasks,
from inference and the allocator), ``failsafe/*`` (engaged fail-safes) — and keeps their
ids; a task neither inference nor the allocator holds any more is taken as over, but only
while both are beating (after a restart of the whole site their silence means nothing). It
answers ``resource/*`` with the readings it applied, so a restarted simulator
without a journal gets the site back. An outstanding violation no task has taken up for
``--stuck-after`` seconds is reported as stuck (status, hence health and ``mrta run``).
"""

from __future__ import annotations

import argparse
import threading
import time
import uuid
from dataclasses import dataclass

import msgspec

from mrta.core.issue import describe
from mrta.core.resource_tree import ResourcePlanningTree, assume_restored
from mrta.core.verdict import environment_verdict
from mrta.core.world import EPSILON, World
from mrta.runtime import messages as m
from mrta.runtime.bus.base import Bus
from mrta.runtime.logbound import short
from mrta.runtime.process import Process
from mrta.runtime.processes.journal import Journal, add_state_argument, state_dir_from
from mrta.runtime.processes.reconcile import Ended, Reconciler

RECONCILE_PERIOD = 10.0  # wall seconds between checks that the tasks we wait for are still open
# The kinds of process that hold tasks open and answer ``task/*``: a task is forgotten as
# over only when no one of them, all beating, holds it (not while one is restarting).
HOLDERS = frozenset({"infer", "allocate"})
HOLDER_FRESH = 3.0  # wall seconds: a holder heard beating this recently has its queryables up


class OutstandingEntry(msgspec.Struct, kw_only=True):
    violation: m.Violation
    task_id: str = ""
    failsafe: bool = False


class MonitorJournal(msgspec.Struct, kw_only=True):
    readings: dict[str, dict[str, float]] = {}
    latest: list[m.ResourceReading] = []  # the reading applied last per cell (its source, epoch, seq)
    outstanding: list[OutstandingEntry] = []


@dataclass
class Outstanding:
    violation: m.Violation
    published: float
    task_id: str = ""
    failsafe: bool = False
    since: float = 0.0  # when it became outstanding (or was recovered), wall monotonic


class MonitorProcess(Process):
    kind = "monitor"

    def __init__(
        self,
        world: World,
        bus: Bus,
        process_id: str | None = None,
        *,
        period: float = 1.0,
        republish: float = 3.0,
        stuck_after: float = 60.0,
        state_dir: object = None,
    ) -> None:
        super().__init__(world, bus, process_id)
        self.period = period
        self.republish = republish
        self.stuck_after = stuck_after
        self.journal = Journal(state_dir, self.keys.site, self.id)  # type: ignore[arg-type]
        self.readings: dict[str, dict[str, float]] = world.initial_state()
        self.tree = ResourcePlanningTree(world, repair=assume_restored(world))
        self.outstanding: dict[str, Outstanding] = {}
        # (region, resource) -> the reading applied last (its source, epoch and seq order later ones).
        self.latest: dict[tuple[str, str], m.ResourceReading] = {}
        self._latest_lock = threading.Lock()  # the resource queryable reads ``latest`` on the bus thread
        self.recovered = 0
        self._last_reconcile = time.monotonic()
        self._holders: dict[str, tuple[str, float]] = {}  # process id -> (kind, wall monotonic of its last beat)
        self.evaluations = 0
        self._dirty = True
        self._changed_at = 0.0  # wall time of the reading that made the state dirty
        self._last_eval = 0.0
        # A region is under way only while a live process holds its task (reconcile.py);
        # inference acts on one no one holds, we report it stuck if that did not help.
        self.reconciler = Reconciler(
            self, self._under_way, self._adopt_end, lambda _task, _why: None, after=stuck_after
        )

    def on_setup(self) -> None:
        k = self.keys
        self.listen(k.resource(), {m.ResourceReading: self.on_reading})
        self.listen(k.task(), {m.VerifiedTask: self.on_task})
        self.listen(k.progress(), {m.ExecutionProgress: self.on_progress})
        self.listen(k.failsafe(), {m.FailSafe: self.on_failsafe})
        self.listen(k.heartbeat(), {m.Heartbeat: self.on_heartbeat})
        self._resume()
        # Whatever the site reports now (a restarted monitor does not wait for changes).
        for sample in self.bus.query(k.resource(), timeout=1.0):
            msg = self.decoder.decode(sample.payload, sample.key)
            if isinstance(msg, m.ResourceReading):
                self.on_reading(msg, sample.key)
        self._recover_repairs()
        self.declare(self.bus.queryable(k.resource(), self._answer_readings))
        # Receipts: a sensor (``mrta publish``) asks whether its reading got here.
        self.declare(self.bus.queryable(k.resource_ack(), self.gate.receipt))

    def on_shutdown(self) -> None:
        self.journal.save(self._journal_state(), force=True)

    # --- a new life ---------------------------------------------------------------------
    def _resume(self) -> None:
        saved = self.journal.load(MonitorJournal)
        if saved is None:
            return
        for region, held in saved.readings.items():
            if region in self.readings:
                self.readings[region].update(held)
        self.latest = {(r.region, r.resource): r for r in saved.latest}
        now = time.monotonic()
        for e in saved.outstanding:
            self.outstanding[e.violation.region] = Outstanding(e.violation, now, e.task_id, e.failsafe, since=now)
        self.log.info("resumed from the journal: %d outstanding violation(s)", len(self.outstanding))

    def _recover_repairs(self, quiet: bool = False) -> None:
        """What is under way, from the processes doing it: their ids, so no region is reported twice."""
        now = time.monotonic()
        for v in self._ask(self.keys.violation(), m.Violation):
            o = self.outstanding.get(v.region)
            if o is None or (not o.task_id and o.violation.id != v.id):
                self.outstanding[v.region] = Outstanding(v, now, since=o.since if o is not None else now)
        open_tasks = {t.id: t for t in self._ask(self.keys.task(), m.VerifiedTask)}
        for t in open_tasks.values():
            o = self.outstanding.get(t.region)
            if o is None:
                v = m.Violation(id=t.violation_id, region=t.region, issue=t.issue, state=t.state, detected=t.detected)
                self.outstanding[t.region] = o = Outstanding(v, now, since=now)
            if not o.task_id and (o.violation.id == t.violation_id or not t.violation_id):
                o.task_id = t.id
        for f in self._ask(self.keys.failsafe(), m.FailSafe):
            o = self.outstanding.get(f.region)
            if o is not None and o.violation.id == f.violation_id:
                o.failsafe = True
        self._forget_finished(open_tasks)
        self.journal.touch()
        if quiet:
            return
        self.reconciler.at_start()  # tasks that ended while we were down: their holders say how
        self.recovered = len(self.outstanding)
        if self.outstanding:
            self.log.info(
                "under way: %s",
                ", ".join(
                    f"{r} ({o.task_id or ('fail-safe' if o.failsafe else o.violation.id)})"
                    for r, o in sorted(self.outstanding.items())
                ),
            )

    def on_heartbeat(self, hb: m.Heartbeat, key: str) -> None:
        if self.gate.heartbeat(hb, key) is None:
            return
        if hb.process_kind in HOLDERS:
            self._holders[hb.process] = (hb.process_kind, time.monotonic())
        self.reconciler.watch.on_heartbeat(hb)

    def holders_up(self) -> bool:
        """Is every kind of task holder beating, so that its answer to ``task/*`` counts?"""
        now = time.monotonic()
        return {kind for kind, at in self._holders.values() if now - at <= HOLDER_FRESH} >= HOLDERS

    def _forget_finished(self, open_tasks: dict[str, m.VerifiedTask]) -> None:
        # A task no one holds open any more ended while we were not listening: the
        # readings now say whether its region needs anything else. Silence from holders
        # that are down (restarting with us) says nothing: the task may well still run.
        if not self.holders_up():
            return
        for region, o in list(self.outstanding.items()):
            if o.task_id and o.task_id not in open_tasks:
                del self.outstanding[region]
                self._dirty = True

    def _under_way(self) -> dict[str, str]:
        return {o.task_id: region for region, o in self.outstanding.items() if o.task_id}

    def _adopt_end(self, end: Ended) -> None:
        if isinstance(end, m.ExecutionProgress):
            self.on_progress(end, "")
            return
        for o in self.outstanding.values():
            if o.task_id == end.task_id:  # inference infers again or engages the fail-safe
                o.task_id, o.since = "", time.monotonic()
                self.journal.touch()

    def _ask(self, selector: str, kind: type) -> list:  # type: ignore[type-arg]
        found = []
        for sample in self.bus.query(selector, timeout=1.0):
            msg = self.decoder.decode(sample.payload, sample.key)
            if isinstance(msg, kind):
                found.append(msg)
        return found

    def _answer_readings(self, _selector: str) -> list[tuple[str, bytes]]:
        with self._latest_lock:
            held = list(self.latest.values())
        return [(self.keys.resource(r.region, r.source or "monitor"), m.encode(r)) for r in held]

    def _journal_state(self) -> MonitorJournal:
        return MonitorJournal(
            readings=self.readings,
            latest=list(self.latest.values()),
            outstanding=[
                OutstandingEntry(violation=o.violation, task_id=o.task_id, failsafe=o.failsafe)
                for o in self.outstanding.values()
            ],
        )

    # --- inputs ---------------------------------------------------------------------
    def on_reading(self, r: m.ResourceReading, key: str) -> None:
        if key:  # "" for the readings a completion carries (progress: the simulator's key)
            admitted = self.gate.by_key(r, key)
            if admitted is None:
                return
            r = admitted
        held = self.readings.get(r.region)
        if held is None or r.resource not in self.world.resource_by_name:
            self.gate.refuse_sample(r, key, "unknown", f"no {short(r.resource)} at {short(r.region)} in this site")
            return
        if key:
            self.gate.took(r, key)  # the sender's receipt (``mrta publish`` waits for it)
        cell = (r.region, r.resource)
        last = self.latest.get(cell)
        if not m.newer(r, last):
            return  # older than what we applied (a repeat, a late or redelivered sample)
        with self._latest_lock:
            self.latest[cell] = r
        self.journal.touch()
        if abs(held.get(r.resource, float("nan")) - r.amount) > EPSILON or r.resource not in held:
            held[r.resource] = r.amount
            if not self._dirty:
                self._changed_at = r.sent or time.time()
            self._dirty = True

    def on_drained(self) -> None:
        # After the whole burst: a completion's several readings are judged together.
        if self._dirty:
            self.evaluate()
        if self.journal.due():
            self.journal.save(self._journal_state(), force=True)

    def on_task(self, t: m.VerifiedTask, _key: str) -> None:
        o = self.outstanding.get(t.region)
        if o is not None and o.violation.id == t.violation_id and o.task_id != t.id:
            o.task_id = t.id
            self.journal.touch()

    def on_progress(self, p: m.ExecutionProgress, _key: str) -> None:
        if p.status not in {"completed", "aborted"}:
            return
        for reading in p.readings:
            self.on_reading(reading, "")
        for region, o in list(self.outstanding.items()):
            if o.task_id == p.task_id:
                del self.outstanding[region]
                self._dirty = True
                self.journal.touch()

    def on_failsafe(self, f: m.FailSafe, _key: str) -> None:
        o = self.outstanding.get(f.region)
        if o is not None and o.violation.id == f.violation_id:
            o.failsafe = True

    # --- evaluation ------------------------------------------------------------------
    def evaluate(self) -> None:
        self._dirty = False
        self._last_eval = time.monotonic()
        self.evaluations += 1
        plan = self.tree.search(self.readings)
        violated: list[str] = []
        for _, repair in plan.violations:
            if repair.region not in violated:
                violated.append(repair.region)
        if not plan.satisfied:
            # Not even pending repairs give a lasso: report every broken region.
            violated = [r.id for r in self.world.regions if r.violations(self.readings.get(r.id, {}))]
        # A region that recovered on its own (a sensor corrected, a human fixed it) is done.
        for region in list(self.outstanding):
            if region not in violated and not self.outstanding[region].task_id:
                del self.outstanding[region]
                self.journal.touch()
        detected = self._changed_at or time.time()
        for region in violated:
            if region in self.outstanding:
                continue
            issue = describe(self.world, self.readings, region)
            if issue is None:
                continue
            v = m.Violation(
                id=f"v-{region}-{uuid.uuid4().hex[:8]}",
                region=region,
                issue=m.IssueData.of(issue),
                state={r: dict(a) for r, a in self.readings.items()},
                detected=detected,
            )
            self.outstanding[region] = Outstanding(v, time.monotonic(), since=time.monotonic())
            self.journal.touch()
            self.publish(self.keys.violation(region), v)
            self.log.info("violation %s: %s", v.id, issue.text(self.world))
        self._changed_at = 0.0
        # One meaning of verified for `mrta run` and `mrta solve` (core/verdict.py), and no repair under way.
        verified = environment_verdict(self.world, plan, self.readings).verified and not self.outstanding
        self.publish(
            self.keys.verification(self.id),
            m.VerificationState(
                verified=verified,
                suffix_cycles=self.tree.suffix_cycles,
                violated=violated,
                pending=sorted(self.outstanding),
                path=[n.region for n in plan.path if n.region is not None],
                readings={r: dict(a) for r, a in self.readings.items()},
                evaluations=self.evaluations,
            ),
        )

    def on_tick(self, now: float) -> None:
        if self._dirty or now - self._last_eval >= self.period:
            self.evaluate()
        for o in self.outstanding.values():
            if not o.task_id and not o.failsafe and now - o.published >= self.republish:
                o.published = now
                self.publish(self.keys.violation(o.violation.region), o.violation)
        waiting = any(not o.failsafe and now - o.since >= RECONCILE_PERIOD for o in self.outstanding.values())
        if waiting and now - self._last_reconcile >= RECONCILE_PERIOD:
            # A completion can be lost (a link down at the wrong moment), a task can be under
            # way for an id we did not issue (we restarted while inference could not answer):
            # ask who holds what, take their ids, forget what no one holds.
            self._last_reconcile = now
            self._recover_repairs(quiet=True)
        self.reconciler.on_tick(now)
        if self.journal.due(now):
            self.journal.save(self._journal_state(), force=True)

    def stuck(self, now: float | None = None) -> list[str]:
        """Outstanding violations no task has taken up (nor the fail-safe) for ``stuck_after`` seconds."""
        now = time.monotonic() if now is None else now
        return [
            f"{region} has had no task for {now - o.since:.0f} s"
            for region, o in sorted(self.outstanding.items())
            if not o.task_id and not o.failsafe and now - o.since >= self.stuck_after
        ] + self.reconciler.alarms(now)

    def status(self) -> str:
        stuck = self.stuck()
        if stuck:
            return "stuck: " + "; ".join(stuck)
        return f"outstanding {len(self.outstanding)}, evaluations {self.evaluations}"


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--period", type=float, default=1.0, help="seconds between verifications without changes")
    parser.add_argument(
        "--republish", type=float, default=3.0, help="seconds before an unanswered violation is published again"
    )
    parser.add_argument(
        "--stuck-after",
        type=float,
        default=60.0,
        help="seconds a violation may wait for a task before it counts as stuck",
    )
    add_state_argument(parser)


def build(world: World, bus: Bus, args: argparse.Namespace) -> Process:
    return MonitorProcess(
        world,
        bus,
        args.id,
        period=args.period,
        republish=args.republish,
        stuck_after=getattr(args, "stuck_after", 60.0),
        state_dir=state_dir_from(getattr(args, "state_dir", None)),
    )
