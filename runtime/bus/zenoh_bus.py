"""The bus over Eclipse Zenoh 1.x: one client session connected to the site's router.

Zenoh pitfalls handled here, once, so no process has to remember them:

* ``zenoh.open`` returns before any link exists; ``ZenohBus.open`` retries until the
  router is reachable and then waits until the session lists it (``routers_zid``).
* Callbacks run on Zenoh's threads; this module only hands the sample to the callback,
  which in mrta processes just enqueues it.
* Sessions do not survive ``fork``: open them in the process that uses them (the
  launcher starts children with ``subprocess``, never ``multiprocessing``'s fork).
* Exit can hang on open queries or sessions: ``query`` drains its reply channel with
  a timeout, and ``close`` undeclares everything and closes the session explicitly.
"""

from __future__ import annotations

import contextlib
import logging
import threading
import time
from collections.abc import Sequence
from typing import Any

from mrta.core.errors import BusError
from mrta.runtime.bus import config as zconfig
from mrta.runtime.bus.base import Bus, Handle, LivelinessCallback, QueryHandler, Sample, SampleCallback

log = logging.getLogger("mrta.bus")


class _ZenohHandle(Handle):
    def __init__(self, obj: Any) -> None:
        self._obj: Any = obj
        self._lock = threading.Lock()

    def undeclare(self) -> None:
        with self._lock:
            obj, self._obj = self._obj, None
        if obj is not None:
            # Already gone with its session: nothing left to undeclare.
            with contextlib.suppress(Exception):
                obj.undeclare()


class ZenohBus(Bus):
    def __init__(self, session: Any) -> None:
        self.session = session
        self._handles: list[_ZenohHandle] = []
        self._lock = threading.Lock()
        self._closed = False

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
        returns only once the link exists, so the first publication is not lost.
        """
        import zenoh

        endpoints = list(connect) if connect else zconfig.default_connect()
        settings = zconfig.client_settings(endpoints)
        deadline = time.monotonic() + timeout
        last: Exception | None = None
        while time.monotonic() < deadline:
            try:
                session = zenoh.open(zconfig.build(settings, config_file))
            except zenoh.ZError as exc:
                last = exc
                time.sleep(0.1)
                continue
            bus = cls(session)
            if bus.wait_for_router(max(0.0, deadline - time.monotonic())):
                return bus
            bus.close()
        hint = "" if zconfig.client_auth() else "; if the router requires credentials, set MRTA_CREDENTIALS=FILE"
        raise BusError(f"no Zenoh router reachable at {', '.join(endpoints)} within {timeout:g} s ({last}){hint}")

    def wait_for_router(self, timeout: float) -> bool:
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            if self.session.info.routers_zid():
                return True
            time.sleep(0.02)
        return False

    # --- the interface -----------------------------------------------------------
    def _keep(self, obj: Any) -> Handle:
        handle = _ZenohHandle(obj)
        with self._lock:
            if self._closed:
                handle.undeclare()
                raise BusError("the bus is closed")
            self._handles.append(handle)
        return handle

    def publish(self, key: str, payload: bytes) -> None:
        if self._closed:
            raise BusError("the bus is closed")
        self.session.put(key, payload)

    def subscribe(self, key_expr: str, callback: SampleCallback) -> Handle:
        def on_sample(sample: Any) -> None:
            callback(Sample(str(sample.key_expr), sample.payload.to_bytes()))

        return self._keep(self.session.declare_subscriber(key_expr, on_sample))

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
        handler = self.session.get(selector, timeout=timeout)
        try:
            for reply in handler:
                if reply.ok is not None:
                    replies.append(Sample(str(reply.ok.key_expr), reply.ok.payload.to_bytes()))
        finally:
            # Iterating ends when the query is finalised (every replier done or timeout).
            pass
        return replies

    def declare_token(self, key: str) -> Handle:
        return self._keep(self.session.liveliness().declare_token(key))

    def subscribe_liveliness(self, key_expr: str, callback: LivelinessCallback, history: bool = True) -> Handle:
        import zenoh

        def on_sample(sample: Any) -> None:
            callback(str(sample.key_expr), sample.kind == zenoh.SampleKind.PUT)

        return self._keep(self.session.liveliness().declare_subscriber(key_expr, on_sample, history=history))

    def close(self) -> None:
        with self._lock:
            if self._closed:
                return
            self._closed = True
            handles, self._handles = self._handles, []
        for handle in reversed(handles):
            handle.undeclare()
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
