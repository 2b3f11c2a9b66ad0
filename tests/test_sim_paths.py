"""Both engines drive around the walls, and what they publish draws the real paths.

The kinematic engine plans on the PyBullet engine's floor plan (grid A*); every corner of
a path goes out as a ``waypoint`` robot state, so a track joined from the published
states (what ``mrta report`` draws) never crosses a wall.
"""

from __future__ import annotations

import itertools
import math

import pytest

from mrta.core.issue import describe
from mrta.runtime import messages as m
from mrta.runtime.bus import MemoryHub
from mrta.runtime.engine.kinematic import KinematicEngine
from mrta.runtime.pybullet_sim.floor import obstacles_of, segment_hits_box, site_floor
from mrta.runtime.pybullet_sim.planner import Obstacle
from tests.test_processes import Tap, running
from tests.test_processes_pybullet import _send_plan, _sim

# p3's repair: water from the wastewater area, reagent from p2, water from the reservoir, and
# from the reservoir (5, 6) to the Main Laboratory (14, 9) the straight line crosses a wall.
VISITS = ["p6", "p2", "p7", "p3"]
FORMULA = "F(p6 & F(p2 & F(p7 & F p3)))"


def _plan(world):
    issue = describe(world, world.initial_state(), "p3")
    return m.AllocationPlan(
        task_id="t1",
        region="p3",
        formula=FORMULA,
        visits=VISITS,
        robots=["r3", "r6", "r7"],
        issue=m.IssueData.of(issue),
        task_visits=VISITS,
    )


def _tracks(states: list[m.RobotState]) -> dict[str, list[tuple[float, float]]]:
    """Robot -> positions in the order published (repeats dropped), as the report joins them."""
    out: dict[str, list[tuple[float, float]]] = {}
    for s in states:
        track = out.setdefault(s.robot, [])
        if not track or track[-1] != tuple(s.position):
            track.append(tuple(s.position))
    return out


def _crossings(world, tracks) -> list[tuple[str, tuple, tuple, str]]:
    walls = obstacles_of(world)
    return [
        (robot, a, b, wall.name)
        for robot, track in tracks.items()
        for a, b in itertools.pairwise(track)
        for wall in walls
        if segment_hits_box(a, b, wall)
    ]


def test_the_wall_check_sees_a_straight_line_through_a_wall(chemlab):
    p7, p3 = chemlab.region("p7").center, chemlab.region("p3").center
    assert _crossings(chemlab, {"r": [p7, p3]})  # what the old straight-line engine drew
    assert not _crossings(chemlab, {"r": [p7, (8.0, 6.0), (12.0, 6.0)]})  # along the corridor
    box = Obstacle(min=(0.0, 0.0), max=(1.0, 1.0))
    assert segment_hits_box((-1.0, 0.5), (2.0, 0.5), box) and not segment_hits_box((-1.0, 1.5), (2.0, 1.5), box)
    assert not segment_hits_box((-1.0, 1.0), (2.0, 1.0), box)  # along an edge is not through


def test_the_kinematic_engine_follows_planned_paths_round_the_walls(chemlab):
    engine = KinematicEngine(chemlab)
    engine.on_plan(_plan(chemlab))
    states: list[m.RobotState] = []
    done = None
    while done is None and engine.sim_time < 600:
        for _, msg in engine.pump(0.5):
            if isinstance(msg, m.RobotState):
                states.append(msg)
            elif isinstance(msg, m.ExecutionProgress) and msg.status == "completed":
                done = msg
    assert done is not None and engine.amounts()["p3"] == pytest.approx({"water": 16.0, "reagent": 16.0})
    tracks = _tracks(states)
    assert not _crossings(chemlab, tracks)
    corners = [s for s in states if s.waypoint]
    assert corners and {s.robot for s in corners} == {"r3", "r6", "r7"}
    # From the reservoir to the Main Laboratory the robots go round the wall's end: longer
    # than the straight line, and every corner on a free cell of the shared floor plan.
    grid = site_floor(chemlab).grid
    assert all(grid.is_free(s.position) for s in corners)
    r7 = tracks["r7"]
    at_p7 = max(i for i, pt in enumerate(r7) if math.dist(pt, chemlab.region("p7").center) < 1e-6)
    leg = r7[at_p7:]
    assert len(leg) > 2 and sum(math.dist(a, b) for a, b in itertools.pairwise(leg)) > math.dist(leg[0], leg[-1])
    # Corners carry the simulated time they were passed: in order, within the run.
    times = [s.sim_time for s in corners if s.robot == "r7"]
    assert times == sorted(times) and times[-1] <= engine.sim_time


def test_a_robot_with_no_way_to_its_region_fails_and_says_so(chemlab, caplog):
    from mrta.core.loader import world_from_toml
    from tests.conftest import CHEMLAB

    # A box round the Main Laboratory: no way in.
    walled = CHEMLAB.read_text() + "\n".join(
        f'[[obstacles]]\nname = "{n}"\nmin = [{a}, {b}]\nmax = [{c}, {d}]\n'
        for n, a, b, c, d in (
            ("south", 12.0, 7.0, 16.0, 7.4),
            ("north", 12.0, 10.6, 16.0, 11.0),
            ("west", 12.0, 7.0, 12.4, 11.0),
            ("east", 15.6, 7.0, 16.0, 11.0),
        )
    )
    world = world_from_toml(walled, "walled")
    engine = KinematicEngine(world)
    engine.on_plan(_plan(world))
    while engine.sim_time < 300 and all(s.status != "failed" for s in engine.robot_states()):
        engine.pump(0.5)
    failed = {s.robot for s in engine.robot_states() if s.status == "failed"}
    assert failed and failed <= {"r3", "r6", "r7"}
    assert "no path to p3" in caplog.text


@pytest.mark.parametrize("engine", ["kinematic", "pybullet"])
def test_the_published_robot_states_draw_paths_that_cross_no_wall(chemlab, engine):
    """What a subscriber (the recorder, then ``mrta report``) hears, after the process's rate limit."""
    hub = MemoryHub()
    tap = Tap(hub, "chemlab")
    with running(_sim(chemlab, hub, speedup=40.0, engine=engine)):
        _send_plan(tap, chemlab, _plan(chemlab))  # after its verified task: the executor runs no other
        tap.wait(lambda x: isinstance(x, m.ExecutionProgress) and x.status == "completed", timeout=60)
        tap.drain(0.2)
    states = tap.of(m.RobotState)
    assert any(s.waypoint for s in states)
    tracks = _tracks(states)
    assert not _crossings(chemlab, tracks)
    assert len(tracks["r7"]) > len(VISITS) + 1  # more than a straight line between the regions
