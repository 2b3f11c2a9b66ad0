"""The Zenoh bus over a real loopback router in this process (sessions opened here, closed here)."""

from __future__ import annotations

import json
import queue
import threading
import time

import pytest

from mrta.core.errors import BusError
from mrta.runtime.bus import config as zconfig

pytestmark = pytest.mark.integration


@pytest.fixture
def site():
    from mrta.runtime.bus.zenoh_bus import Router, ZenohBus

    endpoint = zconfig.loopback_endpoint()
    router = Router([endpoint])
    buses = []
    try:
        buses.append(ZenohBus.open([endpoint], timeout=10))
        buses.append(ZenohBus.open([endpoint], timeout=10))
        yield buses
    finally:
        for bus in buses:
            bus.close()
        router.close()


def _wait(q: queue.Queue, timeout: float = 5.0):
    return q.get(timeout=timeout)


def test_default_configs_are_loopback_without_multicast():
    client = zconfig.build(zconfig.client_settings(["tcp/127.0.0.1:7447"]))
    router = zconfig.build(zconfig.router_settings(["tcp/127.0.0.1:7447"]))
    for config, mode in ((client, "client"), (router, "router")):
        assert json.loads(config.get_json("mode")) == mode
        assert json.loads(config.get_json("scouting/multicast/enabled")) is False
        assert json.loads(config.get_json("scouting/gossip/multihop")) is False
    assert json.loads(client.get_json("listen/endpoints")) == []
    assert json.loads(router.get_json("listen/endpoints")) == ["tcp/127.0.0.1:7447"]


def test_publish_subscribe_callback_runs_on_a_zenoh_thread(site):
    a, b = site
    got: queue.Queue = queue.Queue()
    b.subscribe(
        "mrta/t/resource/*",
        lambda s: got.put((s.key, s.payload, threading.current_thread() is threading.main_thread())),
    )
    # A subscription reaches the router asynchronously: publish until it is delivered.
    deadline = time.monotonic() + 5
    while got.empty() and time.monotonic() < deadline:
        a.publish("mrta/t/resource/p1", b"hello")
        time.sleep(0.05)
    key, payload, on_main = _wait(got)
    assert (key, payload, on_main) == ("mrta/t/resource/p1", b"hello", False)


def test_query_and_queryable(site):
    a, b = site
    b.queryable("mrta/t/task/*", lambda sel: [("mrta/t/task/t1", b"open")])
    deadline = time.monotonic() + 5
    replies = []
    while not replies and time.monotonic() < deadline:
        replies = a.query("mrta/t/task/*", timeout=1.0)
    assert [(r.key, r.payload) for r in replies] == [("mrta/t/task/t1", b"open")]


def test_liveliness_with_history_sees_existing_and_lost_tokens(site):
    a, b = site
    token = a.declare_token("mrta/t/alive/monitor")
    # Wait until b's session can see the token (a liveliness query), so that it exists there
    # before any subscriber below is declared.
    deadline = time.monotonic() + 10.0
    while not [r for r in b.session.liveliness().get("mrta/t/alive/*", timeout=1.0) if r.ok is not None]:
        assert time.monotonic() < deadline, "the token never reached the other session"
        time.sleep(0.05)
    with_history: queue.Queue = queue.Queue()
    without_history: queue.Queue = queue.Queue()
    b.subscribe_liveliness("mrta/t/alive/*", lambda k, alive: with_history.put((k, alive)), history=True)
    b.subscribe_liveliness("mrta/t/alive/*", lambda k, alive: without_history.put((k, alive)), history=False)
    # The token was declared before both: only history can report it.
    assert _wait(with_history) == ("mrta/t/alive/monitor", True)
    token.undeclare()
    assert _wait(with_history) == ("mrta/t/alive/monitor", False)
    assert _wait(without_history) == ("mrta/t/alive/monitor", False)  # it hears only the live loss
    assert without_history.empty()


def test_open_without_router_fails_with_bus_error():
    from mrta.runtime.bus.zenoh_bus import ZenohBus

    with pytest.raises(BusError, match="no Zenoh router reachable"):
        ZenohBus.open([zconfig.loopback_endpoint()], timeout=0.5)
