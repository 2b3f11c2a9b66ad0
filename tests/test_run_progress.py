"""`mrta run` reports progress on long runs from what it hears on the bus."""

from __future__ import annotations

from mrta.runtime import messages as m
from mrta.runtime.bus.memory import MemoryBus, MemoryHub
from mrta.runtime.keys import Keys
from mrta.runtime.run import RunWatcher

ISSUE = m.IssueData(region="p1", deficits={"water": 5.0})


def test_progress_line_counts_repairs_and_names_broken_regions(chemlab):
    hub = MemoryHub()
    watcher, sender = RunWatcher(chemlab, MemoryBus(hub)), MemoryBus(hub)
    keys = Keys(chemlab.site.name)
    assert "waiting for the monitor" in watcher.progress()

    def send(key: str, msg: m.Message) -> None:
        sender.publish(key, m.encode(m.stamp(msg, "test")))

    send(
        keys.verification("monitor"),
        m.VerificationState(verified=False, suffix_cycles=2, violated=["p3"], pending=["p1"]),
    )
    send(
        keys.plan("t1"),
        m.AllocationPlan(
            task_id="t1", region="p1", formula="F(p7 & F p1)", visits=["p7", "p1"], robots=["r7"], issue=ISSUE
        ),
    )
    send(
        keys.plan("t2"),
        m.AllocationPlan(
            task_id="t2", region="p3", formula="F(p2 & F p3)", visits=["p2", "p3"], robots=["r3"], issue=ISSUE
        ),
    )
    send(keys.progress("p1"), m.ExecutionProgress(task_id="t1", region="p1", status="completed"))
    hub.flush()
    watcher.pump(0.5)
    line = watcher.progress()
    assert "repairs done 1, running 1, failed 0" in line
    assert "broken: p1, p3" in line

    # "Verified" counts only once the readings heard here agree (the world starts broken).
    send(keys.verification("monitor"), m.VerificationState(verified=True, suffix_cycles=2))
    hub.flush()
    watcher.pump(0.5)
    assert "the monitor says verified, the readings heard do not: p1: water" in watcher.progress()
    for region in chemlab.regions:
        for resource, threshold in region.thresholds.items():
            amount = threshold if threshold > 0 else 0.0
            reading = m.ResourceReading(region=region.id, resource=resource, amount=amount)
            sender.publish(keys.resource(region.id, "sim"), m.encode(m.stamp(reading, "sim")))
    hub.flush()
    watcher.pump(0.5)
    assert watcher.progress().endswith("|  verified")
