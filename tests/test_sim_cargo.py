"""Cargo on a robot that breaks down (docs/semantics.md): recovered by the next team, or lost.

Both at the bridge (the PyBullet engine behind the ``sim`` process, driven by hand) and
through the allocator on the in-memory bus. Every progress message must balance:
loaded = delivered + removed + lost + carried.
"""

from __future__ import annotations

import pytest

from mrta.core.issue import describe
from mrta.runtime import messages as m
from mrta.runtime.bus import MemoryBus, MemoryHub
from mrta.runtime.processes.allocate import Job
from mrta.runtime.processes.sim import SimProcess
from mrta.runtime.pybullet_sim import EventKind, PyBulletSimulator
from mrta.runtime.pybullet_sim.bridge import BusBridge
from tests.test_processes import Tap, _task, build, running


def _plan(world, region, visits, robots, revision=0):
    issue = describe(world, world.initial_state(), region)
    return m.AllocationPlan(
        task_id="t1",
        revision=revision,
        region=region,
        visits=visits,
        robots=robots,
        issue=m.IssueData.of(issue),
        task_visits=visits,
    )


def _balanced(p: m.ExecutionProgress) -> bool:
    """loaded = delivered + removed + lost + carried, resource by resource."""
    names = {*p.loaded, *p.delivered, *p.removed, *p.lost, *p.carried}
    return all(
        p.loaded.get(r, 0.0)
        == pytest.approx(p.delivered.get(r, 0.0) + p.removed.get(r, 0.0) + p.lost.get(r, 0.0) + p.carried.get(r, 0.0))
        for r in names
    )


def _pump_until(bridge, out, pred, limit=900.0):
    while not any(pred(x) for _, x in out):
        assert bridge.sim.time < limit, "the simulation never got there"
        out += bridge.pump(0.5)


def _progress(out):
    return [x for _, x in out if isinstance(x, m.ExecutionProgress)]


def _ended(x):
    return isinstance(x, m.ExecutionProgress) and x.status in {"completed", "aborted"}


@pytest.fixture
def bridge(chemlab):
    with PyBulletSimulator(chemlab) as sim:
        yield BusBridge(chemlab, sim, revision_wait=30.0)


def _strand_r7(chemlab, bridge, out):
    """r7 alone on p1 (p6 -> p7 -> p1, 5 L: 4 from the reservoir, 1 recycled) breaks down full."""
    bridge.on_plan(_plan(chemlab, "p1", ["p6", "p7", "p1"], ["r7"]))
    _pump_until(bridge, out, lambda x: isinstance(x, m.RobotState) and x.robot == "r7" and x.cargo.get("water") == 5)
    assert bridge.fail_robot("r7", "test: battery")
    out += bridge.pump(0.5)
    broken = [x for _, x in out if isinstance(x, m.RobotState) and x.robot == "r7"][-1]
    # The stranded cargo is part of the site state: on the failed robot's state, where it stopped.
    assert broken.status == "failed" and broken.cargo == pytest.approx({"water": 5.0})
    return broken


def _resumed(world, sim: PyBulletSimulator, amounts, robots, sim_time: float) -> BusBridge:
    """The next simulator life, resumed from what the last one held (as its journal keeps it)."""
    bridge = BusBridge(world, sim, revision_wait=30.0)
    for region, held in amounts.items():
        for resource, amount in held.items():
            bridge.set_amount(region, resource, amount, "resumed")
    bridge.restore(sim_time, robots)
    return bridge


def test_the_next_team_recovers_a_broken_robots_cargo_and_no_supplier_is_drained_twice(chemlab, bridge):
    out: list = []
    _strand_r7(chemlab, bridge, out)
    before = bridge.sim.readings()
    assert before["p7"]["water"] == pytest.approx(0.0) and before["p6"]["wastewater"] == pytest.approx(38.75)
    bridge.on_plan(_plan(chemlab, "p1", ["p6", "p7", "p1"], ["r1", "r2"], revision=1))
    _pump_until(bridge, out, _ended)
    done = _progress(out)[-1]
    assert (done.status, done.revision) == ("completed", 1)
    assert done.recovered == pytest.approx({"water": 5.0}) and done.lost == {} and done.carried == {}
    assert done.loaded == pytest.approx({"water": 5.0}) and done.delivered == pytest.approx({"water": 5.0})
    assert all(_balanced(p) for p in _progress(out))
    after = bridge.sim.readings()
    # The region got what it lacked, and the suppliers gave it once: nothing was loaded again.
    assert after["p1"]["water"] == pytest.approx(8.0)
    assert after["p7"]["water"] == pytest.approx(0.0) and after["p6"]["wastewater"] == pytest.approx(38.75)
    assert bridge.sim.robot("r7").cargo == {} and bridge.sim.collisions == 0  # beside it, not into it
    picked = [e for e in bridge.sim.events if e.kind is EventKind.CARGO_RECOVERED]
    assert sum(e.amount for e in picked) == pytest.approx(5.0) and {e.robot for e in picked} <= {"r1", "r2"}


def test_cargo_still_stranded_when_the_task_ends_is_reported_lost(chemlab, bridge):
    out: list = []
    _strand_r7(chemlab, bridge, out)
    # No revision comes (the allocator found nobody): the task is aborted, its cargo written off.
    _pump_until(bridge, out, _ended)
    aborted = _progress(out)[-1]
    assert aborted.status == "aborted"
    assert aborted.lost == pytest.approx({"water": 5.0}) and aborted.carried == {}
    assert aborted.loaded == pytest.approx({"water": 5.0}) and aborted.delivered == {}
    assert all(_balanced(p) for p in _progress(out))
    assert [e.amount for e in bridge.sim.events if e.kind is EventKind.CARGO_LOST] == [pytest.approx(5.0)]
    # A repaired robot works again and carries nothing it could deliver twice.
    assert bridge.repair_robot("r7") and bridge.sim.robot("r7").cargo == {}
    assert bridge.robot_states()[6].status == "idle"


def test_a_team_without_room_recovers_what_it_can_and_the_rest_is_lost(chemlab, bridge):
    out: list = []
    _strand_r7(chemlab, bridge, out)
    bridge.on_plan(_plan(chemlab, "p1", ["p6", "p7", "p1"], ["r2"], revision=1))  # carry_water 3 of 5
    _pump_until(bridge, out, _ended)
    done = _progress(out)[-1]
    assert done.recovered == pytest.approx({"water": 3.0}) and done.lost == pytest.approx({"water": 2.0})
    assert done.delivered == pytest.approx({"water": 3.0}) and _balanced(done)
    # Recovery comes first: r2 loaded nothing more at the suppliers (it had no room left).
    assert done.loaded == pytest.approx({"water": 5.0}) and bridge.sim.readings()["p1"]["water"] == pytest.approx(6.0)


def test_a_surplus_on_a_broken_robot_is_taken_on_to_the_acceptor(chemlab, bridge):
    out: list = []
    bridge.on_plan(_plan(chemlab, "p2", ["p2", "p6"], ["r1"]))  # 4 L of excess water to the wastewater area
    _pump_until(bridge, out, lambda x: isinstance(x, m.RobotState) and x.robot == "r1" and x.cargo.get("water") == 4)
    assert bridge.fail_robot("r1", "test")
    bridge.on_plan(_plan(chemlab, "p2", ["p2", "p6"], ["r7"], revision=1))
    _pump_until(bridge, out, _ended)
    done = _progress(out)[-1]
    assert done.status == "completed" and done.recovered == pytest.approx({"water": 4.0})
    assert done.removed == pytest.approx({"water": 4.0}) and done.lost == {} and _balanced(done)
    state = bridge.sim.readings()
    assert state["p2"]["water"] == pytest.approx(10.0) and state["p6"]["water"] == pytest.approx(4.0)


def test_through_the_allocator_a_failure_mid_repair_drains_no_supplier_beyond_the_repair(chemlab):
    """The allocator's revision plus the engine's recovery: the same supplies as a fault-free run."""
    hub = MemoryHub()
    tap = Tap(hub, "chemlab")
    bridge = BusBridge(chemlab, PyBulletSimulator(chemlab, time_factor=20.0), revision_wait=60.0)
    sim = SimProcess(chemlab, MemoryBus(hub), speedup=20.0, engine=bridge)
    with running(sim, build("allocate", chemlab, hub)):
        tap.publish(tap.keys.task("p1"), _task(chemlab, "p1", "F(p6 & F(p7 & F p1))"))
        plan = tap.wait(lambda x: isinstance(x, m.AllocationPlan) and x.revision == 0)
        full = tap.wait(lambda x: isinstance(x, m.RobotState) and x.robot in plan.robots and x.cargo, timeout=30)
        tap.publish(tap.keys.robot_failure(full.robot), m.RobotFailure(robot=full.robot, reason="test: battery"))
        again = tap.wait(lambda x: isinstance(x, m.AllocationPlan) and x.revision == 1)
        done = tap.wait(_ended, timeout=60)
        tap.drain(0.3)
        final = bridge.amounts()
    assert full.robot not in again.robots
    assert done.status == "completed" and _balanced(done) and done.lost == {}
    assert done.delivered == pytest.approx({"water": 5.0})
    assert final["p1"]["water"] == pytest.approx(8.0)
    # Fault-free, this repair takes the reservoir's 4 L and recycles 1 L (1.25 L of wastewater).
    assert final["p7"]["water"] == pytest.approx(0.0) and final["p6"]["wastewater"] == pytest.approx(38.75)
    assert all(_balanced(p) for p in tap.of(m.ExecutionProgress))


def test_the_allocator_reallocates_only_what_is_still_needed(chemlab):
    allocate = build("allocate", chemlab, MemoryHub())
    task = _task(chemlab, "p3", "F(p6 & F(p2 & F(p7 & F p3)))")
    allocate.jobs["t1"] = job = Job(task=task)
    assert allocate._still_needed(job) == pytest.approx({"carry_water": 8.0, "carry_reagent": 8.0})
    allocate.on_progress(
        m.ExecutionProgress(task_id="t1", region="p3", status="visited", visited=["p6"], delivered={"water": 3.0}),
        "",
    )
    assert allocate._still_needed(job) == pytest.approx({"carry_water": 5.0, "carry_reagent": 8.0})
    allocate.on_progress(
        m.ExecutionProgress(task_id="t1", region="p3", status="visited", delivered={"water": 8.0, "reagent": 8.0}),
        "",
    )
    assert allocate._still_needed(job) == {}


def test_a_restarted_simulator_puts_the_cargo_back_on_board_and_loads_nothing_twice(chemlab):
    """What the sim process's journal keeps (amounts, robot states, running plans) is enough:
    the next life resumes the plan with the cargo its robots had, not a second load."""
    import msgspec

    out: list = []
    with PyBulletSimulator(chemlab) as first:
        life = BusBridge(chemlab, first, revision_wait=30.0)
        life.on_plan(_plan(chemlab, "p1", ["p6", "p7", "p1"], ["r7"]))
        _pump_until(life, out, lambda x: isinstance(x, m.RobotState) and x.robot == "r7" and x.cargo.get("water") == 5)
        amounts, robots, plans, t = life.amounts(), life.robot_states(), life.plans(), life.sim_time
    # SIGKILL here; the next life:
    assert [r.cargo for r in robots if r.robot == "r7"] == [{"water": 5.0}]
    with PyBulletSimulator(chemlab) as second:
        bridge = _resumed(chemlab, second, amounts, robots, t)
        (plan,) = plans
        bridge.on_plan(msgspec.structs.replace(plan, visits=["p1"]))
        out = []
        _pump_until(bridge, out, _ended, limit=t + 600)
        done = _progress(out)[-1]
        final = bridge.amounts()
    assert done.status == "completed" and _balanced(done) and done.lost == {}
    assert done.delivered == pytest.approx({"water": 5.0}) and final["p1"]["water"] == pytest.approx(8.0)
    assert final["p7"]["water"] == pytest.approx(0.0) and final["p6"]["wastewater"] == pytest.approx(38.75)


def test_cargo_stranded_before_a_restart_is_recovered_after_it(chemlab):
    import msgspec

    out: list = []
    with PyBulletSimulator(chemlab) as first:
        life = BusBridge(chemlab, first, revision_wait=30.0)
        broken = _strand_r7(chemlab, life, out)
        amounts, robots, plans, t = life.amounts(), life.robot_states(), life.plans(), life.sim_time
    assert broken.task_id == "t1"  # a broken robot stays on the task it holds cargo for
    with PyBulletSimulator(chemlab) as second:
        bridge = _resumed(chemlab, second, amounts, robots, t)
        (plan,) = plans
        bridge.on_plan(msgspec.structs.replace(plan, revision=1, robots=["r1", "r2"]))
        assert str(second.robot("r7").status) == "failed" and second.robot("r7").cargo == {"water": 5.0}
        out = []
        _pump_until(bridge, out, _ended, limit=t + 600)
        done, final = _progress(out)[-1], bridge.amounts()
    assert done.status == "completed" and done.recovered == pytest.approx({"water": 5.0}) and _balanced(done)
    assert final["p1"]["water"] == pytest.approx(8.0) and final["p6"]["wastewater"] == pytest.approx(38.75)


def test_two_repairs_planned_on_the_same_reservoir_do_not_both_count_on_its_water(chemlab, bridge):
    """p3's and p1's repairs are inferred from the same readings, and both visit the reservoir
    p7 (4 L). Started together, the second is planned on what the first has not claimed: both
    complete, and the site ends as a fault-free run (4 L from p7, the rest recycled at p6)."""
    import msgspec

    p3 = msgspec.structs.replace(_plan(chemlab, "p3", ["p6", "p2", "p7", "p3"], ["r3", "r6", "r7"]), task_id="t3")
    p1 = msgspec.structs.replace(_plan(chemlab, "p1", ["p6", "p7", "p1"], ["r1", "r2"]), task_id="t1")
    bridge.on_plan(p3)
    bridge.on_plan(p1)
    out: list = []
    ends = lambda: {x.task_id: x.status for x in _progress(out) if _ended(x)}  # noqa: E731
    while len(ends()) < 2:
        assert bridge.sim.time < 900, "the simulation never got there"
        out += bridge.pump(0.5)
    assert ends() == {"t1": "completed", "t3": "completed"}, [x.detail for x in _progress(out) if _ended(x)]
    final = bridge.sim.readings()
    assert final["p1"]["water"] == pytest.approx(8.0) and final["p3"]["water"] == pytest.approx(16.0)
    assert final["p7"]["water"] == pytest.approx(0.0) and final["p6"]["wastewater"] == pytest.approx(28.75)
    assert all(_balanced(p) for p in _progress(out))
