"""The anytime allocation process (issue 21): a plan within the deadline, its gap, a revision once proven."""

from __future__ import annotations

import argparse
import threading

import pytest

from mrta.core import registry
from mrta.core.errors import WorldError
from mrta.core.issue import describe
from mrta.core.loader import world_from_dict
from mrta.core.robot_tree import RoboticPlanningTree
from mrta.runtime import messages as m
from mrta.runtime.bench import instances
from mrta.runtime.bus import MemoryBus, MemoryHub
from mrta.runtime.processes import allocate, anytime
from tests.test_processes import Tap, _until, build, running

FORMULA = "F(depot & F(o1))"


def _world(seed: int):
    """400 real-valued carriers, o1 short of two resources: the LP's rounded team is not always the best."""
    raw = instances.fleet_raw(400, types=3, broken=1, per_region=2, seed=seed, needs=(20.0, 60.0))
    return world_from_dict(raw, source=f"<anytime {seed}>")


def _task(world, task_id: str = "t1", region: str = "o1") -> m.VerifiedTask:
    issue = describe(world, world.initial_state(), region)
    return m.VerifiedTask(
        id=task_id,
        violation_id=f"v-{task_id}",
        region=region,
        formula=FORMULA.replace("o1", region),
        issue=m.IssueData.of(issue),
        required=issue.required(world),
    )


def _exact(world, task: m.VerifiedTask):
    return RoboticPlanningTree(world, registry.create("allocator", "ortools")).plan(task.formula, task.required)


def test_a_spent_deadline_answers_with_the_gap_then_revises_once_the_optimum_is_proven():
    world = _world(4)  # seed 4: the first incumbent's team is worse than the optimum
    task = _task(world)
    exact = _exact(world, task)
    hub = MemoryHub()
    tap = Tap(hub, world.site.name)
    proc = build("allocate", world, hub, allocator="ortools", plan_deadline=0.0)
    with running(proc):
        tap.publish(tap.keys.task("o1"), task)
        first = tap.wait(lambda x: isinstance(x, m.AllocationPlan) and x.revision == 0)
        assert first.gap > 0 and first.reason == "initial"
        assert first.cost > exact.cost  # the premise: the proof has a better team to send
        proven = tap.wait(lambda x: isinstance(x, m.AllocationPlan) and x.revision == 1)
        assert proven.reason == "optimum proven" and proven.gap == 0.0
        assert proven.cost == pytest.approx(exact.cost) and sorted(proven.robots) == sorted(exact.robot_ids)
        assert proven.done == [] and proven.task_visits == first.task_visits


def test_a_proof_that_finds_no_better_team_sends_no_revision(caplog):
    world = _world(0)  # seed 0: the first incumbent is optimal, but not proven at the root
    task = _task(world)
    hub = MemoryHub()
    tap = Tap(hub, world.site.name)
    proc = build("allocate", world, hub, allocator="ortools", plan_deadline=0.0)
    with caplog.at_level("INFO", logger="mrta.allocate"), running(proc):
        tap.publish(tap.keys.task("o1"), task)
        first = tap.wait(lambda x: isinstance(x, m.AllocationPlan))
        assert first.gap > 0
        assert _until(lambda: proc.prover is not None and proc.prover.done == 1)
        tap.drain(0.3)
    assert [p.revision for p in tap.of(m.AllocationPlan)] == [0]
    text = caplog.text
    assert "gap" in text and "proven optimal" in text


def test_no_revision_once_the_robots_have_left():
    world = _world(4)
    task = _task(world)
    hub = MemoryHub()
    tap = Tap(hub, world.site.name)
    proc = build("allocate", world, hub, allocator="ortools", plan_deadline=0.0)
    release = threading.Event()
    prover = proc.prover
    assert prover is not None
    inner = prover.allocator

    class Held:  # a seam: the proof waits until the test has moved a robot
        name = inner.name

        def solve(self, problem):
            release.wait(10)
            return inner.solve(problem)

    prover.allocator = Held()
    with running(proc):
        tap.publish(tap.keys.task("o1"), task)
        first = tap.wait(lambda x: isinstance(x, m.AllocationPlan))
        robot = first.robots[0]
        x, y = proc.robots[robot].position
        tap.publish(
            tap.keys.robot_state(robot),
            m.RobotState(robot=robot, status="moving", position=(x + 1.0, y), task_id="t1", sim_time=1.0),
        )
        assert _until(lambda: proc.robots[robot].position[0] == pytest.approx(x + 1.0))
        release.set()
        assert _until(lambda: prover.done == 1)
        tap.drain(0.3)
    assert [p.revision for p in tap.of(m.AllocationPlan)] == [0]


def test_other_regions_are_planned_while_one_plan_is_being_proven():
    raw = instances.fleet_raw(400, types=3, broken=2, per_region=2, seed=4, needs=(20.0, 60.0))
    world = world_from_dict(raw, source="<anytime two regions>")
    hub = MemoryHub()
    tap = Tap(hub, world.site.name)
    proc = build("allocate", world, hub, allocator="ortools", plan_deadline=0.0)
    release = threading.Event()
    prover = proc.prover
    assert prover is not None
    inner = prover.allocator

    class Held:  # a seam: a proof that takes as long as the test wants
        name = inner.name

        def solve(self, problem):
            release.wait(10)
            return inner.solve(problem)

    prover.allocator = Held()
    try:
        with running(proc):
            tap.publish(tap.keys.task("o1"), _task(world, "t1", "o1"))
            tap.wait(lambda x: isinstance(x, m.AllocationPlan) and x.task_id == "t1")
            tap.publish(tap.keys.task("o2"), _task(world, "t2", "o2"))
            second = tap.wait(lambda x: isinstance(x, m.AllocationPlan) and x.task_id == "t2", timeout=5.0)
            assert second.revision == 0 and not release.is_set()  # t1's proof is still held
            release.set()
    finally:
        release.set()


def test_within_the_deadline_the_plan_is_the_exact_one_and_no_proof_runs(chemlab):
    from tests.test_processes import _task as chemlab_task

    hub = MemoryHub()
    tap = Tap(hub, "chemlab")
    proc = build("allocate", chemlab, hub, allocator="ortools")  # the default deadline
    assert proc.plan_deadline == anytime.DEFAULT_DEADLINE
    task = chemlab_task(chemlab, "p1", "F(p6 & F(p7 & F p1))")
    exact = RoboticPlanningTree(chemlab, registry.create("allocator", "ortools")).plan(task.formula, task.required)
    with running(proc):
        tap.publish(tap.keys.task("p1"), task)
        plan = tap.wait(lambda x: isinstance(x, m.AllocationPlan))
        tap.drain(0.2)
    assert plan.gap == 0.0 and plan.cost == pytest.approx(exact.cost)
    assert [p.revision for p in tap.of(m.AllocationPlan)] == [0]
    assert proc.prover is not None and proc.prover.thread is None  # nothing to prove


def test_the_deadline_comes_from_the_flag_then_the_site_then_the_default():
    raw = instances.fleet_raw(50, types=2, broken=1, per_region=1, seed=1)
    raw["site"]["plan_deadline"] = 1.5
    world = world_from_dict(raw, source="<deadline>")
    hub = MemoryHub()
    assert build("allocate", world, hub).plan_deadline == 1.5
    parser = argparse.ArgumentParser()
    allocate.add_arguments(parser)
    args = parser.parse_args(["--plan-deadline", "0.05"])
    assert args.plan_deadline == 0.05
    args.world, args.id = None, None
    assert allocate.build(world, MemoryBus(hub), args).plan_deadline == 0.05
    unset = parser.parse_args([])
    unset.id = None
    assert allocate.build(world, MemoryBus(hub), unset).plan_deadline == 1.5  # the site's
    off = parser.parse_args(["--plan-deadline", "off"])
    off.id = None
    built = allocate.build(world, MemoryBus(hub), off)
    assert built.plan_deadline is None and built.prover is None
    with pytest.raises(SystemExit):
        parser.parse_args(["--plan-deadline", "soon"])
    raw["site"]["plan_deadline"] = -1.0
    with pytest.raises(WorldError, match="plan_deadline"):
        world_from_dict(raw, source="<bad deadline>")


def test_a_plan_from_an_older_allocator_without_a_gap_still_decodes():
    import msgspec

    plan = m.AllocationPlan(task_id="t", region="o1", visits=["o1"], robots=["r1"], issue=m.IssueData(region="o1"))
    old = msgspec.to_builtins(plan)
    del old["gap"]
    back = m.Decoder().decode(msgspec.msgpack.encode(old))
    assert isinstance(back, m.AllocationPlan) and back.gap == 0.0


def test_the_run_summary_names_a_plan_sent_with_its_gap_and_a_proven_one(chemlab):
    from mrta.runtime.bus.memory import MemoryBus as Bus
    from mrta.runtime.keys import Keys
    from mrta.runtime.run import RunWatcher

    hub = MemoryHub()
    watcher, sender = RunWatcher(chemlab, Bus(hub)), Bus(hub)
    keys = Keys(chemlab.site.name)
    issue = m.IssueData(region="p1", deficits={"water": 5.0})

    def plan(task: str, revision: int, gap: float, reason: str = "initial") -> None:
        msg = m.AllocationPlan(
            task_id=task,
            revision=revision,
            region="p1",
            visits=["p7", "p1"],
            robots=["r7"],
            issue=issue,
            gap=gap,
            reason=reason,
        )
        sender.publish(keys.plan("p1"), m.encode(m.stamp(msg, "test")))

    plan("t1", 0, 0.0123)
    plan("t2", 0, 0.02)
    plan("t2", 1, 0.0, "optimum proven")
    hub.flush()
    watcher.pump(0.5)
    text = watcher.summary()
    line1 = next(x for x in text.splitlines() if x.strip().startswith("t1"))
    line2 = next(x for x in text.splitlines() if x.strip().startswith("t2"))
    assert "not proven optimal within the allocator's deadline: gap 1.23%" in line1
    assert "first plan at gap 2.00%, then proven" in line2
