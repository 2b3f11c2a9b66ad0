"""A whole chemlab site over a real loopback Zenoh router, every process its own OS process.

One site runs for the whole module (starting one costs seconds); the tests run in order
and each leaves the site verified for the next. Everything is stopped in the fixture's
``finally``: children, router, and the test's own session.
"""

from __future__ import annotations

import os
import queue
import signal
import time

import pytest

from mrta.runtime import messages as m
from tests.live_site import running_site

pytestmark = [pytest.mark.integration, pytest.mark.slow]

KINDS = ("monitor", "infer", "allocate", "sim", "supervise")


@pytest.fixture(scope="module")
def site():
    yield from running_site(("sim", "--speedup", "10"), ("allocate", "--silence-timeout", "5"))


def test_chemlab_ends_verified(site):
    state = site.verified(timeout=60)
    assert not state.violated and not state.pending
    site.check_no_task_lost_or_done_twice()
    regions = {x.region for x in site.seen if isinstance(x, m.VerifiedTask)}
    assert regions == {"p1", "p2", "p3", "p4", "p5"}


def test_every_process_holds_a_liveliness_token(site):
    seen: queue.Queue = queue.Queue()
    handle = site.bus.subscribe_liveliness(site.keys.alive(), lambda k, up: seen.put((k, up)), history=True)
    try:
        names = set()
        deadline = time.monotonic() + 10
        while not set(KINDS) <= names and time.monotonic() < deadline:
            try:
                key, up = seen.get(timeout=0.2)
            except queue.Empty:
                continue
            if up:
                names.add(site.keys.last_chunk(key))
        assert set(KINDS) <= names
    finally:
        handle.undeclare()


def test_garbage_on_every_key_is_counted_and_survived(site):
    since = site.mark()
    for kind in KINDS:  # a heartbeat of every process since now, then the last of each before the garbage
        site.heartbeat(kind, since)
    garbage_from = site.mark()
    before = {
        k: [x for x in site.seen[:garbage_from] if isinstance(x, m.Heartbeat) and x.process == k][-1] for k in KINDS
    }
    for key in site.keys.every_key():
        for junk in (
            b"\xc1\xc1garbage",
            b"\x93\x01\x02\x03",
            b'{"kind": "Violation"}',
            os.urandom(64),
            b"\x00" * (m.MAX_SIZE + 16),
        ):
            site.publish_raw(key, junk)
    for kind in KINDS:
        hb = site.heartbeat(kind, garbage_from, lambda h, k=kind: h.dropped > before[k].dropped)
        assert hb.pid == before[kind].pid, f"{kind} was restarted"
    # And still working: a disturbance is repaired.
    mark = site.mark()
    site.publish(site.keys.disturbance("p5", "sensor"), m.Disturbance(region="p5", resource="instruments", amount=2.0))
    site.wait(lambda x: isinstance(x, m.ExecutionProgress) and x.status == "completed" and x.region == "p5", mark)
    site.verified(mark)


def _socket_inodes(pid: int) -> set[str]:
    inodes = set()
    for fd in os.listdir(f"/proc/{pid}/fd"):
        try:
            target = os.readlink(f"/proc/{pid}/fd/{fd}")
        except OSError:
            continue
        if target.startswith("socket:["):
            inodes.add(target[8:-1])
    return inodes


def _inet_table() -> dict[str, tuple[str, str, str]]:
    """inode -> (table, local address, remote address) for every TCP/UDP socket."""
    rows = {}
    for table in ("tcp", "tcp6", "udp", "udp6"):
        with open(f"/proc/net/{table}") as f:
            next(f)
            for line in f:
                cols = line.split()
                rows[cols[9]] = (table, cols[1], cols[2])
    return rows


def _loopback(hex_addr: str) -> bool:
    addr = hex_addr.split(":")[0]
    if len(addr) == 8:  # IPv4, little-endian: first octet is the last byte
        return int(addr[6:8], 16) == 127
    # IPv6: ::1 or ::ffff:127.x.y.z
    words = [addr[i : i + 8] for i in range(0, 32, 8)]
    if words == ["00000000", "00000000", "00000000", "01000000"]:
        return True
    return words[:2] == ["00000000", "00000000"] and words[2] == "FFFF0000" and int(words[3][6:8], 16) == 127


def test_no_process_opens_a_socket_outside_loopback(site):
    pids = {c.pid for c in site.launcher.group.children.values() if c.running}
    pids |= {site.heartbeat(k, 0).pid for k in KINDS}
    table = _inet_table()
    checked = 0
    for pid in pids:
        for inode in _socket_inodes(pid):
            if inode not in table:
                continue  # a unix socket or a pipe-like socket: not on the network
            kind, local, remote = table[inode]
            checked += 1
            assert _loopback(local), f"pid {pid}: {kind} socket bound to {local}"
            if remote.split(":")[0].strip("0"):
                assert _loopback(remote), f"pid {pid}: {kind} socket connected to {remote}"
    assert checked >= len(pids)  # every process has at least its link to the router


def test_loopback_parser_is_strict():
    assert _loopback("0100007F:1F90") and not _loopback("0101A8C0:1F90") and not _loopback("00000000:1F90")
    assert _loopback("00000000000000000000000001000000:1F90")
    assert not _loopback("00000000000000000000000000000000:1F90")


def test_a_disturbance_triggers_a_new_repair(site):
    from mrta.runtime.sensor import Sensor

    mark = site.mark()
    with Sensor("chemlab", bus=site.client("sensor")) as sensor:
        sensor.publish("p1", "water", 2.5, "L")
    v = site.wait(lambda x: isinstance(x, m.Violation) and x.region == "p1", mark)
    assert v.issue.deficits == {"water": 5.5}
    task = site.wait(lambda x: isinstance(x, m.VerifiedTask) and x.violation_id == v.id, mark)
    site.wait(lambda x: isinstance(x, m.ExecutionProgress) and x.task_id == task.id and x.status == "completed", mark)
    state = site.verified(mark)
    assert state.readings["p1"]["water"] >= 8.0 - 1e-6  # the product's tolerance is 1e-9
    site.check_no_task_lost_or_done_twice()


def test_a_robot_failure_reallocates_the_rest_of_the_task(site):
    mark = site.mark()
    site.publish(site.keys.disturbance("p3", "sensor"), m.Disturbance(region="p3", resource="water", amount=6.0))
    plan = site.wait(lambda x: isinstance(x, m.AllocationPlan) and x.region == "p3" and x.revision == 0, mark)
    lost = plan.robots[0]
    site.publish(site.keys.robot_failure(lost), m.RobotFailure(robot=lost, reason="test: battery"))
    again = site.wait(lambda x: isinstance(x, m.AllocationPlan) and x.task_id == plan.task_id and x.revision == 1, mark)
    assert lost not in again.robots and again.reason.startswith("reallocation")
    assert again.done + again.visits == again.task_visits
    site.wait(
        lambda x: isinstance(x, m.ExecutionProgress) and x.task_id == plan.task_id and x.status == "completed", mark
    )
    site.verified(mark)
    site.check_no_task_lost_or_done_twice()
    site.publish(site.keys.command("fleet"), m.SupervisorCommand(action="repair_robot", robot=lost))


def test_killing_the_allocator_mid_run_loses_no_task(site):
    mark = site.mark()
    old = site.heartbeat("allocate", 0).pid
    site.publish(site.keys.disturbance("p1", "sensor"), m.Disturbance(region="p1", resource="water", amount=1.0))
    site.wait(lambda x: isinstance(x, m.AllocationPlan) and x.region == "p1", mark)
    os.kill(old, signal.SIGKILL)
    # While it is down, another region breaks: that task must wait for the restarted allocator.
    site.publish(site.keys.disturbance("p2", "sensor"), m.Disturbance(region="p2", resource="water", amount=15.0))
    site.wait(lambda x: isinstance(x, m.VerifiedTask) and x.region == "p2", mark)
    hb = site.heartbeat("allocate", mark, lambda h: h.pid != old)
    assert hb.pid != old

    def restarted(x: m.Message) -> bool:
        entry = x.processes.get("allocate") if isinstance(x, m.Health) else None
        return entry is not None and entry.restarts >= 1 and entry.alive

    site.wait(restarted, mark)
    site.wait(lambda x: isinstance(x, m.ExecutionProgress) and x.region == "p2" and x.status == "completed", mark)
    site.verified(mark)
    site.check_no_task_lost_or_done_twice()


def test_two_tasks_of_one_region_both_completing_is_a_repair_done_twice():
    """The check the site's tests rely on, on messages written by hand: per region, each
    completed repair begins after the one before it ended (a region broken again is fine)."""
    from tests.live_site import repair_problems

    def task(tid: str, region: str, sent: float) -> m.VerifiedTask:
        issue = m.IssueData(region=region)
        return m.VerifiedTask(
            id=tid, violation_id=f"v-{tid}", region=region, formula=f"F {region}", issue=issue, sent=sent
        )

    def end(tid: str, region: str, status: str, sent: float) -> m.ExecutionProgress:
        return m.ExecutionProgress(task_id=tid, region=region, status=status, sent=sent)

    seen = [
        task("t1", "p1", 1.0),
        task("t2", "p1", 2.0),  # while t1 runs: a second repair of p1
        task("t3", "p2", 1.0),
        end("t3", "p2", "completed", 3.0),
        end("t1", "p1", "completed", 3.5),
        task("t1", "p1", 4.0),  # sent again: still t1's repair
        task("t4", "p2", 5.0),  # p2 broken again after its repair: a new one
        task("t5", "p3", 1.0),
        end("t5", "p3", "aborted", 2.0),
        task("t6", "p3", 2.5),  # t5 given up out loud, t6 finishes p3
        end("t2", "p1", "completed", 6.0),
        end("t4", "p2", "completed", 7.0),
        end("t6", "p3", "completed", 8.0),
    ]
    assert repair_problems(seen) == ["p1 repaired twice at once: t1 and t2 both completed"]
    assert repair_problems([x for x in seen if getattr(x, "id", getattr(x, "task_id", "")) != "t2"]) == []
