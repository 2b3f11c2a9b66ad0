"""The lifecycle every mrta process shares: setup → run → shutdown.

The shape follows py_trees' behaviours:

* ``setup()``   declare subscriptions, queryables and the liveliness token; the
                subclass's ``on_setup()`` adds its own (called once);
* ``run()``     the process's own thread takes bus samples from a queue, decodes them
                and calls the handler registered for their message type, and calls
                ``on_tick(now)`` every ``tick`` seconds; it ends when ``stop()`` is called
                (SIGINT/SIGTERM do that) — this is the only thread that runs process logic;
* ``shutdown()`` the subclass's ``on_shutdown()``, then the token and every declaration
                go away; the caller closes the bus.

Bus callbacks only enqueue ``(key, payload)``: they never decode, block, or publish,
because they run on Zenoh's thread. Work that takes long (a model call) goes to a
worker thread and comes back through ``post()``.
"""

from __future__ import annotations

import logging
import os
import queue
import signal
import threading
import time
from collections.abc import Callable
from typing import Any, ClassVar

from mrta.core.world import World
from mrta.runtime import lifeline, logbound, messages
from mrta.runtime.bus.base import Bus, Handle, Sample
from mrta.runtime.keys import Keys
from mrta.runtime.security.senders import Gate

HEARTBEAT_PERIOD = 1.0
# A loop turn this late means the process was stopped, not busy (a tick is 50 ms).
FROZEN_AFTER = 3.0
_STOP = object()


class Process:
    """Base class of monitor, infer, allocate, sim and supervise."""

    kind: ClassVar[str] = "process"
    tick: ClassVar[float] = 0.05

    def __init__(self, world: World, bus: Bus, process_id: str | None = None) -> None:
        self.world = world
        self.bus = bus
        self.id = process_id or self.kind
        self.keys = Keys(world.site.name)
        self.log = logging.getLogger(f"mrta.{self.kind}")
        self.limited = logbound.Limiter(self.log)  # warnings the bus can repeat: rate-limited
        self.decoder = messages.Decoder()
        # Sender from the key, time from our clock (``mrta.runtime.security.senders``).
        self.gate = Gate(self.decoder, self.kind)
        self.published = 0
        self.started = time.monotonic()
        self._inbox: queue.Queue[Any] = queue.Queue()
        self._handlers: dict[type, Callable[[Any, str], None]] = {}
        self._declared: list[Handle] = []
        self._stopping = threading.Event()
        self._stop_asked = False  # set by a signal handler: a plain store, no lock (see ``stop``)
        self._last_heartbeat = 0.0
        self._last_tick = 0.0
        self.exit_code = 0

    # --- what subclasses write ---------------------------------------------------
    def on_setup(self) -> None:
        """Declare this process's subscriptions (``self.listen``) and queryables."""

    def on_tick(self, now: float) -> None:
        """Periodic work, on the process thread."""

    def on_drained(self) -> None:
        """Called after a burst of queued messages is handled (batch work goes here)."""

    def on_shutdown(self) -> None:
        """Release what ``on_setup`` acquired beyond bus declarations."""

    @property
    def name(self) -> str:
        """``allocate``, or ``allocate (allocate-2)`` when the id differs from the kind."""
        return self.kind if self.id == self.kind else f"{self.kind} ({self.id})"

    def status(self) -> str:
        return "running"

    def degraded(self) -> str:
        """Why this process works on with less than it should ("" when it does not): its journal unwritten."""
        journal = getattr(self, "journal", None)
        return str(getattr(journal, "degraded", "") or "")

    # --- helpers for subclasses ----------------------------------------------------
    def listen(self, key_expr: str, handlers: dict[type, Callable[[Any, str], None]]) -> None:
        """Subscribe to ``key_expr``; each decoded message goes to the handler of its type."""
        for kind, handler in handlers.items():
            self._handlers[kind] = handler
        self._declared.append(self.bus.subscribe(key_expr, self._enqueue))

    def publish(self, key: str, message: Any) -> None:
        self.bus.publish(key, messages.encode(messages.stamp(message, self.id)))
        self.published += 1

    def post(self, job: Callable[[], None]) -> None:
        """Run ``job`` on the process thread (from a worker thread or a bus callback)."""
        self._inbox.put(job)

    def declare(self, handle: Handle) -> Handle:
        self._declared.append(handle)
        return handle

    # --- the lifecycle ---------------------------------------------------------------
    def setup(self) -> None:
        self.on_setup()
        self.declare(self.bus.declare_token(self.keys.alive(self.id)))
        self.log.info("%s up (pid %d, site %s)", self.name, os.getpid(), self.keys.site)

    def _enqueue(self, sample: Sample) -> None:
        # On the bus thread: enqueue and return, nothing else.
        self._inbox.put(sample)

    def stop(self, wake: bool = True) -> None:
        """Ask ``run`` to end, from any thread.

        A signal handler passes ``wake=False``: it runs on the main thread between two
        bytecodes, maybe inside ``Queue.get`` holding the inbox's lock, and putting on the
        inbox then deadlocks (the process never exits). Setting the ``Event`` takes a lock
        too, its condition's: a second stop signal landing while the first handler is inside
        ``Event.set`` (SIGTERM from the kernel and from the lifeline's watchdog, when the
        launcher was SIGKILLed) deadlocked there — the close hang of issue 20, found by the
        hard exit's thread dump. So a handler only stores a flag; ``run`` sees it within a tick.
        """
        self._stop_asked = True
        if wake:
            self._stopping.set()
            self._inbox.put(_STOP)

    @property
    def stopping(self) -> bool:
        return self._stop_asked or self._stopping.is_set()

    def run(self) -> None:
        last = time.monotonic()
        while not self.stopping:
            now = time.monotonic()
            if now - last > FROZEN_AFTER:
                # SIGSTOP, a suspended VM, a debugger: the router has dropped our session by
                # now; the bus reconnects and recovers what we missed, and handlers take the
                # repeats. Worth a line in the log, since health saw us as gone meanwhile.
                self.log.warning(
                    "%s was frozen (or blocked) for %.1f s; catching up from the bus", self.name, now - last
                )
            last = now
            if now - self._last_heartbeat >= HEARTBEAT_PERIOD:
                self._last_heartbeat = now
                self._heartbeat(now)
                if lifeline.orphaned():  # a launcher killed with SIGKILL cannot stop us
                    self.log.warning("the process that started me is gone; stopping")
                    lifeline.hard_exit_if_orphaned()
                    break
            if now - self._last_tick >= self.tick:
                self._last_tick = now
                self._guard(self.on_tick, now)
            timeout = max(0.0, self.tick - (time.monotonic() - self._last_tick))
            try:
                item = self._inbox.get(timeout=timeout)
            except queue.Empty:
                continue
            self._handle(item)
            # Drain what is already queued before the next tick, so bursts are handled in order.
            while not self.stopping:
                try:
                    item = self._inbox.get_nowait()
                except queue.Empty:
                    break
                self._handle(item)
            self._guard(self.on_drained)

    def _handle(self, item: Any) -> None:
        if item is _STOP:
            return
        if isinstance(item, Sample):
            message = self.decoder.decode(item.payload, item.key)
            if message is None:
                return
            handler = self._handlers.get(type(message))
            if handler is None:
                # A well-formed message of a kind not expected on this key: count it too.
                self.decoder._drop("unexpected", item.key, type(message).__name__)
                return
            self._guard(handler, message, item.key)
        else:
            self._guard(item)

    def _guard(self, fn: Callable[..., None], *args: Any) -> None:
        # One bad message or bug in a handler must not bring the process down.
        try:
            fn(*args)
        except Exception:
            self.log.exception("%s failed", getattr(fn, "__name__", "handler"))

    def _heartbeat(self, now: float) -> None:
        self.publish(
            self.keys.heartbeat(self.id),
            messages.Heartbeat(
                process=self.id,
                process_kind=self.kind,
                pid=os.getpid(),
                uptime=now - self.started,
                received=self.decoder.received,
                dropped=self.decoder.dropped_total,
                published=self.published,
                status=self.status(),
                degraded=self.degraded(),
            ),
        )

    def shutdown(self) -> None:
        self._guard(self.on_shutdown)
        for handle in reversed(self._declared):
            handle.undeclare()
        self._declared.clear()
        self.log.info("%s down", self.name)


def install_signal_handlers(process: Process) -> None:
    """SIGINT and SIGTERM end ``run`` cleanly (then ``shutdown`` and close follow)."""

    def handler(signum: int, _frame: object) -> None:
        lifeline.hard_exit_if_orphaned()  # the kernel's SIGTERM after a SIGKILLed launcher
        process.stop(wake=False)  # never the inbox's lock: see ``Process.stop``

    signal.signal(signal.SIGINT, handler)
    signal.signal(signal.SIGTERM, handler)


def serve(process: Process) -> int:
    """setup → run → shutdown, with signals wired; the caller owns and closes the bus."""
    install_signal_handlers(process)
    process.setup()
    try:
        process.run()
    finally:
        process.shutdown()
    return process.exit_code


def configure_logging(level: str = "INFO") -> None:
    """Log lines on stderr; the launcher prefixes them with ``[process id]``.

    A process whose output the launcher passes through unprefixed (the supervisor, which
    prefixes its own children) gets its prefix from ``MRTA_LOG_PREFIX``.
    """
    prefix = os.environ.get("MRTA_LOG_PREFIX")
    head = f"[{prefix}] " if prefix else ""
    logging.basicConfig(level=level, format=f"{head}%(levelname)s %(name)s: %(message)s", force=True)
    logbound.install()  # no line is unbounded, whatever the bus sent
