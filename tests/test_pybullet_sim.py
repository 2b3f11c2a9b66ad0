"""The PyBullet simulator, headless: motion, resource effects, failures, obstacles, pictures."""

from __future__ import annotations

import itertools
import math

import pytest

from mrta.core.issue import describe
from mrta.plugins.robots import robot_type
from mrta.runtime.pybullet_sim import (
    EventKind,
    Obstacle,
    OccupancyGrid,
    PyBulletSimulator,
    SimInputError,
    Task,
    TaskStatus,
)
from mrta.runtime.pybullet_sim.planner import path_length


@pytest.fixture
def sim(chemlab):
    with PyBulletSimulator(chemlab, service_time=1.0) as s:
        yield s


def _task(world, sim, region, robots):
    issue = describe(world, sim.readings(), region)
    assert issue is not None
    return Task.from_issue(world, sim.readings(), issue, robots)


def test_instruments_are_carried_from_p1_to_p5(chemlab, sim):
    task = sim.execute(_task(chemlab, sim, "p5", ["r5"]))
    assert task.visits == ("p1", "p5")
    sim.run(max_time=300)
    outcome = sim.task(task.id)
    assert outcome.status is TaskStatus.FINISHED
    assert sim.readings()["p5"]["instruments"] == pytest.approx(4)
    assert sim.readings()["p1"]["instruments"] == pytest.approx(17)
    r5 = sim.robot("r5")
    assert math.dist(r5.position, chemlab.region("p5").center) < 1.2
    assert str(r5.status) == "idle"
    kinds = [(e.kind, e.region) for e in sim.events if e.robot == "r5"]
    assert (EventKind.ARRIVED, "p1") in kinds and (EventKind.ARRIVED, "p5") in kinds
    loaded = [e for e in sim.events if e.kind is EventKind.LOADED]
    assert [(e.region, e.resource, e.amount) for e in loaded] == [("p1", "instruments", pytest.approx(3))]
    assert sim.events[-1].kind is EventKind.TASK_FINISHED
    # The robot that did not take part stayed where it was.
    assert sim.robot("r4").position == pytest.approx((1.0, 1.0), abs=0.02)
    assert sim.collisions == 0


def test_a_team_shares_the_load_by_capability(chemlab, sim):
    task = sim.execute(_task(chemlab, sim, "p1", ["r1", "r7"]))
    sim.run(max_time=300)
    assert sim.task(task.id).status is TaskStatus.FINISHED
    assert sim.readings()["p1"]["water"] == pytest.approx(8.0)
    unloads = {e.robot: e.amount for e in sim.events if e.kind is EventKind.UNLOADED}
    # 5 L split 4:5 between r1 (carry_water 4) and r7 (carry_water 5).
    assert unloads == {"r1": pytest.approx(5 * 4 / 9), "r7": pytest.approx(5 * 5 / 9)}
    assert sim.collisions == 0


def test_a_failure_mid_task_leaves_a_remainder_that_reassignment_finishes(chemlab, sim):
    task = sim.execute(_task(chemlab, sim, "p2", ["r1"]))
    sim.step(3.0)
    assert str(sim.robot("r1").status) == "moving"
    sim.fail_robot("r1")
    failed_at = sim.robot("r1").position
    sim.run(max_time=60)
    outcome = sim.task(task.id)
    assert outcome.status is TaskStatus.INCOMPLETE
    rem = outcome.remainder
    assert rem is not None and rem.failed_robots == ("r1",)
    assert rem.visits_left == {"r1": ("p2", "p6")}
    assert rem.still_broken == {"water": pytest.approx(-4.0)}
    assert rem.not_removed == {"water": pytest.approx(4.0)}
    assert any(e.kind is EventKind.TASK_INCOMPLETE for e in sim.events)
    assert sim.readings()["p2"]["water"] == pytest.approx(14.0)  # nothing was moved

    again = sim.reassign(task.id, ["r7"])  # carry_water 5 covers the 4 L (r2 alone, with 3, would not)
    assert again.visits == ("p2", "p6")
    sim.run(max_time=300)
    assert sim.task(again.id).status is TaskStatus.FINISHED
    assert sim.readings()["p2"]["water"] == pytest.approx(10.0)
    assert sim.readings()["p6"]["water"] == pytest.approx(4.0)
    assert sim.robot("r1").position == pytest.approx(failed_at, abs=1e-3)  # a broken robot stays put
    with pytest.raises(SimInputError, match="failed"):
        sim.execute(_task(chemlab, sim, "p4", ["r1"]))


def test_astar_goes_around_a_wall():
    wall = Obstacle(min=(4.8, -1.0), max=(5.2, 6.0))
    grid = OccupancyGrid((0.0, 0.0, 10.0, 8.0), [wall], resolution=0.25, inflate=0.3)
    path = grid.plan((2.0, 2.0), (8.0, 2.0))
    assert path is not None and path[0] == (2.0, 2.0) and path[-1] == (8.0, 2.0)
    # Every leg of the path is clear of the inflated wall, so it must go over its top end.
    for a, b in itertools.pairwise(path):
        assert grid.segment_free(a, b)
    assert max(y for _, y in path) > 6.0
    assert path_length(path) > 6.0 + 1.0
    closed = OccupancyGrid((0.0, 0.0, 10.0, 8.0), [Obstacle(min=(4.8, -1.0), max=(5.2, 9.0))], resolution=0.25)
    assert closed.plan((2.0, 2.0), (8.0, 2.0)) is None


def test_robots_in_the_simulator_drive_around_obstacles(chemlab):
    # A wall straight across r5's way from its spot to the Instrument Room.
    wall = Obstacle(min=(0.0, 4.5), max=(4.0, 4.9), name="bench")
    with PyBulletSimulator(chemlab, obstacles=[wall]) as sim:
        issue = describe(chemlab, sim.readings(), "p5")
        task = sim.execute(Task.from_issue(chemlab, sim.readings(), issue, ["r5"]))
        sim.run(max_time=300)
        assert sim.task(task.id).status is TaskStatus.FINISHED
        for _, x, y in sim.trajectories()["r5"]:
            inside = wall.min[0] - 0.1 < x < wall.max[0] + 0.1 and wall.min[1] - 0.1 < y < wall.max[1] + 0.1
            assert not inside, (x, y)


def test_disturbances_and_a_dry_supplier_change_readings_and_emit_events(chemlab, sim):
    sim.disturb("p3", "water", -5.0)
    assert sim.readings()["p3"]["water"] == pytest.approx(3.0)
    sim.disturb("p3", "water", -50.0)  # amounts never go negative
    assert sim.readings()["p3"]["water"] == 0.0
    sim.dry_supplier("p7", "water")
    assert sim.readings()["p7"]["water"] == 0.0
    kinds = [e.kind for e in sim.drain_events()]
    assert kinds == [EventKind.DISTURBANCE, EventKind.DISTURBANCE, EventKind.SUPPLIER_DRY]
    assert sim.drain_events() == []
    with pytest.raises(SimInputError, match="does not supply"):
        sim.dry_supplier("p3", "water")
    with pytest.raises(SimInputError, match="unknown region"):
        sim.disturb("p99", "water", 1.0)
    with pytest.raises(SimInputError, match="unknown robot"):
        sim.fail_robot("r99")


def test_a_dry_supplier_means_less_is_delivered(chemlab):
    state = chemlab.initial_state()
    state["p6"]["wastewater"] = 0.0  # no recycling: the reservoir is the only source
    with PyBulletSimulator(chemlab, state=state) as sim:
        task = sim.execute(_task(chemlab, sim, "p1", ["r7"]))
        assert task.visits == ("p7", "p1")
        sim.dry_supplier("p7", "water")
        sim.run(max_time=300)
        outcome = sim.task(task.id)
        assert outcome.status is TaskStatus.INCOMPLETE
        assert outcome.remainder is not None and outcome.remainder.undelivered == {"water": pytest.approx(4.0)}
        assert sim.readings()["p1"]["water"] == pytest.approx(3.0)


def test_robot_types_come_from_the_plugin(chemlab):
    assert robot_type("water_carrier").shape == "cylinder"
    assert robot_type("instrument_handler").shape == "box"
    assert robot_type("no_such_class").name == "generic"
    with PyBulletSimulator(chemlab) as sim:
        assert {r.robot_class for r in sim.robots()} == {
            "water_carrier",
            "reagent_carrier",
            "instrument_handler",
            "mobile_manipulator",
        }


def test_snapshot_renders_a_png_off_screen(chemlab, sim, tmp_path):
    out = sim.snapshot(tmp_path / "scene.png", width=320, height=240)
    data = out.read_bytes()
    assert data[:8] == b"\x89PNG\r\n\x1a\n"
    assert len(data) > 5_000


def test_a_robot_boxed_in_by_broken_robots_fails_with_no_path_instead_of_backing_out_for_ever():
    from mrta.core.loader import world_from_toml
    from mrta.runtime.pybullet_sim.engine import HEMMED_GIVE_UP
    from tests.conftest import CHEMLAB

    # r1 stands in the open, in a closed ring of 12 robots that break at once.
    text = CHEMLAB.read_text().replace("position = [0.5, 0.5]", "position = [8.0, 6.0]", 1)
    ring = [(8.0 + 0.75 * math.cos(math.pi * k / 6), 6.0 + 0.75 * math.sin(math.pi * k / 6)) for k in range(12)]
    text += "".join(
        f'\n[[robots]]\nid = "b{k}"\nclass = "generic"\nposition = [{x:.3f}, {y:.3f}]\n'
        "speed = 1.0\ncapabilities = { carry_water = 1.0 }\n"
        for k, (x, y) in enumerate(ring)
    )
    world = world_from_toml(text, "ringed")
    with PyBulletSimulator(world, service_time=1.0) as sim:
        for k in range(len(ring)):
            sim.fail_robot(f"b{k}")
        task = sim.execute(_task(world, sim, "p2", ["r1"]))
        sim.run(max_time=4 * HEMMED_GIVE_UP)
        assert sim.time < 2 * HEMMED_GIVE_UP
        assert str(sim.robot("r1").status) == "failed"
        outcome = sim.task(task.id)
        assert outcome.status is TaskStatus.INCOMPLETE and outcome.remainder.failed_robots == ("r1",)
        said = [e for e in sim.events if e.robot == "r1" and e.kind is EventKind.NO_PATH]
        assert said and "boxed in" in said[0].detail
