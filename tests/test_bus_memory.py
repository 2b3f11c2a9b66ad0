"""The in-memory bus: the same contract as Zenoh, usable without a router."""

from __future__ import annotations

import threading

import pytest

from mrta.core.errors import BusError
from mrta.runtime.bus import MemoryBus, MemoryHub
from mrta.runtime.keys import Keys, matches


def test_key_expression_matching():
    assert matches("mrta/s/resource/*", "mrta/s/resource/p1")
    assert not matches("mrta/s/resource/*", "mrta/s/resource/p1/extra")
    assert matches("mrta/s/**", "mrta/s/resource/p1")
    assert matches("mrta/**/p1", "mrta/s/resource/p1")
    assert not matches("mrta/s/task/*", "mrta/s/task/t1/failed")


def test_publish_reaches_matching_subscribers_on_another_thread():
    hub = MemoryHub()
    a, b = MemoryBus(hub), MemoryBus(hub)
    got: list[tuple[str, bytes, str]] = []
    b.subscribe("mrta/s/resource/*", lambda s: got.append((s.key, s.payload, threading.current_thread().name)))
    b.subscribe("mrta/s/violation/*", lambda s: got.append(("wrong", b"", "")))
    a.publish("mrta/s/resource/p1", b"x")
    hub.flush()
    assert got == [("mrta/s/resource/p1", b"x", "memory-bus")]


def test_query_collects_replies_from_queryables():
    hub = MemoryHub()
    a, b = MemoryBus(hub), MemoryBus(hub)
    b.queryable("mrta/s/task/*", lambda sel: [("mrta/s/task/t1", b"one"), ("mrta/s/task/t2", b"two")])
    replies = a.query("mrta/s/task/*")
    assert sorted(r.payload for r in replies) == [b"one", b"two"]


def test_liveliness_history_and_token_loss():
    hub = MemoryHub()
    a, b = MemoryBus(hub), MemoryBus(hub)
    keys = Keys("s")
    token = a.declare_token(keys.alive("monitor"))
    events: list[tuple[str, bool]] = []
    b.subscribe_liveliness(keys.alive(), lambda k, alive: events.append((k, alive)), history=True)
    hub.flush()
    assert events == [("mrta/s/alive/monitor", True)]
    token.undeclare()
    hub.flush()
    assert events[-1] == ("mrta/s/alive/monitor", False)


def test_close_drops_subscriptions_and_tokens_and_refuses_use():
    hub = MemoryHub()
    a, b = MemoryBus(hub), MemoryBus(hub)
    events: list[bool] = []
    got: list[bytes] = []
    b.subscribe_liveliness("mrta/s/alive/*", lambda _k, alive: events.append(alive))
    a.declare_token("mrta/s/alive/x")
    a.subscribe("k", lambda s: got.append(s.payload))
    a.close()
    a.close()  # idempotent
    b.publish("k", b"late")
    hub.flush()
    assert got == [] and events == [True, False]
    with pytest.raises(BusError):
        a.publish("k", b"x")


def test_a_failing_callback_does_not_stop_deliveries():
    hub = MemoryHub()
    bus = MemoryBus(hub)
    got: list[bytes] = []

    def bad(_sample: object) -> None:
        raise RuntimeError("boom")

    bus.subscribe("k", bad)
    bus.subscribe("k", lambda s: got.append(s.payload))
    bus.publish("k", b"1")
    bus.publish("k", b"2")
    hub.flush()
    assert got == [b"1", b"2"]
