"""Task state reconciled from its holders (issue 20, item 1), on the in-memory bus.

The failing scenario of the issue, reduced to its core: monitor and inference miss a
task's completion (frozen) and restart from journals that say it is out. Only the task's
holders — the allocator and the simulator — know it ended; they answer ``holding/*``.
"""

from __future__ import annotations

import threading

import pytest

from mrta.core.issue import describe
from mrta.runtime import messages as m
from mrta.runtime.bus import MemoryHub
from mrta.runtime.keys import Keys
from mrta.runtime.processes import reconcile
from mrta.runtime.processes.infer import HandlingEntry, InferJournal
from mrta.runtime.processes.journal import Journal
from mrta.runtime.processes.monitor import MonitorJournal, OutstandingEntry
from tests.test_processes import Tap, _task, _until, build, running

FORMULA = "F(p6 & F(p7 & F p1))"


def _violation(world, region: str = "p1", vid: str = "v1") -> m.Violation:
    state = world.initial_state()
    return m.Violation(id=vid, region=region, issue=m.IssueData.of(describe(world, state, region)), state=state)


def _missed_it(world, state_dir, task: m.VerifiedTask, readings=None) -> None:
    """The journals of a monitor and an inference process that never heard ``task`` complete."""
    v = _violation(world)
    Journal(state_dir, "chemlab", "infer").save(
        InferJournal(handlings=[HandlingEntry(violation=v, task=task, formula=task.formula)], readings=readings or []),
        force=True,
    )
    Journal(state_dir, "chemlab", "monitor").save(
        MonitorJournal(readings=world.initial_state(), outstanding=[OutstandingEntry(violation=v, task_id=task.id)]),
        force=True,
    )


@pytest.mark.parametrize("holder", ["sim", "allocate"])
def test_restarted_monitor_and_infer_adopt_the_end_only_a_holder_remembers(chemlab, tmp_path, holder):
    hub = MemoryHub()
    tap = Tap(hub, "chemlab")
    task = m.stamp(_task(chemlab, "p1", FORMULA), "infer")
    allocate = build("allocate", chemlab, hub, state_dir=tmp_path)
    with running(build("sim", chemlab, hub, speedup=50.0, state_dir=tmp_path), allocate):
        tap.publish(tap.keys.task("p1"), task)
        assert _until(lambda: "t1" in allocate.jobs and allocate.jobs["t1"].finished, timeout=30)
    _missed_it(chemlab, tmp_path, task)
    # Only one holder comes back, from its journal; monitor and inference from theirs.
    again = build(holder, chemlab, hub, **({"speedup": 50.0} if holder == "sim" else {}), state_dir=tmp_path)
    infer = build("infer", chemlab, hub, state_dir=tmp_path)
    monitor = build("monitor", chemlab, hub, state_dir=tmp_path)
    with running(again, infer, monitor):
        assert _until(lambda: "p1" not in infer.handling and "p1" not in monitor.outstanding, timeout=10)
        assert monitor.readings["p1"]["water"] == 8.0  # the readings the completion carried
        assert infer.reconciler.adopted == 1 and monitor.reconciler.adopted == 1


def _beat(tap: Tap, stop: threading.Event) -> None:
    while not stop.wait(0.2):
        for kind in ("allocate", "sim"):
            tap.publish(tap.keys.heartbeat(kind), m.Heartbeat(process=kind, process_kind=kind))


@pytest.mark.parametrize("broken", [True, False])
def test_a_task_no_live_process_holds_raises_an_alarm_and_is_acted_on(chemlab, tmp_path, monkeypatch, broken):
    """Allocator and simulator up, neither holds the task nor knows its end: infer again, or let go."""
    monkeypatch.setattr(reconcile, "UNHELD_AFTER", 1.0)
    monkeypatch.setattr(reconcile, "CHECK_PERIOD", 0.2)
    fine = [] if broken else [m.ResourceReading(region="p1", resource="water", amount=8.0, seq=1, source="sim")]
    _missed_it(chemlab, tmp_path, m.stamp(_task(chemlab, "p1", FORMULA), "infer"), readings=fine)
    hub = MemoryHub()
    tap = Tap(hub, "chemlab")
    infer = build("infer", chemlab, hub, state_dir=tmp_path)
    stop = threading.Event()
    with running(infer):
        tap.drain(1.5)  # nobody beating: their silence says nothing, the task stays out
        assert "t1" in infer.tasks and infer.reconciler.raised == 0
        beating = threading.Thread(target=_beat, args=(tap, stop), daemon=True)
        beating.start()
        try:
            assert _until(lambda: infer.reconciler.raised == 1, timeout=10)
            assert infer.status().startswith("stuck: task t1 for p1 is held by no live process")
            if broken:
                again = tap.wait(lambda x: isinstance(x, m.VerifiedTask) and x.region == "p1" and x.id != "t1")
                assert again.violation_id == "v1" and infer.handling["p1"].task_id == again.id
            else:
                assert _until(lambda: "p1" not in infer.handling)
                tap.drain(0.5)
                assert not [t for t in tap.of(m.VerifiedTask) if t.id != "t1"]
        finally:
            stop.set()
            beating.join()
    assert infer.reconciler.raised == 1  # once per task


def test_holders_answer_the_regions_asked_for_and_keep_the_latest_ends():
    keys = Keys("chemlab")
    states = reconcile.TaskStates(keys, per_region=2)
    for i in range(3):
        states.end(m.ExecutionProgress(task_id=f"t{i}", region="p1", status="completed"))
    assert not states.end(m.ExecutionProgress(task_id="t2", region="p1", status="completed"))  # known
    states.end(m.TaskFailed(task_id="f1", region="p2", reason="infeasible"))
    states.hold([m.AllocationPlan(task_id="t9", region="p3", visits=["p3"], robots=["r1"], issue=_issue())])
    decoder = m.Decoder()
    p1 = [decoder.decode(p) for _, p in states.answer(keys.holding("p1"))]
    assert sorted(x.task_id for x in p1) == ["t1", "t2"]  # t0 is the oldest of p1: gone
    assert [k for k, _ in states.answer(keys.holding())] == [keys.holding(r) for r in ("p3", "p1", "p1", "p2")]
    again = reconcile.TaskStates(keys)
    again.restore(states.journal())
    assert again.ended("f1", "p2") is not None and again.ended("t0", "p1") is None


def _issue() -> m.IssueData:
    from mrta.core.loader import load_world
    from tests.conftest import CHEMLAB

    world = load_world(CHEMLAB)
    return m.IssueData.of(describe(world, world.initial_state(), "p1"))
