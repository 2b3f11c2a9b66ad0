"""Robot types for the simulator (the ``register_robot_types`` hook).

``robot_type(class_name)`` finds the registered type of a robot class, falling back to
the ``generic`` type so that a site with a new class still runs.
"""

from __future__ import annotations

from mrta.plugins.robots.types import GENERIC, RobotType

__all__ = ["GENERIC", "RobotType", "robot_type"]


def robot_type(class_name: str) -> RobotType:
    from mrta.core import registry

    types = registry.registry("robot_type")
    found = types.get(class_name) or types.get(GENERIC)
    if found is None:
        # No plugin at all (even the built-in one was removed): an anonymous default still works.
        return RobotType(name=class_name)
    thing = found[0]
    if not isinstance(thing, RobotType):
        raise TypeError(f"robot type {class_name!r} registered by {found[1]} is not a RobotType")
    return thing
