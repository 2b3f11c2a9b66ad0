"""The bus over Eclipse Zenoh 1.x: one client session connected to the site's router.

Zenoh pitfalls handled here, once, so no process has to remember them:

* ``zenoh.open`` returns before any link exists; ``ZenohBus.open`` retries until the
  router is reachable and then waits until the session lists it (``routers_zid``); if it
  never is, ``BusUnavailable`` after a bounded wait.
* Callbacks run on Zenoh's threads; this module only hands the sample to the callback,
  which in mrta processes just enqueues it.
* Sessions do not survive ``fork``: open them in the process that uses them (the
  launcher starts children with ``subprocess``, never ``multiprocessing``'s fork).
* Exit can hang on open queries or sessions: ``query`` drains its reply channel with
  a timeout, and ``close`` undeclares everything and closes the session explicitly.

Nothing that matters is lost (``mrta.runtime.bus.qos`` says which keys matter): each
such key is published through one ``zenoh.ext`` advanced publisher, reused for every
``publish`` on that key, that caches its last samples, numbers them and sends a
heartbeat with the last number; subscriptions are advanced subscribers that ask the
publishers' caches for the recent past when declared (history) and recover any gap the
sequence numbers or a heartbeat reveal (recovery). A client whose router went away (restart, dropped link, or
this process frozen past the lease) reconnects by itself and redeclares everything; the
caches on both sides then fill the hole. Publishing while no router is linked is not an
error — the sample waits in the cache — but ``close`` of such a sender waits (bounded)
for the router to come back and raises ``BusUnavailable`` if it does not.
"""

from __future__ import annotations

import contextlib
import logging
import threading
import time
from collections import OrderedDict
from collections.abc import Sequence
from typing import Any

from mrta.core.errors import BusError
from mrta.runtime.bus import config as zconfig
from mrta.runtime.bus.base import (
    Bus,
    BusUnavailable,
    Handle,
    LivelinessCallback,
    QueryHandler,
    Sample,
    SampleCallback,
)
from mrta.runtime.bus.qos import QoS, qos_for, recovered_pattern

log = logging.getLogger("mrta.bus")

# Period of the advanced publishers' sequence heartbeat: a subscriber that lost a key's
# last sample learns of it (and fetches it from the cache) within about this long.
HEARTBEAT = 0.5
# One advanced publisher per key, the least recently used ones undeclared beyond this
# (keys outside mrta's layout can be many; mrta's own are per region, see ``mrta.runtime.keys``).
MAX_PUBLISHERS = 512
# How long ``close`` waits for the router to return when samples were published without it.
LINGER = 10.0
# After the link is back, time for subscribers to notice this publisher and query its cache.
SETTLE = 3 * HEARTBEAT


class _ZenohHandle(Handle):
    def __init__(self, *objs: Any) -> None:
        self._objs: tuple[Any, ...] = objs
        self._lock = threading.Lock()

    def undeclare(self) -> None:
        with self._lock:
            objs, self._objs = self._objs, ()
        for obj in reversed(objs):
            # Already gone with its session: nothing left to undeclare.
            with contextlib.suppress(Exception):
                obj.undeclare()


class ZenohBus(Bus):
    def __init__(self, session: Any, endpoints: Sequence[str] = ()) -> None:
        self.session = session
        self.endpoints = list(endpoints)
        self._handles: list[_ZenohHandle] = []
        self._lock = threading.Lock()
        self._closed = False
        # key -> (publisher, its QoS, last publication): one publisher reused per key.
        self._publishers: OrderedDict[str, tuple[Any, QoS, float]] = OrderedDict()
        self._flushed_at = 0.0
        self._pub_lock = threading.Lock()
        # Keys published while no router was linked: ``flush`` makes sure they got out.
        self._unsent: set[str] = set()
        # The user name this session authenticated with (None: no credentials): the ACL lets
        # it put readings and heartbeats only under this name (``mrta.runtime.keys``).
        self.identity: str | None = None
        self.missed = 0  # samples reported lost for good by sample-miss detection
        self.link_losses = 0
        self._linked = threading.Event()
        self._routers: set[str] = set()
        self._events: Any = None
        try:
            self._events = session.info.declare_transport_events_listener(self._on_transport, history=True)
        except Exception:  # an older Zenoh without transport events: fall back to polling routers_zid
            log.debug("no transport events listener", exc_info=True)
        if self.session.info.routers_zid():
            self._linked.set()

    # --- opening -----------------------------------------------------------------
    @classmethod
    def open(
        cls,
        connect: Sequence[str] | None = None,
        *,
        timeout: float = 15.0,
        config_file: str | None = None,
    ) -> ZenohBus:
        """A client session linked to a router on ``connect`` (default ``MRTA_CONNECT`` or loopback 7447).

        Retries while the router is not up yet (a launcher starts everything at once) and
        returns only once the link exists, so the first publication is not lost; raises
        ``BusUnavailable`` when no router answers within ``timeout`` seconds.
        """
        import zenoh

        endpoints = list(connect) if connect else zconfig.default_connect()
        settings = zconfig.client_settings(endpoints)
        deadline = time.monotonic() + timeout
        last: Exception | None = None
        while time.monotonic() < deadline:
            config = zconfig.build(settings, config_file)
            try:
                session = zenoh.open(config)
            except zenoh.ZError as exc:
                last = exc
                time.sleep(0.1)
                continue
            bus = cls(session, endpoints)
            bus.identity = zconfig.user_of(config)
            if bus.wait_for_router(max(0.0, deadline - time.monotonic())):
                return bus
            bus.close()
        # Zenoh's own error names its source file; the log has it, the message does not.
        log.debug("last Zenoh error: %s", last)
        hint = "" if zconfig.client_auth() else "; if the router requires credentials, set MRTA_CREDENTIALS=FILE"
        raise BusUnavailable(
            f"no Zenoh router reachable at {', '.join(endpoints)} within {timeout:g} s; "
            f"start the site (mrta run / mrta launch / mrta router) or pass --connect{hint}"
        )

    def wait_for_router(self, timeout: float) -> bool:
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            if self.session.info.routers_zid():
                self._linked.set()
                return True
            time.sleep(0.02)
        return False

    @property
    def linked(self) -> bool:
        """Is a router linked now? (False while it restarts or after a dropped link.)"""
        return self._linked.is_set()

    def _on_transport(self, event: Any) -> None:
        # On a Zenoh thread: bookkeeping and a log line, nothing else.
        import zenoh

        if str(event.transport.whatami).lower().find("router") < 0:
            return
        zid = str(event.transport.zid)
        if event.kind == zenoh.SampleKind.PUT:
            back = not self._linked.is_set() and self.link_losses > 0
            self._routers.add(zid)
            self._linked.set()
            if back:
                log.info("router link back; recovering what was missed from the publishers' caches")
        else:
            self._routers.discard(zid)
            if not self._routers and not self._closed:
                self._linked.clear()
                self.link_losses += 1
                # Said only if the link stays down a moment: a site shutting down stops its
                # router while the last processes close, which is no news.
                timer = threading.Timer(1.0, self._still_unlinked)
                timer.daemon = True
                timer.start()

    def _still_unlinked(self) -> None:
        if not self._linked.is_set() and not self._closed:
            log.warning("lost the router link (%s); reconnecting", ", ".join(self.endpoints) or "router")

    # --- the interface -----------------------------------------------------------
    def _keep(self, *objs: Any) -> Handle:
        handle = _ZenohHandle(*objs)
        with self._lock:
            if self._closed:
                handle.undeclare()
                raise BusError("the bus is closed")
            self._handles.append(handle)
        return handle

    def _publisher(self, key: str, qos: QoS) -> Any:
        now = time.monotonic()
        with self._pub_lock:
            entry = self._publishers.get(key)
            if entry is not None:
                self._publishers[key] = (entry[0], qos, now)
                self._publishers.move_to_end(key)
                return entry[0]
            pub = self._declare_publisher(key, qos)
            self._publishers[key] = (pub, qos, now)
            old = self._publishers.popitem(last=False)[1][0] if len(self._publishers) > MAX_PUBLISHERS else None
        if old is not None:
            with contextlib.suppress(Exception):
                old.undeclare()
        return pub

    def _declare_publisher(self, key: str, qos: QoS) -> Any:
        import zenoh
        import zenoh.ext as zext

        congestion = zenoh.CongestionControl.BLOCK if qos.block else zenoh.CongestionControl.DROP
        priority = getattr(zenoh.Priority, qos.priority)
        if not qos.recovered:
            return self.session.declare_publisher(key, congestion_control=congestion, priority=priority)
        return zext.declare_advanced_publisher(
            self.session,
            key,
            congestion_control=congestion,
            priority=priority,
            express=qos.express,
            cache=zext.CacheConfig(
                qos.cache,
                # Replies from the cache (a recovery) get the same treatment as the original.
                replies_config=zext.RepliesConfig(congestion_control=congestion, priority=priority),
            ),
            sample_miss_detection=zext.MissDetectionConfig(heartbeat=HEARTBEAT, sporadic_heartbeat=None),
            # No liveliness token per publisher: subscribers do not detect late publishers
            # (see ``subscribe``), and a token is one more declaration on every new key.
            publisher_detection=False,
        )

    def publish(self, key: str, payload: bytes) -> None:
        if self._closed:
            raise BusError("the bus is closed")
        qos = qos_for(key)
        pub = self._publisher(key, qos)
        if qos.recovered and not self._linked.is_set():
            self._unsent.add(key)
        pub.put(payload)

    def subscribe(self, key_expr: str, callback: SampleCallback, *, history: bool | None = None) -> Handle:
        def on_sample(sample: Any) -> None:
            callback(Sample(str(sample.key_expr), sample.payload.to_bytes()))

        if not (recovered_pattern(key_expr) if history is None else history):
            return self._keep(self.session.declare_subscriber(key_expr, on_sample))
        import zenoh.ext as zext

        sub = zext.declare_advanced_subscriber(
            self.session,
            key_expr,
            on_sample,
            # The cache of every publisher alive now. Publishers that appear later need no
            # history query (late-publisher detection put one on the critical path of every
            # new key, +2-3 ms on `mrta bench latency`): whatever of theirs we miss, their
            # heartbeat reveals and recovery fetches.
            history=zext.HistoryConfig(detect_late_publishers=False),
            # Gaps in a publisher's sequence (and a lost last sample, via its heartbeat)
            # are fetched from its cache.
            recovery=zext.RecoveryConfig(periodic_queries=None, heartbeat=True),
        )

        def on_miss(miss: Any) -> None:
            # Gone for good (older than the publisher's cache): say so, once per gap.
            self.missed += miss.nb
            log.warning("%d sample(s) on %s lost beyond recovery (publisher cache exceeded)", miss.nb, key_expr)

        listener = sub.sample_miss_listener(on_miss)
        return self._keep(sub, listener)

    def queryable(self, key_expr: str, handler: QueryHandler) -> Handle:
        def on_query(query: Any) -> None:
            try:
                for key, payload in handler(str(query.selector.key_expr)):
                    query.reply(key, payload)
            except Exception:
                log.exception("queryable %s failed", key_expr)
            finally:
                # Dropping the query finalises it; do it now rather than at garbage collection.
                query.drop()

        return self._keep(self.session.declare_queryable(key_expr, on_query))

    def query(self, selector: str, timeout: float = 1.0) -> list[Sample]:
        replies: list[Sample] = []
        # Iterating ends when the query is finalised (every replier done or timeout).
        for reply in self.session.get(selector, timeout=timeout):
            if reply.ok is not None:
                replies.append(Sample(str(reply.ok.key_expr), reply.ok.payload.to_bytes()))
        return replies

    def declare_token(self, key: str) -> Handle:
        return self._keep(self.session.liveliness().declare_token(key))

    def subscribe_liveliness(self, key_expr: str, callback: LivelinessCallback, history: bool = True) -> Handle:
        import zenoh

        def on_sample(sample: Any) -> None:
            callback(str(sample.key_expr), sample.kind == zenoh.SampleKind.PUT)

        return self._keep(self.session.liveliness().declare_subscriber(key_expr, on_sample, history=history))

    def flush(self, timeout: float = LINGER) -> None:
        """Make sure what this bus published got to a subscriber, or raise ``BusUnavailable``.

        For a short-lived sender (a sensor, ``mrta publish``) before it closes: for each key
        it published on since the last flush, waits (at most ``timeout`` in all) for the
        router link and for a subscriber on the key, and if it had to wait, long enough for
        the subscriber to fetch the samples from this publisher's cache.
        """
        with self._pub_lock:
            keys = {k for k, (_, qos, t) in self._publishers.items() if qos.recovered and t >= self._flushed_at}
        self._flushed_at = time.monotonic()
        self._deliver(keys | self._unsent, timeout)

    def _deliver(self, keys: set[str], timeout: float) -> None:
        if not keys:
            return
        deadline = time.monotonic() + timeout
        waited = bool(self._unsent)
        if not self._linked.wait(timeout) and not self.wait_for_router(0.05):
            raise BusUnavailable(
                f"{len(keys)} key(s) published while no router was reachable at "
                f"{', '.join(self.endpoints) or 'the site'}; not delivered within {timeout:g} s"
            )
        self._unsent = set()
        lonely = []
        for key in sorted(keys):
            probe = self.session.declare_publisher(key)
            try:
                while not probe.matching_status and time.monotonic() < deadline:
                    waited = True
                    time.sleep(0.05)
                if not probe.matching_status:
                    lonely.append(key)
            finally:
                probe.undeclare()
        if lonely:
            raise BusUnavailable(f"no subscriber on {', '.join(lonely)} within {timeout:g} s; not delivered")
        if waited:
            time.sleep(SETTLE)

    def close(self) -> None:
        with self._lock:
            if self._closed:
                return
        if self._unsent:
            # A process stopping during an outage: give the router a moment, then let go.
            try:
                self._deliver(set(self._unsent), 2.0)
            except BusUnavailable as exc:
                log.warning("%s", exc)
        with self._lock:
            if self._closed:
                return
            self._closed = True
            handles, self._handles = self._handles, []
        with self._pub_lock:
            publishers = [pub for pub, _, _ in self._publishers.values()]
            self._publishers.clear()
        for handle in reversed(handles):
            handle.undeclare()
        for pub in publishers:
            with contextlib.suppress(Exception):
                pub.undeclare()
        if self._events is not None:
            with contextlib.suppress(Exception):
                self._events.undeclare()
        try:
            self.session.close()
        except Exception:
            log.debug("closing the Zenoh session failed", exc_info=True)


class Router:
    """The site's router session (``mode: "router"``), listening on loopback by default."""

    def __init__(
        self, listen: Sequence[str] | None, connect: Sequence[str] | None = (), config_file: str | None = None
    ) -> None:
        import zenoh

        # ``listen=None``: the config file's own endpoints stand (multi-host deployments).
        config = zconfig.build(zconfig.router_settings(listen, connect), config_file)
        self.listen = zconfig.listen_endpoints(config) if listen is None else list(listen)
        try:
            self.session = zenoh.open(config)
        except zenoh.ZError as exc:
            raise BusError(f"cannot open a Zenoh router on {', '.join(self.listen)}: {exc}") from None

    def close(self) -> None:
        try:
            self.session.close()
        except Exception:
            log.debug("closing the router failed", exc_info=True)

    def __enter__(self) -> Router:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()
