"""Recovery on the in-memory bus: restarts reconcile, one repair per region, nothing silently stuck, bounded inference."""

from __future__ import annotations

import math
import threading
import time

import msgspec
import pytest

from mrta.core.issue import describe
from mrta.runtime import messages as m
from mrta.runtime.bus import MemoryHub
from mrta.runtime.processes.journal import Journal, new_epoch
from tests.test_processes import Tap, _task, _until, build, running

THRESHOLDS = {"p1": {"water": 8.0}, "p5": {"instruments": 4.0}}


def _violation(world, region: str, vid: str, state=None) -> m.Violation:
    state = state or world.initial_state()
    return m.Violation(id=vid, region=region, issue=m.IssueData.of(describe(world, state, region)), state=state)


# --- the journal and epochs -------------------------------------------------------------------
def test_journal_round_trips_atomically_and_sets_a_bad_file_aside(tmp_path):
    from mrta.runtime.processes.sim import SimJournal

    j = Journal(tmp_path, "site", "sim", min_interval=0.0)
    assert j.load(SimJournal) is None and not j.save(SimJournal(epoch=3))  # nothing changed yet
    j.touch()
    assert j.save(SimJournal(epoch=3, amounts={"p1": {"water": 2.0}}))
    assert Journal(tmp_path, "site", "sim").load(SimJournal).amounts == {"p1": {"water": 2.0}}
    assert [p.name for p in (tmp_path / "site").iterdir()] == ["sim.journal"]  # no temporary file left
    (tmp_path / "site" / "sim.journal").write_bytes(b"\xc1garbage")
    assert Journal(tmp_path, "site", "sim").load(SimJournal) is None
    assert (tmp_path / "site" / "sim.bad").exists()
    assert not Journal(None, "site", "sim").enabled
    assert new_epoch(new_epoch()) > new_epoch() - 1 and new_epoch(10**15) == 10**15 + 1


def test_monitor_orders_readings_by_epoch_then_seq(chemlab):
    hub = MemoryHub()
    monitor = build("monitor", chemlab, hub)
    cell = ("p1", "water")

    def reading(amount: float, epoch: int, seq: int) -> m.ResourceReading:
        return m.ResourceReading(region="p1", resource="water", amount=amount, epoch=epoch, seq=seq, source="sim")

    monitor.on_reading(reading(8.0, 1, 100), "")
    monitor.on_reading(reading(5.0, 1, 50), "")  # older, same life: ignored
    assert monitor.readings["p1"]["water"] == 8.0
    monitor.on_reading(reading(2.0, 2, 1), "")  # a restarted simulator: seq starts again, epoch is newer
    assert monitor.readings["p1"]["water"] == 2.0 and monitor.latest[cell].epoch == 2
    monitor.bus.close()


# --- the simulator never forgets -----------------------------------------------------------------
def test_a_restarted_sim_resumes_the_site_and_the_plan_from_its_journal(chemlab, tmp_path):
    hub = MemoryHub()
    tap = Tap(hub, "chemlab")
    task = _task(chemlab, "p1", "F(p6 & F(p7 & F p1))")
    first = build("sim", chemlab, hub, speedup=2.0, state_dir=tmp_path)
    with running(first):
        tap.publish(tap.keys.disturbance("p4", "test"), m.Disturbance(region="p4", resource="reagent", amount=7.0))
        plan = m.AllocationPlan(
            task_id="t1", region="p1", visits=["p6", "p7", "p1"], robots=["r7"], issue=task.issue, formula=task.formula
        )
        tap.publish(tap.keys.task("t1"), task)  # the executor runs plans of tasks it verified only
        tap.publish(tap.keys.plan("t1"), plan)
        tap.wait(lambda x: isinstance(x, m.PlanAck) and x.task_id == "t1" and x.status == "running")
        tap.wait(lambda x: isinstance(x, m.ExecutionProgress) and x.status == "visited", timeout=30)
        epoch = first.epoch
    # A new life with the same journal: the disturbance and the visit made are not forgotten.
    second = build("sim", chemlab, hub, speedup=20.0, state_dir=tmp_path)
    with running(second):
        assert second.resumed == "journal" and second.epoch > epoch
        assert second.engine.amounts()["p4"]["reagent"] == 7.0
        done = tap.wait(lambda x: isinstance(x, m.ExecutionProgress) and x.status == "completed", timeout=30)
        assert done.delivered == {"water": 5.0} and done.visited[0] == "p6"
        fresh = [r for r in done.readings if r.region == "p1"]
        assert fresh and all(r.epoch == second.epoch for r in fresh)
        # The plan again, redelivered: acknowledged as over, never run twice.
        n = len(tap.of(m.ExecutionProgress))
        tap.publish(tap.keys.plan("t1"), plan)
        tap.wait(lambda x: isinstance(x, m.PlanAck) and x.status == "ended")
        tap.drain(0.3)
        assert not [p for p in tap.of(m.ExecutionProgress)[n:] if p.task_id == "t1"]
        # Sent again by an allocator that missed the end: the end is repeated for it.
        tap.publish(tap.keys.plan("t1"), msgspec.structs.replace(plan, sends=2))
        tap.drain(0.5)
        again = [p for p in tap.of(m.ExecutionProgress)[n:] if p.task_id == "t1"]
        assert [p.status for p in again] == ["completed"] and second.engine.amounts()["p1"]["water"] == 8.0


def test_a_surplus_on_board_at_a_restart_still_reaches_its_acceptor(chemlab, tmp_path):
    """p2's excess water is on the team when the sim dies: p2 is fine by then, but the task is
    not over until the water is at p6. The next life goes on with it; nothing vanishes."""
    hub = MemoryHub()
    tap = Tap(hub, "chemlab")
    task = _task(chemlab, "p2", "F(p2 & F p6)")
    p6_before = chemlab.initial_state()["p6"]["water"]
    first = build("sim", chemlab, hub, speedup=2.0, state_dir=tmp_path)
    with running(first):
        plan = m.AllocationPlan(
            task_id="t1", region="p2", visits=["p2", "p6"], robots=["r7"], issue=task.issue, formula=task.formula
        )
        tap.publish(tap.keys.task("t1"), task)
        tap.publish(tap.keys.plan("t1"), plan)
        tap.wait(lambda x: isinstance(x, m.ExecutionProgress) and x.status == "visited", timeout=30)
        tap.wait(lambda x: isinstance(x, m.RobotState) and x.robot == "r7" and x.cargo.get("water", 0) > 0)
        assert first.engine.amounts()["p2"]["water"] == pytest.approx(10.0)  # fine already
    second = build("sim", chemlab, hub, speedup=20.0, state_dir=tmp_path)
    with running(second):
        assert second.resumed == "journal"
        done = tap.wait(lambda x: isinstance(x, m.ExecutionProgress) and x.status == "completed", timeout=30)
        final = second.engine.amounts()
    assert done.task_id == "t1" and done.removed == pytest.approx({"water": 4.0}) and not done.lost
    assert final["p2"]["water"] == pytest.approx(10.0) and final["p6"]["water"] == pytest.approx(p6_before + 4.0)


def test_a_plan_whose_region_was_restored_before_a_restart_is_announced_over_at_once(chemlab, tmp_path):
    # The kinematic engine moves nothing before a task completes, so a sensor can restore
    # the region under a running plan; the journal then holds a running plan of a fine region.
    hub = MemoryHub()
    tap = Tap(hub, "chemlab")
    task = _task(chemlab, "p1", "F(p6 & F(p7 & F p1))")
    first = build("sim", chemlab, hub, speedup=0.01, engine="kinematic", state_dir=tmp_path)
    with running(first):
        plan = m.AllocationPlan(
            task_id="t1", region="p1", visits=["p6", "p7", "p1"], robots=["r7"], issue=task.issue, formula=task.formula
        )
        tap.publish(tap.keys.task("t1"), task)
        tap.publish(tap.keys.plan("t1"), plan)
        tap.wait(lambda x: isinstance(x, m.ExecutionProgress) and x.task_id == "t1" and x.status == "started")
        tap.publish(
            tap.keys.disturbance("p1", "test"), m.Disturbance(region="p1", resource="water", amount=8.0, mode="set")
        )
        tap.wait(lambda x: isinstance(x, m.ResourceReading) and x.region == "p1" and x.amount == 8.0)
    assert [p.status for p in tap.of(m.ExecutionProgress)] == ["started"]
    with hub.lock:  # the allocator restarted too: nobody's history holds the plan any more
        hub.caches = {k: v for k, v in hub.caches.items() if k[1] != tap.keys.plan("t1")}
    with running(build("sim", chemlab, hub, speedup=20.0, engine="kinematic", state_dir=tmp_path)):
        # No resend of the plan needed: the new life says at once that the task is over.
        done = tap.wait(lambda x: isinstance(x, m.ExecutionProgress) and x.status == "completed", timeout=5)
    assert done.task_id == "t1" and "already meets" in done.detail
    assert [p.status for p in tap.of(m.ExecutionProgress)] == ["started", "completed"]


def test_a_restarted_sim_without_a_journal_recovers_from_the_bus(chemlab):
    hub = MemoryHub()
    tap = Tap(hub, "chemlab")
    monitor, allocate = build("monitor", chemlab, hub), build("allocate", chemlab, hub)
    with running(monitor, allocate):
        with running(build("sim", chemlab, hub, speedup=2.0)):
            tap.publish(tap.keys.disturbance("p4", "test"), m.Disturbance(region="p4", resource="reagent", amount=7.0))
            assert _until(lambda: monitor.readings["p4"]["reagent"] == 7.0)
            tap.publish(tap.keys.task("p1"), _task(chemlab, "p1", "F(p6 & F(p7 & F p1))"))
            tap.wait(lambda x: isinstance(x, m.ExecutionProgress) and x.status == "visited", timeout=30)
        sim = build("sim", chemlab, hub, speedup=20.0)
        with running(sim):
            assert sim.resumed == "bus" and sim.engine.amounts()["p4"]["reagent"] == 7.0
            done = tap.wait(lambda x: isinstance(x, m.ExecutionProgress) and x.status == "completed", timeout=30)
            assert done.task_id == "t1" and done.delivered == {"water": 5.0}


def test_a_restarted_monitor_forgets_a_task_only_when_its_holders_are_up_and_do_not_hold_it(
    chemlab, tmp_path, monkeypatch
):
    """Everyone restarted at once (the supervisor died): inference and the allocator cannot
    answer yet, and their silence must not end a task the sim still runs."""
    from mrta.runtime.processes import monitor as monitor_module

    monkeypatch.setattr(monitor_module, "RECONCILE_PERIOD", 0.2)
    fine = {**chemlab.initial_state(), "p1": {"water": 8.0}}  # p1's team has delivered, not finished
    outstanding = [monitor_module.OutstandingEntry(violation=_violation(chemlab, "p1", "v1"), task_id="t1")]
    Journal(tmp_path, "chemlab", "monitor").save(
        monitor_module.MonitorJournal(readings=fine, outstanding=outstanding), force=True
    )
    hub = MemoryHub()
    tap = Tap(hub, "chemlab")
    # A holder answering ``task/*`` as inference does: t1 while it still holds it.
    held = {"t1": _task(chemlab, "p1", "F(p6 & F(p7 & F p1))")}
    tap.bus.queryable(tap.keys.task(), lambda _s: [(tap.keys.task(t.region), m.encode(t)) for t in held.values()])
    monitor = build("monitor", chemlab, hub, state_dir=tmp_path)
    with running(monitor):
        tap.drain(1.0)  # several reconciliations, nobody beating
        assert "p1" in monitor.outstanding and not monitor.holders_up()

        def beat() -> None:
            for kind in ("infer", "allocate"):
                tap.publish(tap.keys.heartbeat(kind), m.Heartbeat(process=kind, process_kind=kind))

        beat()
        assert _until(lambda: monitor.holders_up())
        # Both up and t1 still held: several reconciliations later it is still under way.
        reconciled = monitor._last_reconcile
        assert _until(lambda: (beat(), monitor._last_reconcile > reconciled + 0.5)[1], timeout=10)
        o = monitor.outstanding.get("p1")
        assert monitor.holders_up() and o is not None and o.task_id == "t1", "a task still held was forgotten"
        # Both up and neither holds t1 any more: it ended while we were away.
        held.clear()
        assert _until(lambda: (beat(), "p1" not in monitor.outstanding)[1], timeout=5)


# --- one repair per region --------------------------------------------------------------------
def test_infer_starts_one_task_per_region_whatever_the_violation_ids(chemlab):
    hub = MemoryHub()
    tap = Tap(hub, "chemlab")
    infer = build("infer", chemlab, hub)
    with running(infer):
        tap.publish(tap.keys.violation("p1"), _violation(chemlab, "p1", "v1"))
        task = tap.wait(lambda x: isinstance(x, m.VerifiedTask))
        # A restarted monitor's new id, and a repeat: the region has its task already.
        tap.publish(tap.keys.violation("p1"), _violation(chemlab, "p1", "v2"))
        tap.publish(tap.keys.violation("p1"), _violation(chemlab, "p1", "v1"))
        tap.drain(0.5)
        assert len(tap.of(m.VerifiedTask)) == 1 and infer.handling["p1"].aliases == {"v2"}
        # The task completes with p1 restored; the old violation redelivered is judged by the readings.
        restored = m.ResourceReading(region="p1", resource="water", amount=8.0, source="sim", seq=5, epoch=1)
        tap.publish(
            tap.keys.progress(task.id),
            m.ExecutionProgress(task_id=task.id, region="p1", status="completed", readings=[restored]),
        )
        assert _until(lambda: "p1" not in infer.handling)
        tap.publish(tap.keys.violation("p1"), _violation(chemlab, "p1", "v1"))
        tap.publish(tap.keys.violation("p1"), _violation(chemlab, "p1", "v3"))  # or forged
        assert _until(lambda: infer.dropped_violations == 1, timeout=10)
        assert len(tap.of(m.VerifiedTask)) == 1 and "p1" not in infer.handling


def test_a_violation_that_overtakes_its_reading_waits_for_it(chemlab):
    hub = MemoryHub()
    tap = Tap(hub, "chemlab")
    infer = build("infer", chemlab, hub)
    fine = {**chemlab.initial_state(), "p1": {"water": 8.0}}
    infer.readings = {r: dict(a) for r, a in fine.items()}
    with running(infer):
        broken = {**chemlab.initial_state(), "p1": {"water": 1.0}}
        tap.publish(tap.keys.violation("p1"), _violation(chemlab, "p1", "v1", broken))
        tap.drain(0.3)
        assert not tap.of(m.VerifiedTask) and "p1" in infer.deferred
        tap.publish(tap.keys.resource("p1", "test"), m.ResourceReading(region="p1", resource="water", amount=1.0))
        task = tap.wait(lambda x: isinstance(x, m.VerifiedTask))
        assert task.violation_id == "v1"


def test_a_restarted_monitor_keeps_the_violations_under_way(chemlab, monkeypatch):
    from mrta.runtime.processes import monitor as monitor_module

    monkeypatch.setattr(monitor_module, "RECONCILE_PERIOD", 0.2)
    hub = MemoryHub()
    tap = Tap(hub, "chemlab")
    # Both holders run (the allocator has no executor: its plans stay unacknowledged, its tasks open).
    with running(build("infer", chemlab, hub), build("allocate", chemlab, hub, silence_timeout=60.0)):
        with running(build("monitor", chemlab, hub, republish=60.0)):
            tasks = {
                tap.wait(lambda x, r=r: isinstance(x, m.VerifiedTask) and x.region == r).region for r in THRESHOLDS
            }
            first = {v.region: v.id for v in tap.of(m.Violation)}
        n = len(tap.seen)
        monitor = build("monitor", chemlab, hub, republish=60.0)  # no journal: recovers from inference
        with running(monitor):
            tap.wait(lambda x: isinstance(x, m.VerificationState))
            tap.drain(0.5)
            assert not [v for _, v in tap.seen[n:] if isinstance(v, m.Violation)]
            assert {r: o.violation.id for r, o in monitor.outstanding.items()} == first
            assert all(monitor.outstanding[r].task_id for r in tasks)
            # Reconciled again with both holders beating: the tasks they hold are still under way.
            assert _until(monitor.holders_up)
            reconciled = monitor._last_reconcile
            assert _until(lambda: monitor._last_reconcile > reconciled + 0.5)
            under_way = {r: o.task_id for r, o in monitor.outstanding.items()}
            assert set(under_way) == set(first) and all(under_way[r] for r in tasks), f"under way: {under_way}"
            assert not [v for _, v in tap.seen[n:] if isinstance(v, m.Violation)]


# --- never silently stuck -----------------------------------------------------------------------
def test_an_unacknowledged_plan_is_sent_again_until_acknowledged(chemlab):
    hub = MemoryHub()
    tap = Tap(hub, "chemlab")
    allocate = build("allocate", chemlab, hub, ack_timeout=0.2, silence_timeout=60.0)
    with running(allocate):
        tap.publish(tap.keys.task("p1"), _task(chemlab, "p1", "F(p6 & F(p7 & F p1))"))
        deadline = time.monotonic() + 20
        while len(tap.of(m.AllocationPlan)) < 3 and time.monotonic() < deadline:
            tap.drain(0.1)
        plans = tap.of(m.AllocationPlan)
        assert {(p.task_id, p.revision) for p in plans} == {("t1", 0)}
        # The first send and at least two more, each numbered: nobody acknowledged it.
        sends = [p.sends for p in plans]
        assert len(plans) >= 3 and sends == list(range(1, len(plans) + 1)), f"plan sends heard: {sends}"
        tap.publish(tap.keys.plan_ack("t1"), m.PlanAck(task_id="t1", revision=0))
        assert _until(lambda: allocate.jobs["t1"].acked == 0)
        tap.drain(0.3)
        n = len(tap.of(m.AllocationPlan))
        tap.drain(1.0)
        assert len(tap.of(m.AllocationPlan)) == n


def test_a_plan_the_executor_forgot_is_sent_again(chemlab, monkeypatch):
    from mrta.runtime.processes import allocate as alloc

    monkeypatch.setattr(alloc, "RECONCILE_AFTER", 0.3)
    hub = MemoryHub()
    tap = Tap(hub, "chemlab")
    allocate = build("allocate", chemlab, hub, ack_timeout=60.0, silence_timeout=60.0)
    with running(allocate):
        tap.publish(tap.keys.task("p1"), _task(chemlab, "p1", "F(p6 & F(p7 & F p1))"))
        plan = tap.wait(lambda x: isinstance(x, m.AllocationPlan))
        tap.publish(tap.keys.plan_ack("t1"), m.PlanAck(task_id="t1", revision=0))
        assert _until(lambda: allocate.jobs["t1"].acked == 0)
        tap.drain(0.3)  # acknowledged: no resend for that reason
        assert [p.sends for p in tap.of(m.AllocationPlan)] == [1]
        # The executor says the plan's robots are free, with no task: it lost the plan.
        for rid in plan.robots:
            tap.publish(tap.keys.robot_state(rid), m.RobotState(robot=rid, status="idle", position=(0.0, 0.0)))
        again = tap.wait(lambda x: isinstance(x, m.AllocationPlan) and x.sends > 1, timeout=10)
        assert (again.task_id, again.revision, again.robots) == ("t1", 0, plan.robots)


def test_a_stalled_task_is_stuck_sent_to_the_failsafe_and_raised_as_an_alarm(chemlab, monkeypatch):
    from mrta.runtime.processes import allocate as alloc

    monkeypatch.setattr(alloc, "STUCK_SLACK", 5.0)
    hub = MemoryHub()
    tap = Tap(hub, "chemlab")
    allocate = build("allocate", chemlab, hub, silence_timeout=60.0)
    with running(allocate, build("supervise", chemlab, hub)):
        tap.publish(tap.keys.task("p1"), _task(chemlab, "p1", "F(p6 & F(p7 & F p1))"))
        plan = tap.wait(lambda x: isinstance(x, m.AllocationPlan))
        tap.publish(tap.keys.plan_ack("t1"), m.PlanAck(task_id="t1", revision=0))
        bound = 3 * plan.cost + 5.0
        # The executor's clock runs on, its robots on the task, and no progress ever comes.
        for i in range(4):
            for rid in plan.robots:
                t = (i + 1) * bound / 2
                tap.publish(
                    tap.keys.robot_state(rid),
                    m.RobotState(robot=rid, status="moving", position=(1.0, 1.0), task_id="t1", sim_time=t),
                )
            time.sleep(0.1)
        failed = tap.wait(lambda x: isinstance(x, m.TaskFailed))
        assert failed.reason == "stuck" and "no progress" in failed.detail
        assert allocate.status().startswith("stuck: ")
        tap.wait(lambda x: isinstance(x, m.HumanInterventionRequest) and "allocate is stuck" in x.message)
        health = tap.wait(lambda x: isinstance(x, m.Health) and x.stuck)
        assert health.stuck[0].startswith("allocate: task t1")


def test_a_stuck_task_goes_to_the_failsafe_not_to_a_second_task(chemlab):
    hub = MemoryHub()
    tap = Tap(hub, "chemlab")
    infer = build("infer", chemlab, hub)
    with running(infer):
        tap.publish(tap.keys.violation("p1"), _violation(chemlab, "p1", "v1"))
        task = tap.wait(lambda x: isinstance(x, m.VerifiedTask))
        tap.publish(tap.keys.task_failed("p1"), m.TaskFailed(task_id=task.id, region="p1", reason="stuck"))
        fs = tap.wait(lambda x: isinstance(x, m.FailSafe))
        assert fs.region == "p1" and "stuck" in fs.message
        tap.drain(0.3)
        assert len(tap.of(m.VerifiedTask)) == 1


def test_the_supervisor_acts_on_each_failsafe_once_across_restarts(chemlab, tmp_path):
    hub = MemoryHub()
    tap = Tap(hub, "chemlab")
    fs = m.FailSafe(violation_id="v1", region="p1", standby="p0", message="gave up")
    with running(build("supervise", chemlab, hub, state_dir=tmp_path)):
        tap.publish(tap.keys.failsafe("p1"), fs)
        tap.publish(tap.keys.failsafe("p1"), fs)
        tap.wait(lambda x: isinstance(x, m.Health) and x.failsafes == 1)
    with running(build("supervise", chemlab, hub, state_dir=tmp_path)):
        tap.publish(tap.keys.failsafe("p1"), fs)
        tap.wait(lambda x: isinstance(x, m.Health) and x.failsafes == 1 and x.source == "supervise")
        tap.drain(0.3)
    assert len(tap.of(m.SupervisorCommand)) == 1 and len(tap.of(m.HumanInterventionRequest)) == 1


# --- bounded inference -----------------------------------------------------------------------
class HangingBackend:
    """A model that never answers (until released), counting calls in flight."""

    def __init__(self) -> None:
        self.release = threading.Event()
        self.lock = threading.Lock()
        self.in_flight = 0
        self.most = 0
        self.calls = 0

    def generate(self, request) -> str:
        with self.lock:
            self.calls += 1
            self.in_flight += 1
            self.most = max(self.most, self.in_flight)
        try:
            self.release.wait(60.0)
            return "F p1"
        finally:
            with self.lock:
                self.in_flight -= 1


@pytest.mark.parametrize("workers", [4])
def test_a_hung_model_gives_each_region_its_failsafe_by_the_deadline(chemlab, workers):
    hub = MemoryHub()
    tap = Tap(hub, "chemlab")
    backend = HangingBackend()
    deadline = 1.0
    infer = build("infer", chemlab, hub, backend=backend, deadline=deadline, workers=workers)
    try:
        with running(infer):
            regions = ["p1", "p2", "p3", "p4", "p5"]
            start = time.time()
            for i, region in enumerate(regions):
                tap.publish(tap.keys.violation(region), _violation(chemlab, region, f"v{i}"))
            # Each region's fail-safe by the deadline, however many wait for a worker: the
            # regions go through the workers in ceil(regions / workers) rounds at the most.
            bound = deadline * math.ceil(len(regions) / workers) + 2.0
            for region in regions:
                fs = tap.wait(lambda x, r=region: isinstance(x, m.FailSafe) and x.region == r, timeout=30)
                assert "deadline" in fs.message
                took = fs.sent - start  # stamped by inference as it published the fail-safe
                assert deadline <= took <= bound, f"{region}'s fail-safe after {took:.1f} s (deadline {deadline:g} s)"
            # Concurrent, one call per region, and nobody answered: the fail-safes came from the deadline.
            # (An abandoned call hangs on beside the next region's: only live runs are capped.)
            assert backend.most >= 2 and backend.calls <= len(regions) and backend.in_flight > 0
            assert not tap.of(m.VerifiedTask)
            hung = [t for t in threading.enumerate() if t.name.startswith("infer-")]
            assert hung and all(t.daemon for t in hung)  # they cannot hold up the exit
        # Shutdown returned with the calls still hanging.
        assert backend.in_flight > 0
    finally:
        backend.release.set()


def test_the_run_progress_line_says_what_is_stuck(chemlab):
    from mrta.runtime.bus import MemoryBus
    from mrta.runtime.run import RunWatcher

    hub = MemoryHub()
    watcher, sender = RunWatcher(chemlab, MemoryBus(hub)), MemoryBus(hub)
    keys = Tap(hub, "chemlab").keys
    sender.publish(
        keys.verification("monitor"), m.encode(m.VerificationState(verified=False, suffix_cycles=2, pending=["p1"]))
    )
    sender.publish(keys.health(), m.encode(m.Health(stuck=["allocate: task t1 made no progress for 200 sim s"])))
    hub.flush()
    watcher.pump(0.5)
    assert "STUCK: allocate: task t1 made no progress" in watcher.progress()
    sender.publish(keys.health(), m.encode(m.Health()))
    hub.flush()
    watcher.pump(0.5)
    assert "STUCK" not in watcher.progress()


def test_a_task_no_plan_was_heard_for_is_published_again(chemlab, monkeypatch):
    from mrta.runtime.processes import infer as inf

    monkeypatch.setattr(inf, "TASK_RESEND", 0.2)
    hub = MemoryHub()
    tap = Tap(hub, "chemlab")
    with running(build("infer", chemlab, hub)):
        tap.publish(tap.keys.violation("p1"), _violation(chemlab, "p1", "v1"))
        task = tap.wait(lambda x: isinstance(x, m.VerifiedTask))
        deadline = time.monotonic() + 20
        while len(tap.of(m.VerifiedTask)) < 2 and time.monotonic() < deadline:
            tap.drain(0.1)
        assert {t.id for t in tap.of(m.VerifiedTask)} == {task.id} and len(tap.of(m.VerifiedTask)) >= 2
        plan = m.AllocationPlan(task_id=task.id, region="p1", visits=["p1"], robots=["r7"], issue=task.issue)
        tap.publish(tap.keys.plan(task.id), plan)
        tap.drain(0.3)
        n = len(tap.of(m.VerifiedTask))
        tap.drain(1.0)
        assert len(tap.of(m.VerifiedTask)) == n


def test_a_process_beating_without_its_token_is_restarted(chemlab):
    import io

    from mrta.runtime.launcher import ProcessGroup
    from mrta.runtime.launchfile import ProcessSpec
    from mrta.runtime.processes.supervise import Seen

    hub = MemoryHub()
    supervise = build("supervise", chemlab, hub)
    group = supervise.group = ProcessGroup(out=io.StringIO(), grace=0.5)
    spec = ProcessSpec(id="allocate", command=["x"], restart="on-failure", backoff=0.05, health_timeout=5.0)
    child = group.add(spec, ["sleep", "60"])
    try:
        group.start()
        now = time.monotonic()
        child.started_at = now - 30
        # Heartbeats arrive, the token is there: healthy.
        supervise.seen["allocate"] = Seen(alive=True, alive_since=now - 29, pid=child.pid, last_heartbeat=now)
        supervise._check_health(now)
        assert child.running
        # The token went away 10 s ago and never came back, though it still beats.
        supervise._liveliness("allocate", False)
        supervise.seen["allocate"].lost_since = now - 10
        first = child.pid
        supervise._check_health(now)
        assert not child.running and "liveliness token gone" in group.out.getvalue()
        # A new life: the kill counts as a failure, the restart policy starts it again.
        assert _until(lambda: (group.poll(), child.running)[1], timeout=5), group.out.getvalue()
        assert child.restarts == 1 and child.pid != first and child.exit_codes == [-9]
    finally:
        group.stop()
        supervise.bus.close()


# --- copies from a publisher's history (Zenoh recovery) change nothing --------------------------
def test_a_redelivered_old_state_or_failure_does_not_fail_a_robot_again(chemlab):
    hub = MemoryHub()
    allocate = build("allocate", chemlab, hub)
    old_failure = m.RobotFailure(robot="r1", reason="battery", sent=100.0, source="test")
    failed = m.RobotState(robot="r1", status="failed", sent=101.0, source="sim", seq=7, epoch=1)
    repaired = m.RobotState(robot="r1", status="idle", sent=150.0, source="sim", seq=40, epoch=1)
    allocate.on_robot_state(repaired, "")
    allocate.on_robot_state(failed, "")  # from history, after the newer one
    allocate.on_robot_failure(old_failure, "")  # likewise
    assert not allocate.failed and allocate.robots["r1"].status == "idle"
    allocate.on_robot_failure(m.RobotFailure(robot="r1", reason="battery", sent=200.0, source="test"), "")
    assert allocate.failed == {"r1"}
    allocate.bus.close()


def test_a_reported_failure_holds_until_the_executor_has_applied_it(chemlab):
    """r1 is reported broken; the sim's states of r1 until it has applied the report (on their
    way, or sent before it heard of it) keep r1 failed, out of any reallocation. Once the sim
    has said "failed", a working state again (a repair) clears it."""
    hub = MemoryHub()
    allocate = build("allocate", chemlab, hub)
    allocate.on_robot_failure(m.RobotFailure(robot="r1", reason="battery", sent=200.0, source="test"), "")
    for seq, sent in ((41, 199.5), (42, 200.2)):
        allocate.on_robot_state(m.RobotState(robot="r1", status="moving", sent=sent, source="sim", seq=seq), "")
    assert allocate.failed == {"r1"}
    allocate.on_robot_state(m.RobotState(robot="r1", status="failed", sent=200.4, source="sim", seq=43), "")
    allocate.on_robot_state(m.RobotState(robot="r1", status="idle", sent=230.0, source="sim", seq=60), "")
    assert not allocate.failed
    allocate.bus.close()


def test_a_robot_is_lost_for_silence_only_while_the_executor_talks_about_others(chemlab):
    """The sim publishes a moving robot more often than a waiting one: when the whole sim
    stalls for a while, the quieter robots must not look lost before it does."""
    hub = MemoryHub()
    tap = Tap(hub, "chemlab")
    allocate = build("allocate", chemlab, hub, silence_timeout=0.6)
    with running(allocate):
        tap.publish(tap.keys.task("p1"), _task(chemlab, "p1", "F(p6 & F(p7 & F p1))"))
        plan = tap.wait(lambda x: isinstance(x, m.AllocationPlan))
        team = list(plan.robots)
        seq = iter(range(1, 10_000))

        def say(robots, rounds):
            for _ in range(rounds):
                for r in robots:
                    state = m.RobotState(robot=r, status="moving", task_id="t1", seq=next(seq), epoch=1)
                    tap.publish(tap.keys.robot_state(r), state)
                time.sleep(0.1)

        others = [r for r in allocate.fleet.ids if r not in team]
        say(team + others, 3)
        say(others, 4)  # the team is quiet for 0.4 s while the others are heard
        tap.drain(0.5)  # then the whole sim stalls: 0.9 s of the team's silence, 0.5 s of everyone's
        assert not allocate.failed and not [p for p in tap.of(m.AllocationPlan) if p.revision > 0]
        say(team[1:] + others, 10)  # team[0] stays silent while the rest talk: that is a loss
        assert _until(lambda: team[0] in allocate.failed, timeout=5)
        assert allocate.failed == {team[0]}


def test_the_sim_applies_each_event_once_across_restarts(chemlab, tmp_path):
    hub = MemoryHub()
    key = "mrta/chemlab/disturbance/p4/test"
    add = m.Disturbance(region="p4", resource="reagent", amount=2.0, mode="add", sent=time.time(), source="test")
    sim = build("sim", chemlab, hub, state_dir=tmp_path)
    sim.on_disturbance(add, key)
    sim.on_disturbance(add, key)  # the same sample again (recovery)
    assert sim.engine.amounts()["p4"]["reagent"] == 12.0
    sim.journal.save(sim._journal_state(), force=True)
    sim.bus.close()
    again = build("sim", chemlab, hub, state_dir=tmp_path)
    again._resume()
    again.on_disturbance(add, key)  # history replayed to the new life
    assert again.engine.amounts()["p4"]["reagent"] == 12.0
    later = msgspec.structs.replace(add, sent=add.sent + 1)
    again.on_disturbance(later, key)
    assert again.engine.amounts()["p4"]["reagent"] == 14.0
    again.bus.close()


def test_monitor_keeps_the_newer_of_two_unsequenced_readings(chemlab):
    hub = MemoryHub()
    monitor = build("monitor", chemlab, hub)
    new = m.ResourceReading(region="p1", resource="water", amount=9.0, source="sensor", sent=200.0)
    old = m.ResourceReading(region="p1", resource="water", amount=2.0, source="sensor", sent=100.0)
    monitor.on_reading(new, "")
    monitor.on_reading(old, "")  # redelivered from the sensor's history
    assert monitor.readings["p1"]["water"] == 9.0
    monitor.bus.close()


def test_a_signal_arriving_inside_the_inbox_lock_still_stops_the_process(chemlab):
    """SIGINT landing while the main thread holds the inbox's lock (inside ``Queue.get``) must not deadlock."""
    import signal

    from mrta.runtime.process import install_signal_handlers

    hub = MemoryHub()
    monitor = build("monitor", chemlab, hub)
    before = {s: signal.getsignal(s) for s in (signal.SIGINT, signal.SIGTERM)}
    try:
        install_signal_handlers(monitor)
        handler = signal.getsignal(signal.SIGINT)
        done = threading.Event()

        def land() -> None:
            with monitor._inbox.mutex:  # as if the signal interrupted Queue.get
                handler(signal.SIGINT, None)
            done.set()

        threading.Thread(target=land, daemon=True).start()
        assert done.wait(10.0) and monitor.stopping
    finally:
        for s, h in before.items():
            signal.signal(s, h)
        monitor.bus.close()


def test_a_restarted_allocator_does_not_serve_a_task_finished_in_its_last_life(chemlab, tmp_path):
    hub = MemoryHub()
    tap = Tap(hub, "chemlab")
    task = _task(chemlab, "p1", "F(p6 & F(p7 & F p1))")
    first = build("allocate", chemlab, hub, state_dir=tmp_path, silence_timeout=60.0)
    with running(first):
        tap.publish(tap.keys.task("t1"), task)
        tap.wait(lambda x: isinstance(x, m.AllocationPlan))
        tap.publish(tap.keys.progress("p1"), m.ExecutionProgress(task_id="t1", region="p1", status="completed"))
        assert _until(lambda: first.jobs["t1"].finished)
    second = build("allocate", chemlab, hub, state_dir=tmp_path, silence_timeout=60.0)
    with running(second):
        n = len(tap.of(m.AllocationPlan))
        tap.publish(tap.keys.task("t1"), task)  # redelivered
        tap.drain(1.0)
        assert "t1" in second.ended_ids and len(tap.of(m.AllocationPlan)) == n


def test_a_violation_no_task_takes_up_is_reported_stuck(chemlab):
    hub = MemoryHub()
    tap = Tap(hub, "chemlab")
    monitor = build("monitor", chemlab, hub, stuck_after=0.5, republish=60.0)
    with running(monitor):
        tap.wait(lambda x: isinstance(x, m.Violation))
        beat = tap.wait(lambda x: isinstance(x, m.Heartbeat) and x.status.startswith("stuck: "), timeout=20)
        assert "has had no task" in beat.status
        # A task for it: no longer stuck.
        v = next(x for x in tap.of(m.Violation) if x.region == "p1")
        tap.publish(
            tap.keys.task("t1"), m.VerifiedTask(id="t1", violation_id=v.id, region="p1", formula="F p1", issue=v.issue)
        )
        assert _until(lambda: "p1 has" not in monitor.status())
