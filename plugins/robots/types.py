"""What a robot class looks like in the simulator: body, size, colour, default speed.

A ``RobotType`` is what a ``register_robot_types`` hook registers. The simulator builds
one PyBullet body per robot from it; the site file still decides each robot's position,
speed and capabilities, so a type's ``speed`` and ``capabilities`` are only defaults for
robots that leave them out (and for the pictures, which colour robots by class).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Literal

Shape = Literal["box", "cylinder", "sphere"]


@dataclass(frozen=True)
class RobotType:
    name: str
    shape: Shape = "cylinder"
    # Footprint radius (cylinder, sphere) or half the side of a square footprint (box), in metres.
    radius: float = 0.25
    height: float = 0.3
    # RGBA, each 0..1.
    colour: tuple[float, float, float, float] = (0.5, 0.5, 0.5, 1.0)
    speed: float = 1.0
    mass: float = 10.0
    capabilities: dict[str, float] = field(default_factory=dict)
    description: str = ""

    def __post_init__(self) -> None:
        # A zero-sized body would make PyBullet reject the collision shape with a cryptic error.
        if self.radius <= 0 or self.height <= 0:
            raise ValueError(f"robot type {self.name!r}: radius and height must be positive")
        if self.speed <= 0:
            raise ValueError(f"robot type {self.name!r}: speed must be positive")


# Used for any robot class no plugin registered, so a new site runs before it has a plugin.
GENERIC = "generic"
