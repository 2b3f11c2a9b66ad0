"""Publish readings from your own sensors onto a site's bus.

    from mrta.runtime.sensor import Sensor

    with Sensor("chemlab", ["tcp/127.0.0.1:7447"]) as s:
        s.publish("p1", "water", 2.5)            # a reading: p1 holds 2.5 L of water now
        s.disturb("p3", "reagent", -4, mode="add")  # something took 4 g of reagent away

A reading is the truth about a region: the monitor verifies against it and the
simulator (if any) adopts it. ``disturb`` goes to the simulator, which changes its site
and publishes the resulting reading. The sensor opens its own Zenoh client session, waits
for the router link before the first publication, and closes it on exit.

Delivery is confirmed: ``publish`` and ``disturb`` return once the consumer (the monitor
for readings, the executor for disturbances) answers that it took the sample (its
receipt on ``…/<region>/<sensor>/ack``), asking again while no consumer is up, for at most
``wait`` seconds (``wait=0``: do not wait). ``NotDelivered`` (a ``BusError``) says why when
no receipt comes: refused by the consumer (and why), no consumer up, or a consumer that
never heard it (the router's ACL refused it, or it was lost). The sensor publishes under
its own identity — the user name of its credentials — and the key says so
(``resource/<region>/<name>``), whatever a payload claims.

Bad values never leave the sensor: an amount that is NaN, infinite, negative (readings
and ``set`` disturbances) or beyond ``mrta.core.world.MAX_MAGNITUDE`` raises
``BadValueError`` (a ``ValueError``) naming it, and nothing is published.
"""

from __future__ import annotations

import time
from collections.abc import Sequence
from types import TracebackType
from typing import Literal

from mrta.core.errors import BusError, InputError
from mrta.core.world import check_value
from mrta.runtime import messages as m
from mrta.runtime.bus.base import Bus
from mrta.runtime.keys import Keys, check_chunk

WAIT = 10.0  # seconds publish/disturb wait for the consumer's receipt by default
ASK_EVERY = 0.2  # seconds between two questions to the consumer


class NotDelivered(BusError):
    """No consumer confirmed a reading or disturbance within the wait; the message says why."""


class Sensor:
    """A sensor's session on a site's bus: readings and disturbances out (see the module's docstring).

    ``connect``: the router's endpoint(s) (default ``$MRTA_CONNECT`` or ``tcp/127.0.0.1:7447``);
    the credentials are ``$MRTA_CREDENTIALS``'s. ``name`` is the sender, and must be the credentials'
    identity (the default).
    """

    def __init__(
        self,
        site: str,
        connect: str | Sequence[str] | None = None,
        *,
        name: str | None = None,
        bus: Bus | None = None,
        timeout: float = 10.0,
        wait: float = WAIT,
    ) -> None:
        self.keys = Keys(site)
        self._own = bus is None
        if bus is None:
            from mrta.runtime.bus.zenoh_bus import ZenohBus

            endpoints = [connect] if isinstance(connect, str) else connect
            bus = ZenohBus.open(endpoints, timeout=timeout)
        self.bus = bus
        # The key names the sender, and the ACL lets a session put only under its own user name.
        identity = getattr(bus, "identity", None)
        if name is not None and identity is not None and name != identity:
            if self._own:
                bus.close()
            raise InputError(
                f"sensor name {name!r}: these credentials are identity {identity!r}, and a sensor publishes "
                f"only under its own identity (leave the name out, or use {name!r}'s credentials)"
            )
        self.name = check_chunk(name or identity or "sensor", "sensor name")
        self.wait = wait

    def publish(self, region: str, resource: str, amount: float, unit: str = "", wait: float | None = None) -> None:
        """A reading: ``region`` holds ``amount`` of ``resource`` now (waits for the monitor's receipt)."""
        value = check_value(amount, f"reading of {resource} at {region}", non_negative=True)
        reading = m.ResourceReading(region=check_chunk(region, "region"), resource=resource, amount=value, unit=unit)
        self._send(self.keys.resource(region, self.name), m.stamp(reading, self.name), "monitor", wait)  # type: ignore[arg-type]

    def disturb(
        self, region: str, resource: str, amount: float, mode: Literal["set", "add"] = "set", wait: float | None = None
    ) -> None:
        """Change a region from outside: ``set`` its amount, or ``add`` to it (either sign); waits for the executor's receipt."""
        if mode not in ("set", "add"):
            raise ValueError("mode is 'set' or 'add'")
        # "set" gives the new amount (never negative); "add" a change of either sign.
        value = check_value(amount, f"disturbance of {resource} at {region}", non_negative=mode == "set")
        d = m.Disturbance(region=check_chunk(region, "region"), resource=resource, amount=value, mode=mode)
        self._send(self.keys.disturbance(region, self.name), m.stamp(d, self.name), "executor (sim)", wait)  # type: ignore[arg-type]

    def _send(self, key: str, msg: m.ResourceReading | m.Disturbance, consumer: str, wait: float | None) -> None:
        payload = m.encode(msg)
        self.bus.publish(key, payload)
        wait = self.wait if wait is None else wait
        if wait > 0:
            self._confirm(key, payload, msg, consumer, wait)

    def _confirm(
        self, key: str, payload: bytes, msg: m.ResourceReading | m.Disturbance, consumer: str, wait: float
    ) -> None:
        """Ask the consumer for its receipt until it shows ``msg``, refuses it, or ``wait`` is over."""
        what = f"{type(msg).__name__} {msg.resource} at {msg.region}"
        deadline = time.monotonic() + wait
        answered = False
        decoder = m.Decoder()
        while True:
            replies = self.bus.query(f"{key}/ack", timeout=max(0.05, min(1.0, deadline - time.monotonic())))
            receipts = [r for s in replies if isinstance(r := decoder.decode(s.payload, s.key), m.Receipt)]
            for receipt in receipts:
                refusal = receipt.refused.get(msg.resource)
                if refusal is not None and refusal.sent == msg.sent:
                    raise NotDelivered(f"{what}: refused by the {consumer}: {refusal.why}")
                if receipt.heard.get(msg.resource, -1.0) >= msg.sent:
                    return
            if receipts and not answered:
                # A consumer just came up: make sure it gets the sample (a repeat is harmless:
                # the same ``sent`` from the same sender is taken once).
                answered = True
                self.bus.publish(key, payload)
            if time.monotonic() >= deadline:
                break
            time.sleep(ASK_EVERY)
        if not answered:
            raise NotDelivered(
                f"{what}: no {consumer} answered within {wait:g} s (is the site running? "
                f"the {consumer} confirms what it receives)"
            )
        raise NotDelivered(
            f"{what}: the {consumer} is up but never received it within {wait:g} s: the router refused it "
            f"(may identity {self.name!r} publish it? see the ACL) or it was lost"
        )

    def fail_robot(self, robot: str, reason: str = "injected") -> None:
        """Report a robot failure (tests and demos of reallocation)."""
        f = m.RobotFailure(robot=check_chunk(robot, "robot"), reason=reason)
        self.bus.publish(self.keys.robot_failure(robot), m.encode(m.stamp(f, self.name)))

    def close(self, flush: bool = True) -> None:
        """Close the sensor's own session once what it published got out (``BusUnavailable`` if not)."""
        if self._own:
            try:
                if flush:
                    self.bus.flush()
            finally:
                self.bus.close()

    def __enter__(self) -> Sensor:
        return self

    def __exit__(
        self, exc_type: type[BaseException] | None, exc: BaseException | None, tb: TracebackType | None
    ) -> None:
        self.close(flush=exc_type is None)  # a failure already said why: no second wait
