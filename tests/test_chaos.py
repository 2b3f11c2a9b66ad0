"""The chaos soak (issue 20, item 6): its checks can fail, and a 3-minute soak keeps every invariant."""

from __future__ import annotations

import msgspec
import pytest

from mrta.runtime import messages as m
from mrta.runtime.bench import chaos as chaos_bench


def _checker(chemlab) -> chaos_bench.Checker:
    return chaos_bench.Checker(chemlab, chaos_bench.Counts(minutes=0.0, seed=0))


def _feed(checker: chaos_bench.Checker, msg: m.Message, now: float = 0.0, sent: float = 100.0) -> None:
    checker.take(m.encode(msgspec.structs.replace(msg, sent=sent, source="test")), "", now)


def test_each_invariant_breach_is_caught(chemlab):
    c = _checker(chemlab)
    fine = chemlab.initial_state()
    fine.update({"p1": {"water": 8.0}, "p2": {"water": 10.0}, "p3": {"water": 16.0, "reagent": 16.0}})
    fine.update({"p4": {"water": 6.0, "reagent": 10.0, "instruments": 6.0}, "p5": {"instruments": 4.0}})
    # Verified by readings that break p1.
    _feed(c, m.VerificationState(verified=True, suffix_cycles=2, readings={**fine, "p1": {"water": 3.0}}))
    # Verified while the site's latest readings (10 s older than the state) break p2.
    _feed(c, m.ResourceReading(region="p2", resource="water", amount=14.0), sent=90.0)
    _feed(c, m.VerificationState(verified=True, suffix_cycles=2, readings=fine), sent=100.0)
    assert [f.split(" is ")[0] for f in c.counts.false_verified] == ["verified while p1", "verified while p2"]
    # Two tasks of one region executing at once, and one task whose completion changed.
    _feed(c, m.Violation(id="v1", region="p1", issue=m.IssueData(region="p1")), now=0.0)
    for task in ("t1", "t2"):
        _feed(c, m.ExecutionProgress(task_id=task, region="p1", status="started"), now=1.0)
    done = {"delivered": {"water": 5.0}, "loaded": {"water": 5.0}}
    for task in ("t1", "t2"):
        _feed(c, m.ExecutionProgress(task_id=task, region="p1", status="completed", **done), now=2.0)
    _feed(c, m.ExecutionProgress(task_id="t3", region="p1", status="started"), now=3.0)  # after both: fine
    again = {"delivered": {"water": 9.0}, "loaded": {"water": 9.0}}
    _feed(c, m.ExecutionProgress(task_id="t1", region="p1", status="completed", **again), now=4.0)
    assert c.counts.twice == [
        "p1: tasks t1 and t2 executing at once",
        "task t1 completed twice: (0.0, {'water': 5.0}, {}) then (0.0, {'water': 9.0}, {})",
    ]
    assert c.counts.repaired == 1
    # Cargo that vanished.
    _feed(c, m.ExecutionProgress(task_id="t3", region="p3", status="visited", loaded={"water": 5.0}, carried={}))
    assert c.counts.cargo == ["t3 visited: water loaded 5 but accounted 0"]
    # A violation nobody repairs within the bound.
    _feed(c, m.Violation(id="v4", region="p4", issue=m.IssueData(region="p4")), now=0.0)
    c.check_bounds(chaos_bench.REPAIR_BOUND + 1.0)
    c.check_bounds(chaos_bench.REPAIR_BOUND + 2.0)  # flagged once
    assert c.counts.unrepaired == [f"p4 (v4) open for {chaos_bench.REPAIR_BOUND + 1:.0f} s"]
    assert len(c.counts.broken()) == 6


def test_a_seed_gives_the_same_faults():
    import random

    a, b = random.Random(5), random.Random(5)
    assert [chaos_bench.draw(a) for _ in range(20)] == [chaos_bench.draw(b) for _ in range(20)]


@pytest.mark.slow
@pytest.mark.integration
def test_a_three_minute_soak_keeps_every_invariant():
    # Seed 5: two at once, a power cut, a freeze, kills, a second power cut within 3 minutes.
    counts = chaos_bench.soak(3.0, seed=5)
    assert not counts.broken(), counts.text()
    assert counts.faults["power-cut"] >= 1 and sum(counts.faults.values()) >= 6, counts.text()
    assert counts.violations >= 10 and counts.repaired >= 5, counts.text()
