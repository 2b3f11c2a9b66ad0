"""The bus interface every process talks to, whatever carries the bytes.

This is the transport seam (as httpx's ``BaseTransport``): ``ZenohBus`` carries messages
between OS processes through a Zenoh router, ``MemoryBus`` carries them inside one
Python process for unit tests. Both give the same guarantees the processes rely on:

* callbacks run on the bus's own thread, never the caller's: they must return quickly
  and must not call back into the bus (hand the work to your own queue);
* payloads are opaque ``bytes``; ``mrta.runtime.messages`` encodes and decodes them;
* ``close()`` is idempotent and releases every subscription, token and queryable;
* nothing that matters is lost: a key's last samples are kept by its publisher, a
  subscriber that missed some (a router restart, a dropped link, a frozen process,
  congestion) gets them again, and a new subscriber gets the recent history of every
  live publisher (see ``mrta.runtime.bus.qos``). The price is that a handler may see a
  message twice or late: every handler must be idempotent.
"""

from __future__ import annotations

import abc
from collections.abc import Callable
from dataclasses import dataclass

from mrta.core.errors import BusError


class BusUnavailable(BusError):
    """No router could be reached within a bounded wait, or messages could not be delivered.

    Raised by ``open`` when the router is not reachable, and by ``close``/``flush`` of a
    sender whose messages, published while the router was away, never got out.
    """


@dataclass(frozen=True)
class Sample:
    """One received publication: the concrete key and its payload."""

    key: str
    payload: bytes


# A queryable answers a query with (key, payload) replies built from data it already holds.
QueryHandler = Callable[[str], list[tuple[str, bytes]]]
SampleCallback = Callable[[Sample], None]
# Liveliness: (token key, alive?) — True when a token appears, False when it goes away.
LivelinessCallback = Callable[[str, bool], None]


class Handle(abc.ABC):
    """Something declared on the bus: a subscription, a queryable, a liveliness token."""

    @abc.abstractmethod
    def undeclare(self) -> None: ...


class Bus(abc.ABC):
    """Publish/subscribe, query/queryable and liveliness over key expressions."""

    @abc.abstractmethod
    def publish(self, key: str, payload: bytes) -> None:
        """Send ``payload`` to every subscriber whose key expression matches ``key``."""

    @abc.abstractmethod
    def subscribe(self, key_expr: str, callback: SampleCallback, *, history: bool | None = None) -> Handle:
        """Call ``callback(sample)`` (on the bus thread) for each matching publication.

        With ``history`` (the default for every key but heartbeats and health) the
        subscriber first receives the samples its live publishers still cache, and it
        recovers samples it missed; ``history=False`` opts out (high-rate keys).
        """

    @abc.abstractmethod
    def queryable(self, key_expr: str, handler: QueryHandler) -> Handle:
        """Answer queries on ``key_expr``; ``handler(selector)`` runs on the bus thread and must not block."""

    @abc.abstractmethod
    def query(self, selector: str, timeout: float = 1.0) -> list[Sample]:
        """Ask every matching queryable and collect the replies (empty when nobody answers)."""

    @abc.abstractmethod
    def declare_token(self, key: str) -> Handle:
        """Declare a liveliness token that lives until undeclared or the bus closes."""

    @abc.abstractmethod
    def subscribe_liveliness(self, key_expr: str, callback: LivelinessCallback, history: bool = True) -> Handle:
        """Follow tokens matching ``key_expr``; with ``history`` the tokens alive now are reported first."""

    def flush(self, timeout: float = 5.0) -> None:
        """Return once what was published has left for the router; ``BusUnavailable`` if it cannot."""
        return None  # a bus that never holds samples back has nothing to flush

    @abc.abstractmethod
    def close(self) -> None:
        """Undeclare everything and release the transport; safe to call twice."""

    def __enter__(self) -> Bus:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()
