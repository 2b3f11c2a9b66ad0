"""Scenario files: loading, clear errors naming the file and field, and their effect in the simulator."""

from __future__ import annotations

from pathlib import Path

import pytest

from mrta.core.issue import describe
from mrta.runtime.pybullet_sim import (
    Disturbance,
    EventKind,
    PyBulletSimulator,
    RobotFailure,
    ScenarioError,
    Task,
    TaskStatus,
    load_scenario,
)
from mrta.runtime.pybullet_sim.scenario import scenario_from_dict

EXAMPLE = Path(__file__).resolve().parent.parent / "examples" / "chemlab" / "scenario.toml"


def test_the_example_scenario_loads(chemlab):
    sc = load_scenario(EXAMPLE, chemlab)
    assert [type(e) for e in sc.events] == [RobotFailure, Disturbance]
    assert sc.events[0].after_task == "p2" and sc.events[0].robot == "any"
    assert sc.events[1].delta < 0


@pytest.mark.parametrize(
    ("raw", "where", "words"),
    [
        ({"events": [{"kind": "robot_failure", "at": "soon", "robot": "r1"}]}, "events[0].at", "float"),
        ({"events": [{"kind": "explosion", "at": 1}]}, "events[0].kind", "robot_failure, disturbance or supplier_dry"),
        (
            {"events": [{"kind": "disturbance", "at": 1, "region": "p1", "resource": "water"}]},
            "events[0].delta",
            "missing",
        ),
        (
            {"events": [{"kind": "robot_failure", "at": 1, "robot": "r1", "colour": "red"}]},
            "events[0].colour",
            "unknown key",
        ),
        ({"events": [{"kind": "robot_failure", "at": -1, "robot": "r1"}]}, "events[0].at", "negative"),
        ({"events": [{"kind": "robot_failure", "at": 1, "robot": "r99"}]}, "events[0].robot", "unknown robot 'r99'"),
        ({"events": [{"kind": "robot_failure", "at": 1, "robot": "any"}]}, "events[0].robot", "after_task"),
        (
            {"events": [{"kind": "supplier_dry", "at": 1, "region": "p3", "resource": "water"}]},
            "events[0].region",
            "does not supply",
        ),
        (
            {"events": [{"kind": "disturbance", "at": 1, "region": "p1", "resource": "gold", "delta": 1}]},
            "events[0].resource",
            "unknown resource",
        ),
        ({"obstacles": [{"min": [1, 1], "max": [0, 2]}]}, "obstacles[0]", "must exceed"),
    ],
)
def test_errors_name_the_file_and_the_field(chemlab, raw, where, words):
    with pytest.raises(ScenarioError) as info:
        scenario_from_dict(raw, source="my-scenario.toml", world=chemlab)
    assert info.value.file == "my-scenario.toml"
    assert info.value.where == where
    assert words in str(info.value)


def test_unreadable_files_are_input_errors(tmp_path):
    bad = tmp_path / "bad.toml"
    bad.write_text("events = [", encoding="utf-8")
    with pytest.raises(ScenarioError, match="bad.toml.*not valid TOML"):
        load_scenario(bad)
    with pytest.raises(ScenarioError, match="cannot read"):
        load_scenario(tmp_path / "missing.toml")


def test_scheduled_events_happen_at_their_time(chemlab):
    sc = scenario_from_dict(
        {
            "events": [
                {"kind": "disturbance", "at": 2.0, "region": "p3", "resource": "water", "delta": -3},
                {"kind": "supplier_dry", "at": 4.0, "region": "p7", "resource": "water"},
            ]
        },
        world=chemlab,
    )
    with PyBulletSimulator(chemlab) as sim:
        sim.schedule(sc)
        sim.run(until=1.9)
        assert sim.readings()["p3"]["water"] == pytest.approx(8.0)
        sim.run(until=3.0)
        assert sim.readings()["p3"]["water"] == pytest.approx(5.0)
        sim.run()  # runs on until nothing is due any more
        assert sim.readings()["p7"]["water"] == 0.0
        assert [e.kind for e in sim.events] == [EventKind.DISTURBANCE, EventKind.SUPPLIER_DRY]
        assert [round(e.t, 2) for e in sim.events] == [2.0, 4.0]


def test_a_failure_after_a_task_starts_hits_a_robot_of_that_task(chemlab):
    sc = scenario_from_dict(
        {"events": [{"kind": "robot_failure", "at": 2.0, "after_task": "p2", "robot": "any"}]}, world=chemlab
    )
    with PyBulletSimulator(chemlab) as sim:
        sim.schedule(sc)
        sim.run(until=5.0)
        assert all(str(r.status) != "failed" for r in sim.robots())  # not armed before the task
        issue = describe(chemlab, sim.readings(), "p2")
        task = sim.execute(Task.from_issue(chemlab, sim.readings(), issue, ["r7"]))
        sim.run(max_time=120)
        assert str(sim.robot("r7").status) == "failed"
        failure = next(e for e in sim.events if e.kind is EventKind.ROBOT_FAILED)
        assert failure.t == pytest.approx(7.0)
        assert sim.task(task.id).status is TaskStatus.INCOMPLETE
