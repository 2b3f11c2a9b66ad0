"""A robot of an mrta site, as its own process: copy this file and put your hardware in ``Base``.

Run it under the site's launcher, one process per robot (its identity and credentials
come from the launcher)::

    # site.toml
    [launch]
    world = "examples/chemlab"
    executor = "external"
    robot_command = ["python", "examples/robots/robot.py", "--site", "{site}", "--robot", "{id}",
                     "--connect", "{connect}"]

or alone against a running site: ``MRTA_CREDENTIALS=DIR/r1.json5 python robot.py --site
chemlab --robot r1 --connect tcp/127.0.0.1:7447 --at 1,2``. It hears its legs ("drive to
region p6 at (x, y)"), drives there, says it arrived, and reports its pose on the way
(docs/api.md, "Robots"). If it stops reporting for 3 s the site counts it lost and gives
its task to other robots.
"""

from __future__ import annotations

import argparse
import math
import signal
import time

import mrta


class Base:
    """Your robot's hardware. This one drives straight to each point at ``speed`` (a stand-in)."""

    def __init__(self, x: float, y: float, speed: float) -> None:
        self.x, self.y, self.heading, self.speed = x, y, 0.0, speed

    def step_towards(self, goal: tuple[float, float], dt: float) -> bool:
        """Move for ``dt`` seconds towards ``goal``; True once there. Replace with your driver's calls."""
        dx, dy = goal[0] - self.x, goal[1] - self.y
        dist = math.hypot(dx, dy)
        if dist > 1e-9:
            self.heading = math.atan2(dy, dx)
        step = self.speed * dt
        if dist <= step:
            self.x, self.y = goal
            return True
        self.x, self.y = self.x + dx * step / dist, self.y + dy * step / dist
        return False


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--site", help="the site's name (default $MRTA_SITE)")
    parser.add_argument("--robot", help="this robot's id in the world file (default $MRTA_ROBOT)")
    parser.add_argument("--connect", help="the site router (default $MRTA_CONNECT or tcp/127.0.0.1:7447)")
    parser.add_argument("--at", default="", help="X,Y where the robot stands (default: the world file's, with --world)")
    parser.add_argument("--world", help="the site file, to start where it puts this robot")
    parser.add_argument("--speed", type=float, default=0.0, help="metres per second (default: the world file's)")
    args = parser.parse_args()

    x, y, speed = 0.0, 0.0, args.speed or 1.0
    robot = mrta.Robot(args.site, args.robot, args.connect)
    if args.world:  # a stand-in robot starts where the site says it stands
        spec = next(r for r in mrta.load_world(args.world).robots if r.id == robot.id)
        (x, y), speed = spec.position, args.speed or spec.speed
    if args.at:
        x, y = (float(v) for v in args.at.split(","))
    base = Base(x, y, speed)
    # SIGINT/SIGTERM from the launcher: stop driving, then close the session (the site sees the robot go).
    stopping: list[int] = []
    signal.signal(signal.SIGTERM, lambda *_: stopping.append(1))
    signal.signal(signal.SIGINT, lambda *_: stopping.append(1))
    robot.report(position=(base.x, base.y), heading=base.heading, status="idle")
    leg, route = None, []
    while not stopping:
        new = robot.next_leg(timeout=0.0 if route else 0.2)  # a new leg replaces the one under way
        if new is not None:
            leg, route = new, [] if new.stop else [*new.path, new.position]
            if new.stop:
                robot.report(status="idle")  # taken off its task: stand still
        if route and leg is not None:
            time.sleep(0.05)
            if base.step_towards(route[0], 0.05):
                route.pop(0)
            robot.report(position=(base.x, base.y), heading=base.heading, status="moving")
            if not route:
                robot.arrived(leg)
    robot.close()


if __name__ == "__main__":
    main()
