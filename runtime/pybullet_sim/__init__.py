"""PyBullet simulator: a site's floor plan, its robots, and the tasks they execute.

from mrta.runtime.pybullet_sim import PyBulletSimulator, Task, load_scenario

with PyBulletSimulator(world) as sim:          # DIRECT mode; gui=True for a window
    task = sim.execute(Task.from_issue(world, sim.readings(), issue, ["r1", "r7"]))
    sim.schedule(load_scenario("scenario.toml", world))
    sim.run()
    sim.readings(), sim.robots(), sim.task(task.id).remainder, sim.drain_events()
    sim.snapshot("scene.png")
"""

from mrta.runtime.pybullet_sim.engine import PyBulletSimulator
from mrta.runtime.pybullet_sim.planner import Obstacle, OccupancyGrid
from mrta.runtime.pybullet_sim.records import (
    EventKind,
    Remainder,
    RobotState,
    RobotStatus,
    SimEvent,
    TaskOutcome,
    TaskStatus,
)
from mrta.runtime.pybullet_sim.scenario import (
    Disturbance,
    RobotFailure,
    Scenario,
    ScenarioError,
    SupplierDry,
    load_scenario,
)
from mrta.runtime.pybullet_sim.task import SimInputError, Task, TaskError

__all__ = [
    "Disturbance",
    "EventKind",
    "Obstacle",
    "OccupancyGrid",
    "PyBulletSimulator",
    "Remainder",
    "RobotFailure",
    "RobotState",
    "RobotStatus",
    "Scenario",
    "ScenarioError",
    "SimEvent",
    "SimInputError",
    "SupplierDry",
    "Task",
    "TaskError",
    "TaskOutcome",
    "TaskStatus",
    "load_scenario",
]
