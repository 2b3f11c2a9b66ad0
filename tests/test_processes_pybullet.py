"""The sim process with the PyBullet engine, on the in-memory bus (no router, no subprocess)."""

from __future__ import annotations

import json

import msgspec
import pytest

from mrta.core.issue import describe
from mrta.runtime import messages as m
from mrta.runtime.bus import MemoryBus, MemoryHub
from mrta.runtime.processes.sim import SimProcess
from mrta.runtime.pybullet_sim import PyBulletSimulator
from mrta.runtime.pybullet_sim.bridge import BusBridge
from tests.test_processes import Tap, _task, build, running


def _plan(world, region: str, visits: list[str], robots: list[str], task_id: str = "t1", revision: int = 0):
    issue = describe(world, world.initial_state(), region)
    return m.AllocationPlan(
        task_id=task_id,
        revision=revision,
        region=region,
        formula=_formula(visits),
        visits=visits,
        robots=robots,
        issue=m.IssueData.of(issue),
        task_visits=visits,
    )


def _formula(visits: list[str]) -> str:
    """The sequencing formula of ``visits``: F(a & F(b & F c))."""
    text = visits[-1]
    for v in reversed(visits[:-1]):
        text = f"F({v} & F {text})" if " " not in text else f"F({v} & {text})"
    return text if len(visits) > 1 else f"F {text}"


def _send_plan(tap: Tap, world, plan: m.AllocationPlan) -> None:
    """A plan, after its verified task: the executor runs plans only of tasks it verified."""
    tap.publish(tap.keys.task(plan.region), _task(world, plan.region, plan.formula, plan.task_id))
    tap.publish(tap.keys.plan(plan.region), plan)


def _sim(
    world, hub: MemoryHub, speedup: float = 200.0, revision_wait: float = 60.0, engine: str = "pybullet"
) -> SimProcess:
    if engine != "pybullet":
        return SimProcess(world, MemoryBus(hub), speedup=speedup, engine=engine)
    bridge = BusBridge(world, PyBulletSimulator(world, time_factor=speedup), revision_wait=revision_wait)
    return SimProcess(world, MemoryBus(hub), speedup=speedup, engine=bridge)


def _ended(x: m.Message, task_id: str = "t1") -> bool:
    return isinstance(x, m.ExecutionProgress) and x.task_id == task_id and x.status in {"completed", "aborted"}


@pytest.mark.parametrize("engine", ["pybullet", "kinematic"])
def test_both_engines_execute_a_plan_with_one_message_contract(chemlab, engine):
    hub = MemoryHub()
    tap = Tap(hub, "chemlab")
    sim = _sim(chemlab, hub, engine=engine)
    with running(sim):
        _send_plan(tap, chemlab, _plan(chemlab, "p1", ["p6", "p7", "p1"], ["r1", "r7"]))
        _send_plan(tap, chemlab, _plan(chemlab, "p1", ["p6", "p7", "p1"], ["r1", "r7"]))  # a repeat
        done = tap.wait(_ended)
        tap.drain(0.3)
        assert done.status == "completed" and done.delivered == pytest.approx({"water": 5.0})
        # The completion carries the readings it changed, with the sequence numbers already sent.
        carried = {(r.region, r.resource): r for r in done.readings}
        assert carried[("p1", "water")].amount == pytest.approx(8.0) and carried[("p1", "water")].seq > 0
        progress = [p for p in tap.of(m.ExecutionProgress) if p.task_id == "t1"]
        assert [p.status for p in progress if p.status != "visited"] == ["started", "completed"]
        assert [p.visited[-1] for p in progress if p.status == "visited"] == ["p6", "p7", "p1"]
        ours = [r for r in tap.of(m.ResourceReading) if r.source == sim.id]
        assert [r.seq for r in ours] == sorted(r.seq for r in ours)
        states = [s for s in tap.of(m.RobotState) if s.robot == "r7"]
        assert "moving" in {s.status for s in states} and states[-1].task_id == ""
        # The queryables answer the way the kinematic engine does (what restarted processes ask).
        decoder = m.Decoder()
        readings = [decoder.decode(s.payload) for s in tap.bus.query(tap.keys.resource())]
        p1 = next(r for r in readings if r.region == "p1" and r.resource == "water")
        assert p1.amount == pytest.approx(8.0)
        robots = {decoder.decode(s.payload).robot for s in tap.bus.query(tap.keys.robot_state())}
        assert robots == {r.id for r in chemlab.robots}
        assert tap.bus.query(tap.keys.plan()) == []  # nothing running any more
        # Disturbance: the site changes and the new reading is published.
        tap.publish(
            tap.keys.disturbance("p1", "test"), m.Disturbance(region="p1", resource="water", amount=-2.0, mode="add")
        )
        tap.wait(lambda x: isinstance(x, m.ResourceReading) and x.region == "p1" and x.amount == pytest.approx(6.0))


def test_a_robot_failure_mid_task_is_reallocated_by_the_allocator_and_the_region_restored(chemlab):
    hub = MemoryHub()
    tap = Tap(hub, "chemlab")
    with running(_sim(chemlab, hub, speedup=20.0), build("allocate", chemlab, hub)):
        tap.publish(tap.keys.task("p1"), _task(chemlab, "p1", "F(p6 & F(p7 & F p1))"))
        plan = tap.wait(lambda x: isinstance(x, m.AllocationPlan) and x.revision == 0)
        tap.wait(lambda x: isinstance(x, m.ExecutionProgress) and x.status == "visited")
        lost = plan.robots[0]
        tap.publish(tap.keys.robot_failure(lost), m.RobotFailure(robot=lost, reason="test: battery"))
        tap.wait(lambda x: isinstance(x, m.RobotState) and x.robot == lost and x.status == "failed")
        again = tap.wait(lambda x: isinstance(x, m.AllocationPlan) and x.revision == 1)
        assert lost not in again.robots and again.reason.startswith("reallocation")
        done = tap.wait(_ended, timeout=30)
        tap.drain(0.3)
    assert done.status == "completed" and done.revision == 1
    assert {(r.region, r.resource): r.amount for r in done.readings}[("p1", "water")] >= 8.0 - 1e-6
    statuses = [p.status for p in tap.of(m.ExecutionProgress)]
    assert "aborted" not in statuses and statuses.count("completed") == 1
    assert [p.revision for p in tap.of(m.ExecutionProgress) if p.status == "started"] == [0, 1]


def test_a_revision_waits_for_the_survivors_then_serves_what_is_still_missing(chemlab):
    with PyBulletSimulator(chemlab) as engine:
        bridge = BusBridge(chemlab, engine)
        out = []
        assert bridge.on_plan(_plan(chemlab, "p1", ["p6", "p7", "p1"], ["r1", "r2"])) is not None
        while not any(isinstance(x, m.ExecutionProgress) and x.status == "visited" for _, x in out):
            out += bridge.pump(0.5)
        assert bridge.fail_robot("r2", "test") and not bridge.fail_robot("r2", "again")
        # The survivor r1 still carries its share: the new team starts once it is done. (As the
        # allocator sends it: the visits left, and the task's whole sequence.)
        revision = _plan(chemlab, "p1", ["p7", "p1"], ["r1", "r6"], revision=1)
        revision = msgspec.structs.replace(revision, done=["p6"], task_visits=["p6", "p7", "p1"])
        assert bridge.on_plan(revision) is None
        while not any(_ended(x) for _, x in out) and engine.time < 600:
            out += bridge.pump(0.5)
        progress = [x for _, x in out if isinstance(x, m.ExecutionProgress)]
        assert [(p.status, p.revision) for p in progress if p.status != "visited"] == [
            ("started", 0),
            ("started", 1),
            ("completed", 1),
        ]
        assert engine.readings()["p1"]["water"] >= 8.0 - 1e-6
        # What both engine tasks delivered, summed: the survivor's share and the new team's.
        assert progress[-1].delivered["water"] == pytest.approx(engine.readings()["p1"]["water"] - 3.0)
        assert bridge.plans() == []


def test_a_task_whose_robots_all_failed_is_aborted_when_no_revision_comes(chemlab):
    hub = MemoryHub()
    tap = Tap(hub, "chemlab")
    with running(_sim(chemlab, hub, speedup=100.0, revision_wait=10.0)):
        _send_plan(tap, chemlab, _plan(chemlab, "p1", ["p6", "p7", "p1"], ["r7"]))
        tap.wait(lambda x: isinstance(x, m.ExecutionProgress) and x.status == "started")
        tap.publish(tap.keys.command("fleet"), m.SupervisorCommand(action="fail_robot", robot="r7", reason="test"))
        aborted = tap.wait(_ended)
    assert aborted.status == "aborted"
    remainder = json.loads(aborted.detail)
    assert remainder["failed_robots"] == ["r7"] and remainder["region"] == "p1"


def test_a_plan_for_a_region_already_restored_completes_without_moving_anything(chemlab):
    hub = MemoryHub()
    tap = Tap(hub, "chemlab")
    sim = _sim(chemlab, hub)
    with running(sim):
        # A sensor says p1 has enough water: the engine follows it.
        tap.publish(tap.keys.resource("p1", "test"), m.ResourceReading(region="p1", resource="water", amount=9.0))
        tap.wait(lambda x: isinstance(x, m.ResourceReading) and x.source == sim.id and x.amount == 9.0)
        _send_plan(tap, chemlab, _plan(chemlab, "p1", ["p6", "p7", "p1"], ["r7"]))
        done = tap.wait(_ended)
    assert done.status == "completed" and done.delivered == {} and done.removed == {}
    assert not [p for p in tap.of(m.ExecutionProgress) if p.status == "visited"]


def test_disturbances_standby_and_unknown_plans(chemlab):
    # Every chemlab robot starts beside the standby area p0: move r3 away first, so that
    # "parked at standby" can only hold if the command really drove it back.
    far = (6.0, 4.0)
    world = msgspec.structs.replace(
        chemlab, robots=[msgspec.structs.replace(r, position=far) if r.id == "r3" else r for r in chemlab.robots]
    )
    hub = MemoryHub()
    tap = Tap(hub, "chemlab")
    sim = _sim(world, hub, speedup=20.0)
    with running(sim):
        first = tap.wait(lambda x: isinstance(x, m.RobotState) and x.robot == "r3")
        assert first.position == pytest.approx(far, abs=0.5)
        tap.publish(
            tap.keys.disturbance("p1", "test"), m.Disturbance(region="p1", resource="water", amount=-2.0, mode="add")
        )
        tap.wait(lambda x: isinstance(x, m.ResourceReading) and x.region == "p1" and x.amount == pytest.approx(1.0))
        _send_plan(tap, world, _plan(world, "p1", ["p6", "p1"], ["r99"], task_id="t9"))
        tap.publish(tap.keys.command("fleet"), m.SupervisorCommand(action="standby", region="p0"))
        tap.wait(lambda x: isinstance(x, m.RobotState) and x.robot == "r3" and x.status == "standby", timeout=60)
        tap.drain(1.5)  # there, and parked (every robot's state goes out each second)
    # Parked at the standby area, and the plan naming an unknown robot was never started.
    r3 = [s for s in tap.of(m.RobotState) if s.robot == "r3"][-1]
    assert abs(r3.position[0]) < 2.0 and abs(r3.position[1]) < 2.0 and r3.task_id == ""
    assert not [p for p in tap.of(m.ExecutionProgress) if p.task_id == "t9"]


@pytest.mark.parametrize("engine", ["pybullet", "kinematic"])
def test_both_engines_keep_parked_robots_on_standby_until_a_plan_takes_them(chemlab, engine):
    hub = MemoryHub()
    tap = Tap(hub, "chemlab")
    sim = _sim(chemlab, hub, engine=engine)
    robots = {r.id for r in chemlab.robots}
    p0 = chemlab.region("p0").center

    def parked(s: m.RobotState) -> bool:
        return abs(s.position[0] - p0[0]) < 2.0 and abs(s.position[1] - p0[1]) < 2.0

    with running(sim):
        tap.publish(tap.keys.command("fleet"), m.SupervisorCommand(action="standby", region="p0"))
        latest: dict[str, m.RobotState] = {}

        def all_there(x: m.Message) -> bool:
            if isinstance(x, m.RobotState):
                latest[x.robot] = x
            return set(latest) == robots and all(parked(s) for s in latest.values())

        tap.wait(all_there, timeout=60)
        tap.drain(1.2)  # past the arrival: every robot's state goes out again each second
        latest.update({s.robot: s for s in tap.of(m.RobotState)})
        assert {r: (s.status, s.task_id) for r, s in latest.items()} == {r: ("standby", "") for r in robots}
        # A plan takes one robot off standby; the others stay parked.
        _send_plan(tap, chemlab, _plan(chemlab, "p1", ["p6", "p7", "p1"], ["r7"]))
        taken = tap.wait(lambda x: isinstance(x, m.RobotState) and x.robot == "r7" and x.task_id == "t1", timeout=60)
        assert taken.status in {"moving", "working"}
        tap.drain(1.2)
    last = {s.robot: s for s in tap.of(m.RobotState)}
    assert all(last[r].status == "standby" for r in robots - {"r7"})


def test_the_engine_is_chosen_by_name(chemlab, cli):
    from mrta.core.errors import InputError
    from mrta.runtime.engine import make_engine

    engine = make_engine("pybullet", chemlab, speedup=10.0)
    try:
        assert engine.name == "pybullet" and engine.amounts()["p1"]["water"] == 3.0
    finally:
        engine.close()
    with pytest.raises(InputError, match="unknown sim engine 'ode'"):
        make_engine("ode", chemlab, speedup=10.0)
    result = cli("process", "sim", "--world", "examples/chemlab", "--engine", "ode")
    assert result.code == 2 and "invalid choice" in result.err


def test_pybullet_is_the_default_of_mrta_sim_mrta_run_and_the_built_in_launch_file(chemlab):
    import argparse

    from mrta.runtime.engine import DEFAULT_ENGINE
    from mrta.runtime.launchfile import default_launch_path, load_launch_file
    from mrta.runtime.processes import sim

    parser = argparse.ArgumentParser()
    sim.add_arguments(parser)
    assert DEFAULT_ENGINE == "pybullet" and parser.parse_args([]).engine == "pybullet"
    (spec,) = [p for p in load_launch_file(default_launch_path(), world=str(chemlab.source)).process if p.kind == "sim"]
    assert spec.args[spec.args.index("--engine") + 1] == "pybullet"
    process = SimProcess(chemlab, MemoryBus(MemoryHub()))
    try:
        assert process.engine.name == "pybullet"
    finally:
        process.engine.close()


@pytest.mark.parametrize("engine", ["pybullet", "kinematic"])
def test_both_engines_refuse_amounts_that_are_not_numbers(chemlab, engine):
    from mrta.runtime.engine import make_engine

    sim = make_engine(engine, chemlab, speedup=10.0)
    try:
        for bad in (float("nan"), float("inf"), -float("inf"), -3.0):
            sim.set_amount("p2", "water", bad, "test")
            assert sim.amounts()["p2"]["water"] == 14.0, bad  # (max(0, nan) would have made it 0)
        sim.set_amount("p2", "water", 9.0, "test")
        assert sim.amounts()["p2"]["water"] == 9.0
    finally:
        sim.close()
    if engine == "pybullet":
        from mrta.runtime.pybullet_sim import PyBulletSimulator, SimInputError

        with PyBulletSimulator(chemlab) as raw, pytest.raises(SimInputError, match="not a finite number"):
            raw.disturb("p2", "water", float("nan"))
