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
next evaluation sees its effect, and a late older reading cannot undo it.
"""

from __future__ import annotations

import argparse
import time
import uuid
from dataclasses import dataclass

from mrta.core.issue import describe
from mrta.core.resource_tree import ResourcePlanningTree, assume_restored
from mrta.core.world import EPSILON, World
from mrta.runtime import messages as m
from mrta.runtime.bus.base import Bus
from mrta.runtime.process import Process


@dataclass
class Outstanding:
    violation: m.Violation
    published: float
    task_id: str = ""
    failsafe: bool = False


class MonitorProcess(Process):
    kind = "monitor"

    def __init__(
        self, world: World, bus: Bus, process_id: str | None = None, *, period: float = 1.0, republish: float = 3.0
    ) -> None:
        super().__init__(world, bus, process_id)
        self.period = period
        self.republish = republish
        self.readings: dict[str, dict[str, float]] = world.initial_state()
        self.tree = ResourcePlanningTree(world, repair=assume_restored(world))
        self.outstanding: dict[str, Outstanding] = {}
        # (region, resource) -> (source, seq) of the reading applied last.
        self.applied: dict[tuple[str, str], tuple[str, int]] = {}
        self.evaluations = 0
        self._dirty = True
        self._changed_at = 0.0  # wall time of the reading that made the state dirty
        self._last_eval = 0.0

    def on_setup(self) -> None:
        k = self.keys
        self.listen(k.resource(), {m.ResourceReading: self.on_reading})
        self.listen(k.task(), {m.VerifiedTask: self.on_task})
        self.listen(k.progress(), {m.ExecutionProgress: self.on_progress})
        self.listen(k.failsafe(), {m.FailSafe: self.on_failsafe})
        # Whatever the site reports now (a restarted monitor does not wait for changes).
        for sample in self.bus.query(k.resource(), timeout=1.0):
            msg = self.decoder.decode(sample.payload, sample.key)
            if isinstance(msg, m.ResourceReading):
                self.on_reading(msg, sample.key)

    # --- inputs ---------------------------------------------------------------------
    def on_reading(self, r: m.ResourceReading, _key: str) -> None:
        held = self.readings.get(r.region)
        if held is None or r.resource not in self.world.resource_by_name:
            self.log.warning("reading for unknown %s/%s ignored", r.region, r.resource)
            return
        cell = (r.region, r.resource)
        if r.seq:
            last = self.applied.get(cell)
            if last is not None and last[0] == r.source and last[1] >= r.seq:
                return  # older than what we already have from this source
            self.applied[cell] = (r.source, r.seq)
        if abs(held.get(r.resource, float("nan")) - r.amount) > EPSILON or r.resource not in held:
            held[r.resource] = r.amount
            if not self._dirty:
                self._changed_at = r.sent or time.time()
            self._dirty = True

    def on_drained(self) -> None:
        # After the whole burst: a completion's several readings are judged together.
        if self._dirty:
            self.evaluate()

    def on_task(self, t: m.VerifiedTask, _key: str) -> None:
        o = self.outstanding.get(t.region)
        if o is not None and o.violation.id == t.violation_id:
            o.task_id = t.id

    def on_progress(self, p: m.ExecutionProgress, _key: str) -> None:
        if p.status not in {"completed", "aborted"}:
            return
        for reading in p.readings:
            self.on_reading(reading, "")
        for region, o in list(self.outstanding.items()):
            if o.task_id == p.task_id:
                del self.outstanding[region]
                self._dirty = True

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
            self.outstanding[region] = Outstanding(v, time.monotonic())
            self.publish(self.keys.violation(region), v)
            self.log.info("violation %s: %s", v.id, issue.text(self.world))
        self._changed_at = 0.0
        verified = plan.satisfied and not violated and not self.outstanding
        self.publish(
            self.keys.verification(),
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

    def status(self) -> str:
        return f"outstanding {len(self.outstanding)}, evaluations {self.evaluations}"


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--period", type=float, default=1.0, help="seconds between verifications without changes")
    parser.add_argument(
        "--republish", type=float, default=3.0, help="seconds before an unanswered violation is published again"
    )


def build(world: World, bus: Bus, args: argparse.Namespace) -> Process:
    return MonitorProcess(world, bus, args.id, period=args.period, republish=args.republish)
