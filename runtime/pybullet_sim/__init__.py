"""PyBullet simulator: a site's floor plan, its robots, and the tasks they execute.

from mrta.runtime.pybullet_sim import PyBulletSimulator, Task, load_scenario

with PyBulletSimulator(world) as sim:          # DIRECT mode; gui=True for a window
    task = sim.execute(Task.from_issue(world, sim.readings(), issue, ["r1", "r7"]))
    sim.schedule(load_scenario("scenario.toml", world))
    sim.run()
    sim.readings(), sim.robots(), sim.task(task.id).remainder, sim.drain_events()
    sim.snapshot("scene.png")

The names load lazily: the planner and the floor plan (``planner``, ``floor``) need no
PyBullet, so the kinematic engine plans on the same grid without importing it.
"""

from __future__ import annotations

import importlib
from typing import Any

_WHERE = {
    "PyBulletSimulator": "engine",
    "Obstacle": "planner",
    "OccupancyGrid": "planner",
    "EventKind": "records",
    "Remainder": "records",
    "RobotState": "records",
    "RobotStatus": "records",
    "SimEvent": "records",
    "TaskOutcome": "records",
    "TaskStatus": "records",
    "Disturbance": "scenario",
    "RobotFailure": "scenario",
    "Scenario": "scenario",
    "ScenarioError": "scenario",
    "SupplierDry": "scenario",
    "load_scenario": "scenario",
    "SimInputError": "task",
    "Task": "task",
    "TaskError": "task",
}

__all__ = sorted(_WHERE)


def __getattr__(name: str) -> Any:
    module = _WHERE.get(name)
    if module is None:
        raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
    return getattr(importlib.import_module(f"{__name__}.{module}"), name)
