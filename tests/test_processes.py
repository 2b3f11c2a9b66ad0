"""Each process on the in-memory bus, in threads of this test (no router, no subprocess)."""

from __future__ import annotations

import queue
import re
import threading
import time
from collections.abc import Callable, Iterator
from contextlib import contextmanager, suppress

from mrta.core.loader import world_from_toml
from mrta.runtime import messages as m
from mrta.runtime.bus import MemoryBus, MemoryHub
from mrta.runtime.keys import Keys
from mrta.runtime.process import Process
from tests.conftest import CHEMLAB


class Tap:
    """A test's own view of the bus: every decoded message on the site, in arrival order."""

    def __init__(self, hub: MemoryHub, site: str) -> None:
        self.bus = MemoryBus(hub)
        self.keys = Keys(site)
        self.q: queue.Queue[tuple[str, m.Message]] = queue.Queue()
        self.seen: list[tuple[str, m.Message]] = []
        decoder = m.Decoder()

        def on(sample):
            msg = decoder.decode(sample.payload)
            if msg is not None:
                self.q.put((sample.key, msg))

        self.bus.subscribe(f"mrta/{site}/**", on)

    def publish(self, key: str, msg: m.Message) -> None:
        self.bus.publish(key, m.encode(m.stamp(msg, "test")))

    def wait(self, pred: Callable[[m.Message], bool], timeout: float = 20.0) -> m.Message:
        for _, msg in self.seen:
            if pred(msg):
                return msg
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            try:
                key, msg = self.q.get(timeout=0.1)
            except queue.Empty:
                continue
            self.seen.append((key, msg))
            if pred(msg):
                return msg
        raise AssertionError("timed out waiting for a message")

    def drain(self, seconds: float) -> None:
        deadline = time.monotonic() + seconds
        while time.monotonic() < deadline:
            with suppress(queue.Empty):
                self.seen.append(self.q.get(timeout=0.05))

    def of(self, kind: type) -> list:
        return [msg for _, msg in self.seen if isinstance(msg, kind)]


@contextmanager
def running(*processes: Process) -> Iterator[None]:
    threads = []
    try:
        for p in processes:
            p.setup()
            t = threading.Thread(target=p.run, name=p.id, daemon=True)
            t.start()
            threads.append(t)
        yield
    finally:
        for p in processes:
            p.stop()
        for t in threads:
            t.join(timeout=5)
        for p in processes:
            p.shutdown()
            p.bus.close()


def without_instrument_carriers():
    """Chemlab without r5 and r6: nobody carries instruments, so p5's shortage cannot be served."""
    text = re.sub(r"\[\[robots\]\]\nid = \"r[56]\"\n(?:[^\[\n].*\n)*", "", CHEMLAB.read_text())
    return world_from_toml(text, "chemlab-no-instruments")


def build(kind: str, world, hub: MemoryHub, **kw) -> Process:
    from mrta.runtime.processes.allocate import AllocateProcess
    from mrta.runtime.processes.infer import InferProcess
    from mrta.runtime.processes.monitor import MonitorProcess
    from mrta.runtime.processes.sim import SimProcess
    from mrta.runtime.processes.supervise import SuperviseProcess

    cls = {
        "monitor": MonitorProcess,
        "infer": InferProcess,
        "allocate": AllocateProcess,
        "sim": SimProcess,
        "supervise": SuperviseProcess,
    }[kind]
    return cls(world, MemoryBus(hub), **kw)


def test_monitor_reports_each_broken_region_once_and_the_verification_state(chemlab):
    hub = MemoryHub()
    tap = Tap(hub, "chemlab")
    with running(build("monitor", chemlab, hub, republish=60.0)):
        state = tap.wait(lambda x: isinstance(x, m.VerificationState))
        assert not state.verified and set(state.violated) == {"p1", "p2", "p3", "p4", "p5"}
        tap.drain(1.5)  # several periodic evaluations
        violations = tap.of(m.Violation)
        assert sorted(v.region for v in violations) == ["p1", "p2", "p3", "p4", "p5"]
        p1 = next(v for v in violations if v.region == "p1")
        assert p1.issue.deficits == {"water": 5.0} and p1.state["p7"]["water"] == 4.0
        # A sensor restores p1: the monitor forgets it (no task was under way).
        tap.publish(tap.keys.resource("p1", "test"), m.ResourceReading(region="p1", resource="water", amount=9.0))
        tap.wait(lambda x: isinstance(x, m.VerificationState) and "p1" not in x.violated and "p1" not in x.pending)


def test_monitor_ignores_an_older_reading_from_the_same_source(chemlab):
    hub = MemoryHub()
    tap = Tap(hub, "chemlab")
    monitor = build("monitor", chemlab, hub)
    with running(monitor):
        tap.publish(
            tap.keys.resource("p1", "test"), m.ResourceReading(region="p1", resource="water", amount=9.0, seq=5)
        )
        tap.publish(
            tap.keys.resource("p1", "test"), m.ResourceReading(region="p1", resource="water", amount=3.0, seq=4)
        )
        tap.wait(lambda x: isinstance(x, m.VerificationState) and x.readings["p1"]["water"] == 9.0)
        tap.drain(0.3)
        assert tap.of(m.VerificationState)[-1].readings["p1"]["water"] == 9.0


def test_infer_turns_a_violation_into_one_verified_task_even_when_repeated(chemlab):
    from mrta.core.issue import describe

    hub = MemoryHub()
    tap = Tap(hub, "chemlab")
    issue = describe(chemlab, chemlab.initial_state(), "p1")
    v = m.Violation(id="v1", region="p1", issue=m.IssueData.of(issue), state=chemlab.initial_state())
    with running(build("infer", chemlab, hub)):
        for _ in range(3):
            tap.publish(tap.keys.violation("p1"), v)
        task = tap.wait(lambda x: isinstance(x, m.VerifiedTask))
        tap.drain(0.5)
        assert len(tap.of(m.VerifiedTask)) == 1
        assert task.violation_id == "v1" and "p1" in task.formula and task.required == {"carry_water": 5.0}
        # The open task is answered to a restarted allocator.
        replies = tap.bus.query(tap.keys.task())
        assert [(r.key, m.Decoder().decode(r.payload).id) for r in replies] == [(tap.keys.task("p1"), task.id)]


def _task(world, region: str, formula: str, task_id: str = "t1") -> m.VerifiedTask:
    from mrta.core.issue import describe

    issue = describe(world, world.initial_state(), region)
    return m.VerifiedTask(
        id=task_id,
        violation_id="v1",
        region=region,
        formula=formula,
        issue=m.IssueData.of(issue),
        required=issue.required(world),
    )


def test_allocator_plans_a_task_and_reallocates_the_rest_when_a_robot_fails(chemlab):
    hub = MemoryHub()
    tap = Tap(hub, "chemlab")
    with running(build("allocate", chemlab, hub, allocator="ortools")):
        tap.publish(tap.keys.task("p1"), _task(chemlab, "p1", "F(p6 & F(p7 & F p1))"))
        plan = tap.wait(lambda x: isinstance(x, m.AllocationPlan))
        assert plan.visits == ["p6", "p7", "p1"] and plan.revision == 0
        assert sum(plan.capabilities[r].get("carry_water", 0) for r in plan.robots) >= 5.0
        # The team has made its first visit, then one of its robots fails.
        tap.publish(tap.keys.progress("t1"), m.ExecutionProgress(task_id="t1", status="visited", visited=["p6"]))
        lost = plan.robots[0]
        time.sleep(0.1)
        tap.publish(tap.keys.robot_failure(lost), m.RobotFailure(robot=lost, reason="battery"))
        again = tap.wait(lambda x: isinstance(x, m.AllocationPlan) and x.revision == 1)
        assert lost not in again.robots
        assert again.visits == ["p7", "p1"] and again.done == ["p6"] and again.task_visits == ["p6", "p7", "p1"]
        assert sum(again.capabilities[r].get("carry_water", 0) for r in again.robots) >= 5.0


def test_a_robot_lost_after_the_last_visit_gets_a_revision_round_the_whole_sequence(chemlab):
    """The survivors made every visit but delivered only their shares: the executor holds the
    task for a revision, which must come (going round again), not silence until it gives up."""
    hub = MemoryHub()
    tap = Tap(hub, "chemlab")
    with running(build("allocate", chemlab, hub, allocator="ortools", silence_timeout=60.0)):
        tap.publish(tap.keys.task("p1"), _task(chemlab, "p1", "F(p6 & F(p7 & F p1))"))
        plan = tap.wait(lambda x: isinstance(x, m.AllocationPlan))
        every = m.ExecutionProgress(
            task_id="t1", status="visited", visited=["p6", "p7", "p1"], delivered={"water": 2.5}
        )
        tap.publish(tap.keys.progress("t1"), every)
        time.sleep(0.1)
        lost = plan.robots[0]
        tap.publish(tap.keys.robot_failure(lost), m.RobotFailure(robot=lost, reason="battery"))
        again = tap.wait(lambda x: isinstance(x, m.AllocationPlan) and x.revision == 1)
        assert lost not in again.robots and again.done == [] and again.task_visits == ["p6", "p7", "p1"]
        assert again.visits == ["p6", "p7", "p1"]
        assert sum(again.capabilities[r].get("carry_water", 0) for r in again.robots) >= 2.5


def _until(pred: Callable[[], bool], timeout: float = 10.0) -> bool:
    deadline = time.monotonic() + timeout
    while not pred():
        if time.monotonic() > deadline:
            return False
        time.sleep(0.05)
    return True


def test_a_restarted_allocator_takes_its_view_of_the_fleet_from_the_simulator(chemlab):
    hub = MemoryHub()
    tap = Tap(hub, "chemlab")
    with running(build("sim", chemlab, hub, speedup=2.0)):  # slow: the task outlasts the restart
        with running(build("allocate", chemlab, hub)):
            tap.publish(tap.keys.task("p1"), _task(chemlab, "p1", "F(p6 & F(p7 & F p1))"))
            plan = tap.wait(lambda x: isinstance(x, m.AllocationPlan))
        # While the allocator is down, a robot of the running plan breaks.
        lost = plan.robots[0]
        tap.publish(tap.keys.robot_failure(lost), m.RobotFailure(robot=lost, reason="battery"))
        tap.wait(lambda x: isinstance(x, m.RobotState) and x.robot == lost and x.status == "failed")
        again = build("allocate", chemlab, hub)
        with running(again):
            # The simulator says the robot is failed: the recovered plan is reallocated.
            revised = tap.wait(lambda x: isinstance(x, m.AllocationPlan) and x.revision == 1)
            assert lost not in revised.robots and again.failed == {lost}
            tap.publish(tap.keys.command("fleet"), m.SupervisorCommand(action="repair_robot", robot=lost))
            tap.wait(lambda x: isinstance(x, m.RobotState) and x.robot == lost and x.status == "idle")
            assert _until(lambda: not again.failed), again.status()


def test_a_working_state_from_the_simulator_clears_an_earlier_failure(chemlab):
    hub = MemoryHub()
    tap = Tap(hub, "chemlab")
    allocate = build("allocate", chemlab, hub, silence_timeout=60.0)  # no simulator here to report states
    with running(allocate):
        tap.publish(tap.keys.task("p1"), _task(chemlab, "p1", "F(p6 & F(p7 & F p1))"))
        plan = tap.wait(lambda x: isinstance(x, m.AllocationPlan))
        lost = plan.robots[0]
        tap.publish(tap.keys.robot_failure(lost), m.RobotFailure(robot=lost, reason="battery"))
        tap.wait(lambda x: isinstance(x, m.AllocationPlan) and x.revision == 1)
        assert _until(lambda: allocate.failed == {lost})
        # The simulator, the authority on robot status, applies the report, then (repaired) has
        # it moving on its old task again. (A state it sent before applying the report would
        # say nothing: tests/test_recovery.py.)
        for seq, status in ((1, "failed"), (2, "moving")):
            state = m.RobotState(robot=lost, status=status, position=(1.0, 1.0), task_id="t1", seq=seq, epoch=1)
            tap.publish(tap.keys.robot_state(lost), state)
        assert _until(lambda: not allocate.failed), allocate.status()
        assert "failed robots 0" in allocate.status()
        # Not failed, but busy until the simulator frees it: no new plan may take it yet.
        assert lost in allocate._busy()


def test_allocator_sends_an_uncoverable_task_back_to_inference():
    world = without_instrument_carriers()
    assert {r.id for r in world.robots} == {"r1", "r2", "r3", "r4", "r7"}
    hub = MemoryHub()
    tap = Tap(hub, "chemlab")
    with running(build("allocate", world, hub)):
        tap.publish(tap.keys.task("t5"), _task(world, "p5", "F(p1 & F p5)", "t5"))
        failed = tap.wait(lambda x: isinstance(x, m.TaskFailed))
        assert failed.task_id == "t5" and "carry_instruments" in failed.detail
        assert not tap.of(m.AllocationPlan)


def test_every_process_counts_garbage_and_keeps_working(chemlab):
    hub = MemoryHub()
    tap = Tap(hub, "chemlab")
    # The sim first, as in the launch file: a plan published before it subscribes would be lost.
    procs = [build("sim", chemlab, hub, speedup=400.0)]
    procs += [build(k, chemlab, hub) for k in ("monitor", "infer", "allocate", "supervise")]
    with running(*procs):
        for key in tap.keys.every_key():
            for junk in (b"\xc1\xc1", b"\x93\x01\x02\x03", b'{"kind": "Violation"}', b"\x00" * (m.MAX_SIZE + 1)):
                tap.bus.publish(key, junk)
        hub.flush()
        time.sleep(0.3)
        for p in procs:
            assert p.decoder.dropped_total > 0, p.kind
        # Still working: the site is verified after the repairs.
        tap.wait(lambda x: isinstance(x, m.VerificationState) and x.verified, timeout=60)


def test_the_whole_loop_on_the_memory_bus_ends_verified(chemlab):
    hub = MemoryHub()
    tap = Tap(hub, "chemlab")
    procs = [
        build("sim", chemlab, hub, speedup=400.0),
        build("monitor", chemlab, hub),
        build("infer", chemlab, hub),
        build("allocate", chemlab, hub),
    ]
    with running(*procs):
        final = tap.wait(lambda x: isinstance(x, m.VerificationState) and x.verified, timeout=60)
    for region in chemlab.regions:
        assert not region.violations(final.readings[region.id]), region.id
    completed = [p.task_id for p in tap.of(m.ExecutionProgress) if p.status == "completed"]
    assert len(completed) == len(set(completed)) >= 5


def test_supervisor_turns_a_failsafe_into_standby_and_a_human_request(chemlab):
    hub = MemoryHub()
    tap = Tap(hub, "chemlab")
    with running(build("supervise", chemlab, hub)):
        tap.publish(
            tap.keys.failsafe("p1"), m.FailSafe(violation_id="v1", region="p1", standby="p0", message="gave up")
        )
        command = tap.wait(lambda x: isinstance(x, m.SupervisorCommand))
        human = tap.wait(lambda x: isinstance(x, m.HumanInterventionRequest))
        health = tap.wait(lambda x: isinstance(x, m.Health) and x.failsafes == 1)
    assert (command.action, command.region) == ("standby", "p0")
    assert human.region == "p1" and human.message == "gave up"
    assert "supervise" in health.processes


def test_infer_falls_back_to_the_failsafe_after_repeated_infeasibility():
    world = without_instrument_carriers()
    hub = MemoryHub()
    tap = Tap(hub, "chemlab")
    with running(
        build("monitor", world, hub),
        build("infer", world, hub),
        build("allocate", world, hub),
        build("supervise", world, hub),
    ):
        fs = tap.wait(lambda x: isinstance(x, m.FailSafe) and x.region == "p5", timeout=30)
        tap.wait(lambda x: isinstance(x, m.HumanInterventionRequest) and x.region == "p5")
    assert fs.standby == "p0"
    # The allocator's reason went back to inference as feedback, and is in the fail-safe.
    # (No simulator runs here, so on a loaded machine other tasks' robots may go silent and
    # fail too; only p5's failure is this test's business.)
    failed = [f for f in tap.of(m.TaskFailed) if f.region == "p5"]
    assert len(failed) == 1
    assert "carry_instruments" in failed[0].detail
    assert "carry_instruments" in fs.message


def test_the_allocate_process_imports_the_residue_solver_before_its_first_plan():
    # In a fresh interpreter: this one may have imported CP-SAT already.
    import subprocess
    import sys

    code = (
        "import sys\n"
        "from mrta.core.loader import load_world\n"
        "from mrta.runtime.bus import MemoryBus, MemoryHub\n"
        "from mrta.runtime.processes.allocate import AllocateProcess\n"
        f"world = load_world({str(CHEMLAB)!r})\n"
        "assert 'ortools.sat.python.cp_model' not in sys.modules\n"
        "AllocateProcess(world, MemoryBus(MemoryHub()))\n"
        "print('ortools.sat.python.cp_model' in sys.modules)\n"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    assert out.returncode == 0, out.stderr
    assert out.stdout.strip() == "True"
