"""The engine contract (see ``mrta.runtime.engine``) and the bits both engines share."""

from __future__ import annotations

import math
from typing import Protocol

from mrta.core.world import EPSILON, World
from mrta.runtime import messages as m
from mrta.runtime.keys import Keys

ENGINES = ("kinematic", "pybullet", "external")
# The site's simulator is PyBullet (headless, DIRECT): physics, walls, each robot's share
# applied as it arrives, cargo on a broken robot recovered by the next team. The kinematic
# engine (the same paths, no physics, effects at completion) is the fast option for tests
# and large fleets. The external engine simulates nothing: the robots are processes of
# their own (``mrta.runtime.robot``), handed their legs over the bus.
DEFAULT_ENGINE = "pybullet"

# Wall seconds an engine waits for the allocator's next revision of a task whose robots
# failed before it gives the task up as ``aborted`` (the allocator answers in milliseconds;
# it sends no revision at all when the failed robot had nothing left to visit).
REVISION_WAIT = 3.0

Outgoing = list[tuple[str, m.Message]]


class Engine(Protocol):
    name: str

    @property
    def sim_time(self) -> float: ...

    def on_plan(self, plan: m.AllocationPlan) -> object: ...

    def fail_robot(self, robot_id: str, reason: str = "") -> bool: ...

    def repair_robot(self, robot_id: str) -> bool: ...

    def standby(self, region: str) -> None: ...

    def set_amount(self, region: str, resource: str, amount: float, reason: str = "") -> None: ...

    # A new life of the simulator: robots where the last one left them (position, failed), its clock.
    def restore(self, sim_time: float, robots: list[m.RobotState]) -> None: ...

    def pump(self, dt: float) -> Outgoing: ...

    def amounts(self) -> dict[str, dict[str, float]]: ...

    def robot_states(self) -> list[m.RobotState]: ...

    def plans(self) -> list[m.AllocationPlan]: ...

    def close(self) -> None: ...


def bad_amount(amount: float) -> str | None:
    """Why ``amount`` cannot be a resource amount in an engine (NaN, infinite, negative), or None.

    The decoder drops such messages already; an engine refuses them too, so a NaN never gets
    into the site state by another way (a NaN compares false and ``max(0, nan)`` is 0).
    """
    if not math.isfinite(amount):
        return f"{amount} is not a finite number"
    if amount < -EPSILON:
        return f"{amount:g} is negative"
    return None


class ReadingTracker:
    """Which (region, resource) amounts changed since they were last handed out as readings."""

    def __init__(self, world: World, keys: Keys) -> None:
        self.world = world
        self.keys = keys
        self._published: dict[tuple[str, str], float] = {}

    def changed(self, state: dict[str, dict[str, float]], everything: bool = False) -> Outgoing:
        out: Outgoing = []
        for region, held in state.items():
            for resource, amount in held.items():
                last = self._published.get((region, resource))
                if everything or last is None or abs(last - amount) > EPSILON:
                    self._published[(region, resource)] = amount
                    # Under the simulator's name (the sim process publishes under its own id).
                    out.append((self.keys.resource(region, "sim"), self.reading(region, resource, amount)))
        return out

    def reading(self, region: str, resource: str, amount: float) -> m.ResourceReading:
        known = self.world.resource_by_name.get(resource)
        return m.ResourceReading(region=region, resource=resource, amount=amount, unit=known.unit if known else "")


def make_engine(name: str, world: World, speedup: float) -> Engine:
    """The engine called ``name``; PyBullet is imported only when asked for."""
    if name == "kinematic":
        from mrta.runtime.engine.kinematic import KinematicEngine

        return KinematicEngine(world)
    if name == "external":
        from mrta.runtime.engine.external import ExternalEngine

        return ExternalEngine(world)
    if name == "pybullet":
        from mrta.runtime.pybullet_sim.bridge import BusBridge
        from mrta.runtime.pybullet_sim.engine import PyBulletSimulator

        # The process already advances the engine by wall time × speedup; the engine's own
        # pacing only holds it back if a tick ever runs ahead of the wall clock.
        return BusBridge(world, PyBulletSimulator(world, time_factor=speedup), revision_wait=REVISION_WAIT * speedup)
    from mrta.core.errors import InputError

    raise InputError(f"unknown sim engine {name!r}; one of {', '.join(ENGINES)}")
