"""The built-in robot types: the chemical laboratory's classes and a generic fallback."""

from __future__ import annotations

from collections.abc import Callable

from mrta.core.hookspecs import hookimpl
from mrta.plugins.robots.types import GENERIC, RobotType

# Footprints stay under ~0.22 m radius: sites (chemlab) park robots 0.5 m apart.
# Colours are chosen to stay distinct from the region zones' palette in the pictures.
TYPES: tuple[RobotType, ...] = (
    RobotType(
        name="water_carrier",
        shape="cylinder",
        radius=0.2,
        height=0.35,
        colour=(0.12, 0.47, 0.71, 1.0),
        speed=1.0,
        capabilities={"carry_water": 4.0},
        description="wheeled base with a water tank",
    ),
    RobotType(
        name="reagent_carrier",
        shape="box",
        radius=0.15,
        height=0.3,
        colour=(0.58, 0.40, 0.74, 1.0),
        speed=1.0,
        capabilities={"carry_reagent": 5.0},
        description="wheeled base with a reagent rack",
    ),
    RobotType(
        name="instrument_handler",
        shape="box",
        radius=0.16,
        height=0.45,
        colour=(0.84, 0.15, 0.16, 1.0),
        speed=0.8,
        capabilities={"carry_instruments": 3.0},
        description="cart with padded shelves for instruments",
    ),
    RobotType(
        name="mobile_manipulator",
        shape="cylinder",
        radius=0.22,
        height=0.6,
        colour=(0.09, 0.75, 0.81, 1.0),
        speed=1.0,
        capabilities={"carry_water": 3.0, "carry_reagent": 4.0, "carry_instruments": 2.0},
        description="base with an arm; carries a little of everything",
    ),
    RobotType(
        name=GENERIC,
        shape="sphere",
        radius=0.2,
        height=0.5,
        colour=(0.5, 0.5, 0.5, 1.0),
        speed=1.0,
        description="fallback for robot classes without a plugin",
    ),
)


@hookimpl
def register_robot_types(register: Callable[..., None]) -> None:
    for robot_type in TYPES:
        register(robot_type.name, robot_type)
