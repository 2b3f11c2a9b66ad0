"""``mrta run --foxglove [HOST:PORT]``: the running site, live, over Foxglove's WebSocket protocol.

``LiveView(site, world, host, port)`` starts the Foxglove SDK's WebSocket server on its
own context and a ``SiteFeed`` on it (the same channels as a recording: bus messages as
JSON with schemas, ``/scene``, ``/levels/<region>``, ``/log``); ``attach(bus)`` then
subscribes to ``mrta/<site>/**``. Foxglove (app or web, "Open connection" → Foxglove
WebSocket → ``ws://127.0.0.1:8765``) shows it with the layout in docs/foxglove-layout.json.

Scene entities persist in Foxglove until replaced, and a viewer that connects late has
seen none of them: whenever a client subscribes, and every ``REFRESH`` seconds, the whole
scene and every level row are published again (this context has no file sink, so a
recording never holds these repeats).

The server listens on loopback unless told otherwise: ``check_endpoint`` refuses any
other address unless the caller opted in (``--foxglove-allow-remote``), because the
protocol has no authentication and shows everything on the site's bus.

Both subprotocols are accepted, ``foxglove.sdk.v1`` and the older ``foxglove.websocket.v1``
(``mrta.runtime.foxglove.bridge``: the SDK's server listens on a private loopback port).

**Client publish**: a Foxglove client may advertise a channel ``/disturbance`` (or
``/mrta/<site>/disturbance/<region>``), encoding ``json``, and send
``{"region": "p1", "resource": "water", "amount": 2.5, "mode": "set"}`` (Foxglove's
Publish panel): the live view publishes it on the bus as a ``Disturbance`` from the
``sensor`` identity (the run's own credentials for it), never as itself (it only reads).
A message that does not decode, names an unknown region or resource, or carries a bad
amount is counted (``refused``) and logged, never published. Without sensor credentials
client publish is not offered.
"""

from __future__ import annotations

import ipaddress
import logging
import queue
import threading
from collections.abc import Sequence
from typing import Any

import foxglove
import msgspec
from foxglove.websocket import Capability, ServerListener

from mrta.core.errors import InputError
from mrta.core.world import World
from mrta.runtime import messages as m
from mrta.runtime.bus.base import Bus, Handle, Sample
from mrta.runtime.foxglove.feed import SiteFeed

DEFAULT_HOST = "127.0.0.1"
DEFAULT_PORT = 8765
DEFAULT = f"{DEFAULT_HOST}:{DEFAULT_PORT}"
REFRESH = 2.0  # seconds between full-scene repeats for late viewers
DISTURBANCE_TOPIC = "/disturbance"

log = logging.getLogger("mrta.foxglove")


def parse_endpoint(text: str, option: str = "--foxglove") -> tuple[str, int]:
    """``HOST:PORT``, ``:PORT``, ``PORT`` or ``HOST`` → (host, port); one clear line when malformed."""
    value = text.strip()
    host, sep, port_text = value.rpartition(":")
    if not sep:
        host, port_text = ("", value) if value.isdigit() else (value, str(DEFAULT_PORT))
    host = host.strip("[]") or DEFAULT_HOST
    try:
        port = int(port_text)
    except ValueError:
        raise InputError(
            f"{option} {text}: the port {port_text!r} is not a number; use HOST:PORT, e.g. {DEFAULT}"
        ) from None
    if not 0 <= port <= 65535:
        raise InputError(f"{option} {text}: port {port} is out of range; use 0..65535 (0: any free port)")
    return host, port


def is_loopback(host: str) -> bool:
    if host == "localhost":
        return True
    try:
        return ipaddress.ip_address(host).is_loopback
    except ValueError:
        return False


def check_endpoint(host: str, port: int, allow_remote: bool, option: str = "--foxglove") -> str | None:
    """Refuse a non-loopback address without the opt-in; with it, the warning to print."""
    if is_loopback(host):
        return None
    if not allow_remote:
        raise InputError(
            f"{option} {host}:{port}: not a loopback address; the live view has no authentication and shows "
            f"the whole site, so serving it beyond this machine needs --foxglove-allow-remote"
        )
    return (
        f"[run] WARNING: the Foxglove live view listens on {host}:{port}: anyone who can reach that address "
        f"sees the site's bus, without authentication"
    )


class _Listener(ServerListener):
    def __init__(self, wake: threading.Event, inbox: queue.Queue[tuple[str, bytes]]) -> None:
        self._wake = wake
        self._inbox = inbox
        self._topics: dict[tuple[int, int], str] = {}  # (client, client channel) -> topic

    def on_subscribe(self, client: Any, channel: Any) -> None:
        # Runs on the server's thread: only wake ours, which republishes the state.
        self._wake.set()

    def on_client_advertise(self, client: Any, channel: Any) -> None:
        self._topics[(client.id, channel.id)] = channel.topic

    def on_client_unadvertise(self, client: Any, client_channel_id: int) -> None:
        self._topics.pop((client.id, client_channel_id), None)

    def on_message_data(self, client: Any, client_channel_id: int, data: bytes) -> None:
        # The server's thread again: hand it over, the bus is published from ours.
        self._inbox.put((self._topics.get((client.id, client_channel_id), ""), bytes(data)))


class LiveView:
    """A Foxglove WebSocket server showing one site's bus (and taking disturbances from clients)."""

    def __init__(self, site: str, world: World | None, host: str = DEFAULT_HOST, port: int = DEFAULT_PORT) -> None:
        from mrta.runtime.foxglove.bridge import SubprotocolBridge

        self.feed = SiteFeed(site, world)
        self.world = world
        self._wake = threading.Event()
        self._stop = threading.Event()
        self._inbox: queue.Queue[tuple[str, bytes]] = queue.Queue()
        self.published = 0  # disturbances from clients put on the bus
        self.refused = 0  # client messages not published (see the module's docstring)
        self._sensor: Any = None
        try:
            # The SDK's own server, privately on loopback; the bridge is the public address.
            self.server = foxglove.start_server(
                name=f"mrta {site}",
                host="127.0.0.1",
                port=0,
                context=self.feed.context,
                server_listener=_Listener(self._wake, self._inbox),
                capabilities=[Capability.ClientPublish],
                supported_encodings=["json"],
            )
            try:
                self.bridge = SubprotocolBridge(host, port, f"ws://127.0.0.1:{int(self.server.port)}")
            except BaseException:
                self.server.stop()
                raise
        except Exception as exc:  # the SDK's bind errors are its own type; say what to do instead
            self.feed.close()
            raise InputError(
                f"--foxglove {host}:{port}: cannot listen there ({exc}); choose another port "
                f"(--foxglove {host}:0 takes any free one)"
            ) from None
        self.host = host
        self.port: int = self.bridge.port
        self._handle: Handle | None = None
        self._bus: Bus | None = None
        self._thread = threading.Thread(target=self._refresh, name="foxglove-refresh", daemon=True)
        self._thread.start()
        self._publisher = threading.Thread(target=self._publish_loop, name="foxglove-publish", daemon=True)
        self._publisher.start()

    @property
    def url(self) -> str:
        host = f"[{self.host}]" if ":" in self.host else self.host
        return f"ws://{host}:{self.port}"

    def attach(self, bus: Bus, sensor: Any = None) -> None:
        """Follow ``bus`` from now on, and begin with what the site's queryables hold.

        ``sensor``: a ``mrta.Sensor`` (its own session, as the ``sensor`` identity) for the
        disturbances clients publish; without one they are refused.
        """
        from mrta.runtime.recording.recorder import seed

        self._sensor = sensor
        self._bus = bus
        self._handle = bus.subscribe(f"mrta/{self.feed.site}/**", self._on_sample)
        seed(bus, self.feed.site, self.feed.on_message)
        self._wake.set()

    def _on_sample(self, sample: Sample) -> None:
        self.feed.on_message(sample.key, sample.payload)

    def log_line(self, line: str, log_time: int | None = None) -> None:
        self.feed.log_line(line, log_time)

    def _refresh(self) -> None:
        while not self._stop.is_set():
            self._wake.wait(REFRESH)
            self._wake.clear()
            if not self._stop.is_set():
                self.feed.publish_state()

    def attach_sensor(self, connect: Sequence[str], credentials: str | None) -> None:
        """Take client disturbances, published as the identity of ``credentials`` (a sensor's)."""
        from mrta.runtime.bus.zenoh_bus import ZenohBus
        from mrta.runtime.sensor import Sensor

        bus = ZenohBus.open(list(connect), timeout=15.0, config_file=credentials)
        # The sender is the credentials' identity (the key names it; the ACL binds it).
        self._sensor = Sensor(self.feed.site, bus=bus)
        self._sensor_bus = bus

    def _publish_loop(self) -> None:
        while not self._stop.is_set():
            try:
                topic, data = self._inbox.get(timeout=0.2)
            except queue.Empty:
                continue
            problem = self._publish_disturbance(topic, data)
            if problem is not None:
                self.refused += 1
                log.warning("a client's message on %s was not published: %s", topic or "?", problem)

    def _publish_disturbance(self, topic: str, data: bytes) -> str | None:
        """Publish a client's disturbance as the sensor; why not, or None."""
        prefix = f"/mrta/{self.feed.site}/disturbance/"
        if topic != DISTURBANCE_TOPIC and not topic.startswith(prefix):
            return f"clients may publish only on {DISTURBANCE_TOPIC} (or {prefix}<region>)"
        if self._sensor is None:
            return "no sensor credentials: this live view takes no disturbances"
        try:
            raw = msgspec.json.decode(data)
            if not isinstance(raw, dict):
                raise msgspec.ValidationError("expected a JSON object")
            raw.pop("kind", None)
            if topic.startswith(prefix):
                raw.setdefault("region", topic[len(prefix) :])
            d = msgspec.convert(raw, m.Disturbance)
        except (msgspec.DecodeError, msgspec.ValidationError) as exc:
            return f'not a disturbance ({exc}); send {{"region", "resource", "amount", "mode": "set"|"add"}}'
        if self.world is not None and (
            d.region not in self.world.region_by_id or d.resource not in self.world.resource_by_name
        ):
            return f"no region {d.region!r} with resource {d.resource!r} in this site"
        try:
            self._sensor.disturb(d.region, d.resource, d.amount, mode=d.mode)
        except (ValueError, Exception) as exc:  # BadValueError, a bad key chunk, a bus failure
            return str(exc)
        self.published += 1
        log.info("a client's disturbance: %s %s %s %g", d.region, d.resource, d.mode, d.amount)
        return None

    def close(self) -> None:
        self._stop.set()
        self._wake.set()
        if self._handle is not None:
            self._handle.undeclare()
            self._handle = None
        self._thread.join(timeout=5.0)
        self._publisher.join(timeout=5.0)
        self.bridge.close()
        self.feed.close()
        self.server.stop()
        sensor_bus = getattr(self, "_sensor_bus", None)
        if sensor_bus is not None:
            sensor_bus.close()

    def __enter__(self) -> LiveView:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()
