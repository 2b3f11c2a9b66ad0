"""The summary counts every completion (issue 20, item 5), the missed one forced deterministically."""

from __future__ import annotations

from mrta.runtime import messages as m
from mrta.runtime.bus import MemoryHub
from mrta.runtime.bus.memory import MemoryBus
from mrta.runtime.processes.reconcile import TaskStates
from mrta.runtime.run import RunWatcher
from tests.test_processes import Tap, _task, _until


def test_a_completion_the_watcher_missed_is_asked_for_before_the_summary(chemlab):
    hub = MemoryHub()
    tap = Tap(hub, "chemlab")
    # The simulator has completed t1; its completion never reaches the watcher (it stops on
    # the verifying readings first), but the holder answers for it.
    holder = MemoryBus(hub)
    states = TaskStates(tap.keys)
    done = m.ExecutionProgress(
        task_id="t1", region="p1", status="completed", robots=["r2"], delivered={"water": 5.0}, sim_time=35.8
    )
    states.end(m.stamp(done, "sim"))
    holder.queryable(tap.keys.holding(), states.answer)
    watcher = RunWatcher(chemlab, MemoryBus(hub))
    tap.publish(tap.keys.task("p1"), _task(chemlab, "p1", "F(p6 & F(p7 & F p1))"))
    verdict = m.VerificationState(verified=True, suffix_cycles=2)
    tap.bus.publish(tap.keys.verification("monitor"), m.encode(m.stamp(verdict, "monitor")))  # the monitor's key
    assert _until(lambda: (watcher.pump(0.05), watcher.claimed and "t1" in watcher.repairs)[1])
    assert "0 repair(s)" in watcher.summary()  # what the run printed before
    assert watcher.catch_up() == 1 and watcher.catch_up() == 0  # once
    summary = watcher.summary()
    assert "1 repair(s), 1 robot(s) used: r2" in summary and "simulated time 35.8 s" in summary
    assert "t1             p1   completed" in summary
    holder.close()
    watcher.bus.close()
