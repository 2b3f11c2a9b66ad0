"""Task state reconciled from its holders: a task is under way only while a live process holds it.

The monitor and inference remember which task repairs a region (their journals), but they
are not the ones doing it: the allocator plans it and the executor (the simulator) runs it.
When they restart together with the executor — or merely miss the completion — their
journal says "under way" for a task that ended long ago. So they ask the *holders*:

* the allocator and the simulator answer ``holding/<region>`` (``Keys.holding``) with what
  they know of each task of the region: the task itself while the allocator holds it open
  (``VerifiedTask``), its plan while it runs (``AllocationPlan``), its final progress once
  it completed or aborted (``ExecutionProgress``) and the allocator's ``TaskFailed`` when it
  could not serve it. Ends are kept per region (the latest ``ENDS_PER_REGION``) and
  journaled by both, so they survive the holders' restarts too;
* the asker adopts a terminal state (``Holdings.ended``, ``Holdings.failed``) as if it had
  heard it live, and counts a task that no live holder names (``Holdings.held``) as
  *unheld*: after ``UNHELD_AFTER`` seconds of that, with the allocator and the simulator
  both beating, inference raises an alarm and acts (infers the region again, or drops it
  when the readings say it is fine), and the monitor reports it stuck if that did not help.

Everything here is keyed by task id, so an answer heard twice changes nothing.
"""

from __future__ import annotations

import threading
import time
from collections import OrderedDict
from collections.abc import Callable, Iterable
from dataclasses import dataclass, field
from typing import Any

from mrta.runtime import messages as m
from mrta.runtime.bus.base import Bus
from mrta.runtime.keys import Keys, matches

ENDS_PER_REGION = 16  # a region has at most one active task: the latest ends are the ones asked for
UNHELD_AFTER = 10.0  # wall seconds a task may be held by no live process before someone acts
CHECK_PERIOD = 5.0  # wall seconds between two checks of the tasks we count as under way
HOLDER_KINDS = frozenset({"allocate", "sim"})
HOLDER_FRESH = 3.0  # a holder heard beating this recently has its queryable up

Ended = m.ExecutionProgress | m.TaskFailed


def is_end(msg: object) -> bool:
    """A terminal state: a completed or aborted progress, or the allocator's failure."""
    return isinstance(msg, m.TaskFailed) or (
        isinstance(msg, m.ExecutionProgress) and msg.status in {"completed", "aborted"}
    )


class TaskStates:
    """What a holder (allocator, simulator) answers on ``holding/*``: tasks held, and their ends.

    Updated on the process thread, read by the queryable on the bus thread (a lock).
    """

    def __init__(self, keys: Keys, per_region: int = ENDS_PER_REGION) -> None:
        self.keys = keys
        self.per_region = per_region
        self._ends: dict[str, OrderedDict[str, Ended]] = {}
        self._held: list[tuple[str, bytes]] = []
        self._ended: list[tuple[str, bytes]] = []
        self._lock = threading.Lock()

    def end(self, msg: Ended) -> bool:
        """Note a task's terminal state; False when it was known already."""
        region = self._ends.setdefault(msg.region, OrderedDict())
        if msg.task_id in region:
            return False
        region[msg.task_id] = msg
        while len(region) > self.per_region:
            region.popitem(last=False)
        self._refresh_ends()
        return True

    def ended(self, task_id: str, region: str) -> Ended | None:
        held = self._ends.get(region)
        return held.get(task_id) if held is not None else None

    def hold(self, items: Iterable[m.VerifiedTask | m.AllocationPlan]) -> None:
        """The tasks held now (replaces the last call's)."""
        encoded = [(self.keys.holding(i.region), m.encode(i)) for i in items]
        with self._lock:
            self._held = encoded

    def answer(self, selector: str) -> list[tuple[str, bytes]]:
        """The queryable's handler: the entries of the regions ``selector`` names."""
        with self._lock:
            every = self._held + self._ended
        return [(k, p) for k, p in every if matches(selector, k)]

    def journal(self) -> list[Ended]:
        return [e for region in self._ends.values() for e in region.values()]

    def restore(self, ends: Iterable[Ended]) -> None:
        for e in ends:
            self._ends.setdefault(e.region, OrderedDict())[e.task_id] = e
        self._refresh_ends()

    def _refresh_ends(self) -> None:
        encoded = [(self.keys.holding(e.region), m.encode(e)) for r in self._ends.values() for e in r.values()]
        with self._lock:
            self._ended = encoded


@dataclass
class Holdings:
    """What the holders said about the tasks asked for."""

    ended: dict[str, m.ExecutionProgress] = field(default_factory=dict)
    failed: dict[str, m.TaskFailed] = field(default_factory=dict)
    held: set[str] = field(default_factory=set)

    def knows(self, task_id: str) -> bool:
        return task_id in self.ended or task_id in self.failed or task_id in self.held


def ask(bus: Bus, keys: Keys, decoder: m.Decoder, regions: Iterable[str], timeout: float = 1.0) -> Holdings:
    """Ask the holders about the tasks of ``regions`` (one query; every region when many)."""
    wanted = sorted(set(regions))
    found = Holdings()
    if not wanted:
        return found
    selector = keys.holding(wanted[0] if len(wanted) == 1 else "*")
    for sample in bus.query(selector, timeout=timeout):
        msg = decoder.decode(sample.payload, sample.key)
        if getattr(msg, "region", None) not in wanted:
            continue
        if isinstance(msg, m.ExecutionProgress) and msg.status in {"completed", "aborted"}:
            found.ended[msg.task_id] = msg
        elif isinstance(msg, m.TaskFailed):
            found.failed[msg.task_id] = msg
        elif isinstance(msg, m.VerifiedTask):
            found.held.add(msg.id)
        elif isinstance(msg, m.AllocationPlan):
            found.held.add(msg.task_id)
    return found


class HolderWatch:
    """Which holders beat recently (their silence says nothing: they may be restarting)."""

    def __init__(self, kinds: frozenset[str] = HOLDER_KINDS) -> None:
        self.kinds = kinds
        self._beats: dict[str, tuple[str, float]] = {}

    def on_heartbeat(self, hb: m.Heartbeat, _key: str = "") -> None:
        if hb.process_kind in self.kinds:
            self._beats[hb.process] = (hb.process_kind, time.monotonic())

    def up(self, now: float | None = None) -> bool:
        now = time.monotonic() if now is None else now
        return {kind for kind, at in self._beats.values() if now - at <= HOLDER_FRESH} >= self.kinds


class Unheld:
    """Tasks that no live holder names, since when: ``due`` those unheld for ``UNHELD_AFTER``."""

    def __init__(self, after: float = UNHELD_AFTER) -> None:
        self.after = after
        self.since: dict[str, float] = {}

    def update(self, asked: Iterable[str], found: Holdings, holders_up: bool, now: float) -> list[str]:
        """Note the answer for the ``asked`` task ids; the ids unheld for ``after`` seconds now."""
        due = []
        for task_id in asked:
            if found.knows(task_id) or not holders_up:
                # Held (or ended: the caller adopts it), or nobody could tell: not unheld.
                self.since.pop(task_id, None)
                continue
            first = self.since.setdefault(task_id, now)
            if now - first >= self.after:
                due.append(task_id)
        return due

    def forget(self, task_id: str) -> None:
        self.since.pop(task_id, None)


def ask_in_background(
    bus: Bus,
    keys: Keys,
    regions: list[str],
    post: Callable[[Callable[[], None]], None],
    then: Callable[[Holdings], None],
) -> None:
    """``ask`` on a thread of its own (a query waits for its replies); ``then`` runs via ``post``."""

    def work() -> None:
        found = ask(bus, keys, m.Decoder(), regions)  # a decoder of its own: not the process thread's
        post(lambda: then(found))

    threading.Thread(target=work, name="ask-holders", daemon=True).start()


ALARM_SHOWN = 15.0  # wall seconds an alarm stays in the status (the supervisor hears it, once per episode)


class Reconciler:
    """The asker's side (monitor, inference): every ``CHECK_PERIOD`` s, ask about the tasks counted under way.

    ``under_way()`` gives task id -> region of the tasks the process counts as under way;
    a task a holder says ended goes to ``adopt`` (its final progress or ``TaskFailed``, as if
    heard live), one no live holder names for ``after`` seconds to ``unheld`` (with the
    alarm's text), once. The alarms show in ``alarms()`` (the process's status).
    """

    def __init__(
        self,
        process: Any,
        under_way: Callable[[], dict[str, str]],
        adopt: Callable[[Ended], None],
        unheld: Callable[[str, str], None],
        after: float | None = None,
        period: float | None = None,
    ) -> None:
        self.process = process
        self.under_way = under_way
        self.adopt = adopt
        self.on_unheld = unheld
        self.period = CHECK_PERIOD if period is None else period
        self.watch = HolderWatch()
        self.unheld = Unheld(UNHELD_AFTER if after is None else after)
        self.adopted = 0
        self.raised = 0
        self._asking = False
        self._last = time.monotonic()
        self._alarms: dict[str, tuple[str, float]] = {}  # task id -> (text, when raised)

    def at_start(self) -> int:
        """Ask once, now (a restart, before our own queryables are up); the ends adopted."""
        tasks = self.under_way()
        if not tasks:
            return 0
        p = self.process
        before = self.adopted
        self._heard(tasks, ask(p.bus, p.keys, p.decoder, tasks.values()), time.monotonic())
        return self.adopted - before

    def on_tick(self, now: float) -> None:
        if self._asking or now - self._last < self.period:
            return
        self._last = now
        tasks = self.under_way()
        if not tasks:
            self.unheld.since.clear()
            return
        self._asking = True
        up = self.watch.up(now)  # judged at the question: a holder that dies meanwhile says nothing
        p = self.process

        def then(found: Holdings) -> None:
            self._asking = False
            self._heard(tasks, found, time.monotonic(), up)

        ask_in_background(p.bus, p.keys, list(tasks.values()), p.post, then)

    def _heard(self, tasks: dict[str, str], found: Holdings, now: float, up: bool | None = None) -> None:
        still = self.under_way()
        for task_id in tasks:
            end = found.failed.get(task_id) or found.ended.get(task_id)
            if end is not None and task_id in still:
                self.adopted += 1
                self.process.log.info("task %s %s (the holders say so); adopted", task_id, _how(end))
                self.adopt(end)
        still = self.under_way()
        asked = [t for t in tasks if t in still]
        for task_id in self.unheld.update(asked, found, self.watch.up(now) if up is None else up, now):
            text = f"task {task_id} for {still[task_id]} is held by no live process"
            if task_id in self._alarms:
                continue
            self.raised += 1
            self._alarms[task_id] = (text, now)
            self.process.log.error("ALARM: %s (allocator and simulator up, for %.0f s)", text, self.unheld.after)
            self.on_unheld(task_id, text)

    def alarms(self, now: float | None = None) -> list[str]:
        now = time.monotonic() if now is None else now
        under_way = self.under_way()
        for task_id, (_, when) in list(self._alarms.items()):
            if task_id not in under_way and now - when > ALARM_SHOWN:
                del self._alarms[task_id]
                self.unheld.forget(task_id)
        return [text for text, _ in self._alarms.values()]


def _how(end: Ended) -> str:
    return f"failed ({end.reason})" if isinstance(end, m.TaskFailed) else end.status
