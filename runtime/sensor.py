"""Publish readings from your own sensors onto a site's bus.

    from mrta.runtime.sensor import Sensor

    with Sensor("chemlab", ["tcp/127.0.0.1:7447"]) as s:
        s.publish("p1", "water", 2.5)            # a reading: p1 holds 2.5 L of water now
        s.disturb("p3", "reagent", -4, mode="add")  # something took 4 g of reagent away

A reading is the truth about a region: the monitor verifies against it and the
simulator (if any) adopts it. ``disturb`` goes to the simulator, which changes its site
and publishes the resulting reading. The sensor opens its own Zenoh client session, waits
for the router link before the first publication, and closes it on exit.

Bad values never leave the sensor: an amount that is NaN, infinite, negative (readings
and ``set`` disturbances) or beyond ``mrta.core.world.MAX_MAGNITUDE`` raises
``BadValueError`` (a ``ValueError``) naming it, and nothing is published.
"""

from __future__ import annotations

from collections.abc import Sequence
from types import TracebackType
from typing import Literal

from mrta.core.world import check_value
from mrta.runtime import messages as m
from mrta.runtime.bus.base import Bus
from mrta.runtime.keys import Keys, check_chunk


class Sensor:
    """A sensor's session on a site's bus: readings and disturbances out (see the module's docstring).

    ``connect``: the router's endpoint(s) (default ``$MRTA_CONNECT`` or ``tcp/127.0.0.1:7447``);
    the credentials are ``$MRTA_CREDENTIALS``'s. ``name`` is the source the messages carry.
    """

    def __init__(
        self,
        site: str,
        connect: str | Sequence[str] | None = None,
        *,
        name: str = "sensor",
        bus: Bus | None = None,
        timeout: float = 10.0,
    ) -> None:
        self.keys = Keys(site)
        self.name = check_chunk(name, "sensor name")
        self._own = bus is None
        if bus is None:
            from mrta.runtime.bus.zenoh_bus import ZenohBus

            endpoints = [connect] if isinstance(connect, str) else connect
            bus = ZenohBus.open(endpoints, timeout=timeout)
        self.bus = bus

    def publish(self, region: str, resource: str, amount: float, unit: str = "") -> None:
        """A reading: ``region`` holds ``amount`` of ``resource`` now."""
        value = check_value(amount, f"reading of {resource} at {region}", non_negative=True)
        reading = m.ResourceReading(region=check_chunk(region, "region"), resource=resource, amount=value, unit=unit)
        self.bus.publish(self.keys.resource(region), m.encode(m.stamp(reading, self.name)))

    def disturb(self, region: str, resource: str, amount: float, mode: Literal["set", "add"] = "set") -> None:
        """Change a region from outside: ``set`` its amount, or ``add`` to it (either sign)."""
        if mode not in ("set", "add"):
            raise ValueError("mode is 'set' or 'add'")
        # "set" gives the new amount (never negative); "add" a change of either sign.
        value = check_value(amount, f"disturbance of {resource} at {region}", non_negative=mode == "set")
        d = m.Disturbance(region=check_chunk(region, "region"), resource=resource, amount=value, mode=mode)
        self.bus.publish(self.keys.disturbance(region), m.encode(m.stamp(d, self.name)))

    def fail_robot(self, robot: str, reason: str = "injected") -> None:
        """Report a robot failure (tests and demos of reallocation)."""
        f = m.RobotFailure(robot=check_chunk(robot, "robot"), reason=reason)
        self.bus.publish(self.keys.robot_failure(robot), m.encode(m.stamp(f, self.name)))

    def close(self) -> None:
        """Close the sensor's own session once what it published got out (``BusUnavailable`` if not)."""
        if self._own:
            try:
                self.bus.flush()
            finally:
                self.bus.close()

    def __enter__(self) -> Sensor:
        return self

    def __exit__(
        self, exc_type: type[BaseException] | None, exc: BaseException | None, tb: TracebackType | None
    ) -> None:
        self.close()
