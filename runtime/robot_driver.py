"""``mrta robot``: one simulated robot as a process of its own, on the robot-side API.

The stand-in for a real robot behind the ``external`` engine (``mrta run --engine
external``, launch files with ``executor = "external"``): it starts where the world file
puts it (restarted, where the site last saw it), follows each leg's path at its own speed × ``--speedup``, reports its pose
(position and heading in the site's frame) every ``MOVE_REPORT`` wall seconds while it
moves, and says when it has arrived. A team's own robot program does the same with its
hardware (``examples/robots/robot.py``); nothing here is special to mrta's processes but
the lifecycle ``mrta process`` runs it with (setup, run until SIGINT/SIGTERM, shutdown).
"""

from __future__ import annotations

import argparse
import math
import threading
import time

from mrta.core.fleet import fleet_of
from mrta.core.world import World
from mrta.runtime import lifeline
from mrta.runtime.bus.base import Bus
from mrta.runtime.robot import Leg, Robot

TICK = 0.05  # wall seconds between steps of the motion
MOVE_REPORT = 0.1  # wall seconds between pose reports of a moving robot


class SimulatedRobot:
    """A robot that drives straight from corner to corner of its legs' paths (no physics)."""

    kind = "robot"

    def __init__(self, world: World, bus: Bus, robot_id: str, speedup: float = 1.0) -> None:
        from mrta.core.errors import InputError

        fleet = fleet_of(world)
        if robot_id not in fleet.ids:
            raise InputError(
                f"--id {robot_id!r}: no such robot in site {world.site.name!r}; known: {', '.join(fleet.ids)}"
            )
        i = fleet.ids.index(robot_id)
        self.world, self.bus, self.id, self.speedup = world, bus, robot_id, speedup
        self.position = (float(fleet.positions[i][0]), float(fleet.positions[i][1]))
        self.speed = float(fleet.speeds[i])
        self.heading = 0.0
        self.robot: Robot | None = None
        self.exit_code = 0
        self._stopping = threading.Event()

    def setup(self) -> None:
        self._resume()
        self.robot = Robot(self.world.site.name, self.id, bus=self.bus)
        self.robot.report(position=self.position, heading=self.heading, status="idle")

    def _resume(self) -> None:
        """A restarted robot stands where the site last saw it (the executor's robot states), not at home."""
        from mrta.runtime import messages as m
        from mrta.runtime.keys import Keys

        decoder = m.Decoder()
        for sample in self.bus.query(Keys(self.world.site.name).robot_state(self.id), timeout=1.0):
            state = decoder.decode(sample.payload, sample.key)
            if isinstance(state, m.RobotState) and state.robot == self.id and state.sim_time > 0:
                self.position = (float(state.position[0]), float(state.position[1]))
                self.heading = state.heading if state.heading is not None else self.heading

    def stop(self, wake: bool = True) -> None:
        self._stopping.set()  # safe in a signal handler: a flag, nothing else

    def run(self) -> None:
        assert self.robot is not None
        leg: Leg | None = None
        route: list[tuple[float, float]] = []
        last_report = last_check = time.monotonic()
        while not self._stopping.is_set():
            new = self.robot.next_leg(timeout=TICK if not route else 0.0)
            if new is not None:
                leg = new
                route = [] if leg.stop else [*leg.path, leg.position] if leg.path else [leg.position]
                if leg.stop:
                    self.robot.report(status="idle")
            now = time.monotonic()
            if route and leg is not None:
                time.sleep(TICK)
                self._drive(route, self.speed * self.speedup * TICK)
                if not route:
                    self.robot.report(position=self.position, heading=self.heading)
                    self.robot.arrived(leg)
                elif now - last_report >= MOVE_REPORT:
                    last_report = now
                    self.robot.report(position=self.position, heading=self.heading, status="moving")
            if now - last_check >= 1.0:
                last_check = now
                if lifeline.orphaned():  # the launcher was SIGKILLed: nobody will stop us
                    lifeline.hard_exit_if_orphaned()
                    break

    def _drive(self, route: list[tuple[float, float]], step: float) -> None:
        """Move up to ``step`` along ``route``, dropping the corners reached."""
        while route and step > 0:
            (x, y), (tx, ty) = self.position, route[0]
            dist = math.hypot(tx - x, ty - y)
            if dist > 1e-9:
                self.heading = math.atan2(ty - y, tx - x)
            if dist > step:
                self.position = (x + (tx - x) * step / dist, y + (ty - y) * step / dist)
                return
            self.position, step = (tx, ty), step - dist
            route.pop(0)

    def shutdown(self) -> None:
        if self.robot is not None:
            self.robot.close()


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument(
        "--speedup", type=float, default=1.0, help="drive this many times faster than the robot's speed (as sim's)"
    )


def build(world: World, bus: Bus, args: argparse.Namespace) -> SimulatedRobot:
    return SimulatedRobot(world, bus, args.id, speedup=args.speedup)
