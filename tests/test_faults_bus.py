"""Nothing that matters is lost at the bus layer: router restarts, frozen processes, late joiners.

The router is its own OS process (``mrta router``) so that it can be SIGKILLed and
started again on the same port, as the launcher does; the frozen subscriber is a child
process that is SIGSTOPped past the session lease.
"""

from __future__ import annotations

import os
import queue
import signal
import subprocess
import sys
import time
from collections.abc import Iterator

import pytest

from mrta.runtime.bus import MemoryBus, MemoryHub
from mrta.runtime.bus import config as zconfig
from mrta.runtime.bus.base import BusUnavailable

pytestmark = pytest.mark.integration


class RouterProcess:
    def __init__(self) -> None:
        self.endpoint = zconfig.loopback_endpoint()
        self.popen: subprocess.Popen[bytes] | None = None
        self.start()

    def start(self) -> None:
        from mrta.runtime.launcher import wait_for_port

        self.popen = subprocess.Popen(
            [sys.executable, "-m", "mrta.runtime", "router", "--listen", self.endpoint],
            stdout=subprocess.DEVNULL,
            stderr=subprocess.DEVNULL,
        )
        wait_for_port(self.endpoint, timeout=15)

    def kill(self) -> None:
        assert self.popen is not None
        self.popen.kill()
        self.popen.wait()


@pytest.fixture
def router() -> Iterator[RouterProcess]:
    r = RouterProcess()
    try:
        yield r
    finally:
        r.kill()


def _until(cond, timeout: float = 15.0) -> bool:
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if cond():
            return True
        time.sleep(0.05)
    return cond()


def _collect(bus, key_expr: str, **kw) -> list[tuple[str, bytes]]:
    got: list[tuple[str, bytes]] = []
    bus.subscribe(key_expr, lambda s: got.append((s.key, s.payload)), **kw)
    return got


def _publish_until_heard(bus, key: str, payload: bytes, got: list) -> None:
    # A new subscription reaches the router asynchronously; the publisher's cache and the
    # subscriber's history make a single publication enough once both are declared.
    bus.publish(key, payload)
    assert _until(lambda: (key, payload) in got), got


def test_what_is_published_while_the_router_restarts_arrives_once(router: RouterProcess) -> None:
    from mrta.runtime.bus.zenoh_bus import ZenohBus

    with ZenohBus.open([router.endpoint]) as a, ZenohBus.open([router.endpoint]) as b:
        got = _collect(b, "mrta/t/plan/*")
        time.sleep(0.3)
        _publish_until_heard(a, "mrta/t/plan/t1", b"before", got)
        router.kill()
        assert _until(lambda: not a.linked and not b.linked), "the clients did not notice the router was gone"
        a.publish("mrta/t/plan/t1", b"during")  # a key already published on
        a.publish("mrta/t/plan/t2", b"new key")  # a publisher declared while the router is down
        router.start()
        assert _until(lambda: len(got) >= 3, 20.0), got
        time.sleep(1.0)  # heartbeats and history must not bring anything twice
        assert sorted(got) == sorted(
            [("mrta/t/plan/t1", b"before"), ("mrta/t/plan/t1", b"during"), ("mrta/t/plan/t2", b"new key")]
        )
        assert a.link_losses >= 1 and b.link_losses >= 1


def test_a_late_subscriber_gets_the_publishers_cache_unless_it_opts_out(router: RouterProcess) -> None:
    from mrta.runtime.bus.zenoh_bus import ZenohBus

    with ZenohBus.open([router.endpoint]) as a, ZenohBus.open([router.endpoint]) as b:
        a.publish("mrta/t/task/x", b"open task")
        a.publish("mrta/t/heartbeat/a", b"periodic, not cached")
        time.sleep(0.3)
        history = _collect(b, "mrta/t/task/*")
        none = _collect(b, "mrta/t/task/*", history=False)
        beats = _collect(b, "mrta/t/heartbeat/*")
        assert _until(lambda: history == [("mrta/t/task/x", b"open task")], 10.0), history
        time.sleep(0.5)
        assert none == [] and beats == []


def test_a_frozen_subscriber_gets_what_was_published_while_it_was_stopped(router: RouterProcess) -> None:
    from mrta.runtime.bus.zenoh_bus import ZenohBus

    script = (
        "import sys, time\n"
        "from mrta.runtime.bus.zenoh_bus import ZenohBus\n"
        "bus = ZenohBus.open([sys.argv[1]])\n"
        "bus.subscribe('mrta/t/progress/*', lambda s: print(s.payload.decode(), flush=True))\n"
        "print('ready', flush=True)\n"
        "time.sleep(120)\n"
    )
    child = subprocess.Popen(
        [sys.executable, "-c", script, router.endpoint], stdout=subprocess.PIPE, text=True, stderr=subprocess.DEVNULL
    )
    lines: queue.Queue[str] = queue.Queue()

    def read() -> None:
        assert child.stdout is not None
        for line in child.stdout:
            lines.put(line.strip())

    import threading

    threading.Thread(target=read, daemon=True).start()
    try:
        assert lines.get(timeout=20) == "ready"
        with ZenohBus.open([router.endpoint]) as a:
            time.sleep(0.5)
            a.publish("mrta/t/progress/t1", b"0")
            assert lines.get(timeout=10) == "0"
            os.kill(child.pid, signal.SIGSTOP)
            # Frozen past the lease: the router drops its session, publications go on.
            for i in range(1, 4):
                a.publish("mrta/t/progress/t1", str(i).encode())
                time.sleep(zconfig.LEASE_MS / 1000 / 2)
            os.kill(child.pid, signal.SIGCONT)
            heard = [lines.get(timeout=20) for _ in range(3)]
            assert heard == ["1", "2", "3"]
    finally:
        child.kill()
        child.wait()


def test_a_sender_is_told_when_its_messages_cannot_get_out(router: RouterProcess) -> None:
    from mrta.runtime.bus.zenoh_bus import ZenohBus

    bus = ZenohBus.open([router.endpoint])
    try:
        router.kill()
        assert _until(lambda: not bus.linked)
        bus.publish("mrta/t/resource/p1", b"reading")
        with pytest.raises(BusUnavailable, match="not delivered"):
            bus.flush(1.0)
    finally:
        bus.close()
    router.start()  # for the fixture's kill


def test_open_without_a_router_raises_bus_unavailable() -> None:
    from mrta.runtime.bus.zenoh_bus import ZenohBus

    with pytest.raises(BusUnavailable, match="no Zenoh router reachable"):
        ZenohBus.open([zconfig.loopback_endpoint()], timeout=0.5)


def test_the_memory_bus_keeps_the_same_history_semantics() -> None:
    hub = MemoryHub()
    a, b = MemoryBus(hub), MemoryBus(hub)
    a.publish("mrta/t/task/x", b"open task")
    a.publish("mrta/t/heartbeat/a", b"beat")
    history = _collect(b, "mrta/t/task/*")
    none = _collect(b, "mrta/t/task/*", history=False)
    beats = _collect(b, "mrta/t/heartbeat/*")
    hub.flush()
    assert history == [("mrta/t/task/x", b"open task")] and none == [] and beats == []
    a.close()  # a publisher's cache goes with it
    late = _collect(b, "mrta/t/task/*")
    hub.flush()
    assert late == []


def test_bench_faults_names_an_unknown_fault(cli) -> None:
    result = cli("bench", "faults", "--only", "sigkill-nothing")
    assert result.code == 2
    assert "unknown fault sigkill-nothing" in result.err and "sigkill-router" in result.err
