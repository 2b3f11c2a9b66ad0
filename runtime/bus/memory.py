"""An in-memory bus for unit tests: the same interface and threading as Zenoh.

Several ``MemoryBus`` objects attached to one ``MemoryHub`` see each other, like
sessions connected to one router. Deliveries happen on the hub's dispatcher thread,
not the publisher's, so a test catches a process that blocks or re-enters in a
callback just as it would on Zenoh.

Like Zenoh's advanced publishers, each bus keeps the last samples it published on each
recovered key (``mrta.runtime.bus.qos``) until it closes, and a subscription with
history starts with them, so a process restarted in a unit test hears the same past
as it would on a real site (a memory hub never loses a sample, so there is nothing to
recover).
"""

from __future__ import annotations

import itertools
import queue
import threading
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass, field

from mrta.core.errors import BusError
from mrta.runtime.bus.base import Bus, Handle, LivelinessCallback, QueryHandler, Sample, SampleCallback
from mrta.runtime.bus.qos import qos_for, recovered_pattern
from mrta.runtime.keys import matches


@dataclass
class _Entry:
    id: int
    bus: MemoryBus
    key_expr: str
    callback: Callable[..., object]


@dataclass
class MemoryHub:
    """The shared 'router': subscriptions, queryables and tokens of every attached bus."""

    subscribers: dict[int, _Entry] = field(default_factory=dict)
    queryables: dict[int, _Entry] = field(default_factory=dict)
    watchers: dict[int, _Entry] = field(default_factory=dict)
    tokens: dict[int, tuple[MemoryBus, str]] = field(default_factory=dict)
    # (publishing bus id, key) -> its last samples: the publishers' caches.
    caches: dict[tuple[int, str], deque[Sample]] = field(default_factory=dict)
    lock: threading.RLock = field(default_factory=threading.RLock)
    _ids: itertools.count[int] = field(default_factory=itertools.count)
    _jobs: queue.Queue[Callable[[], None] | None] = field(default_factory=queue.Queue)
    _thread: threading.Thread | None = None

    def next_id(self) -> int:
        return next(self._ids)

    def dispatch(self, job: Callable[[], None]) -> None:
        with self.lock:
            if self._thread is None:
                self._thread = threading.Thread(target=self._loop, name="memory-bus", daemon=True)
                self._thread.start()
        self._jobs.put(job)

    def _loop(self) -> None:
        while (job := self._jobs.get()) is not None:
            try:
                job()
            except Exception:  # a faulty callback must not stop deliveries to the others
                import logging

                logging.getLogger("mrta.bus").exception("memory bus callback failed")

    def flush(self, timeout: float = 2.0) -> None:
        """Wait until every delivery queued so far has run (tests call this instead of sleeping)."""
        done = threading.Event()
        self.dispatch(done.set)
        if not done.wait(timeout):
            raise TimeoutError("memory bus did not drain")


class _MemoryHandle(Handle):
    def __init__(self, table: dict[int, object], entry_id: int, on_undeclare: Callable[[], None] | None = None) -> None:
        self._table, self._id, self._on_undeclare = table, entry_id, on_undeclare

    def undeclare(self) -> None:
        if self._table.pop(self._id, None) is not None and self._on_undeclare:
            self._on_undeclare()


class MemoryBus(Bus):
    def __init__(self, hub: MemoryHub | None = None) -> None:
        self.hub = hub if hub is not None else MemoryHub()
        self.closed = False
        self._handles: list[Handle] = []
        self._id = self.hub.next_id()

    def _check(self) -> None:
        if self.closed:
            raise BusError("the bus is closed")

    def publish(self, key: str, payload: bytes) -> None:
        self._check()
        sample = Sample(key, bytes(payload))
        qos = qos_for(key)
        with self.hub.lock:
            if qos.recovered:
                cache = self.hub.caches.setdefault((self._id, key), deque(maxlen=qos.cache))
                cache.append(sample)
            targets = [e for e in self.hub.subscribers.values() if matches(e.key_expr, key)]
        for entry in targets:
            self.hub.dispatch(lambda e=entry: e.callback(sample))  # type: ignore[misc]

    def subscribe(self, key_expr: str, callback: SampleCallback, *, history: bool | None = None) -> Handle:
        if not (recovered_pattern(key_expr) if history is None else history):
            return self._declare(self.hub.subscribers, key_expr, callback)
        # Declared and handed the caches under one lock: no sample is missed or doubled in between.
        with self.hub.lock:
            handle = self._declare(self.hub.subscribers, key_expr, callback)
            past = [s for (_, key), cache in self.hub.caches.items() if matches(key_expr, key) for s in cache]
        for sample in past:
            self.hub.dispatch(lambda s=sample: callback(s))  # type: ignore[misc]
        return handle

    def queryable(self, key_expr: str, handler: QueryHandler) -> Handle:
        return self._declare(self.hub.queryables, key_expr, handler)

    def query(self, selector: str, timeout: float = 1.0) -> list[Sample]:
        self._check()
        with self.hub.lock:
            targets = [e for e in self.hub.queryables.values() if _intersects(e.key_expr, selector)]
        replies: list[Sample] = []
        done = threading.Event()

        def ask() -> None:
            for entry in targets:
                replies.extend(Sample(k, p) for k, p in entry.callback(selector))  # type: ignore[attr-defined]
            done.set()

        self.hub.dispatch(ask)
        done.wait(timeout)
        return replies

    def declare_token(self, key: str) -> Handle:
        self._check()
        token_id = self.hub.next_id()
        with self.hub.lock:
            self.hub.tokens[token_id] = (self, key)
            watchers = [w for w in self.hub.watchers.values() if matches(w.key_expr, key)]
        for w in watchers:
            self.hub.dispatch(lambda w=w: w.callback(key, True))  # type: ignore[misc]

        def gone() -> None:
            with self.hub.lock:
                targets = [w for w in self.hub.watchers.values() if matches(w.key_expr, key)]
            for w in targets:
                self.hub.dispatch(lambda w=w: w.callback(key, False))  # type: ignore[misc]

        handle = _MemoryHandle(self.hub.tokens, token_id, gone)  # type: ignore[arg-type]
        self._handles.append(handle)
        return handle

    def subscribe_liveliness(self, key_expr: str, callback: LivelinessCallback, history: bool = True) -> Handle:
        handle = self._declare(self.hub.watchers, key_expr, callback)
        if history:
            with self.hub.lock:
                alive = [key for _, key in self.hub.tokens.values() if matches(key_expr, key)]
            for key in alive:
                self.hub.dispatch(lambda k=key: callback(k, True))  # type: ignore[misc]
        return handle

    def _declare(self, table: dict[int, _Entry], key_expr: str, callback: Callable[..., object]) -> Handle:
        self._check()
        entry = _Entry(self.hub.next_id(), self, key_expr, callback)
        with self.hub.lock:
            table[entry.id] = entry
        handle = _MemoryHandle(table, entry.id)  # type: ignore[arg-type]
        self._handles.append(handle)
        return handle

    def close(self) -> None:
        if self.closed:
            return
        self.closed = True
        for handle in reversed(self._handles):
            handle.undeclare()
        self._handles.clear()
        with self.hub.lock:
            for cache_key in [c for c in self.hub.caches if c[0] == self._id]:
                del self.hub.caches[cache_key]


def _intersects(a: str, b: str) -> bool:
    """Good enough for tests: either expression matches the other as a key."""
    return matches(a, b) or matches(b, a)
