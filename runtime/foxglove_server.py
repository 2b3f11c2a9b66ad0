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
"""

from __future__ import annotations

import ipaddress
import threading
from typing import Any

import foxglove
from foxglove.websocket import ServerListener

from mrta.core.errors import InputError
from mrta.core.world import World
from mrta.runtime.bus.base import Bus, Handle, Sample
from mrta.runtime.foxglove_feed import SiteFeed

DEFAULT_HOST = "127.0.0.1"
DEFAULT_PORT = 8765
DEFAULT = f"{DEFAULT_HOST}:{DEFAULT_PORT}"
REFRESH = 2.0  # seconds between full-scene repeats for late viewers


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
    def __init__(self, wake: threading.Event) -> None:
        self._wake = wake

    def on_subscribe(self, client: Any, channel: Any) -> None:
        # Runs on the server's thread: only wake ours, which republishes the state.
        self._wake.set()


class LiveView:
    """A Foxglove WebSocket server showing one site's bus."""

    def __init__(self, site: str, world: World | None, host: str = DEFAULT_HOST, port: int = DEFAULT_PORT) -> None:
        self.feed = SiteFeed(site, world)
        self._wake = threading.Event()
        self._stop = threading.Event()
        try:
            self.server = foxglove.start_server(
                name=f"mrta {site}",
                host=host,
                port=port,
                context=self.feed.context,
                server_listener=_Listener(self._wake),
            )
        except Exception as exc:  # the SDK's bind errors are its own type; say what to do instead
            self.feed.close()
            raise InputError(
                f"--foxglove {host}:{port}: cannot listen there ({exc}); choose another port "
                f"(--foxglove {host}:0 takes any free one)"
            ) from None
        self.host = host
        self.port = int(self.server.port)
        self._handle: Handle | None = None
        self._bus: Bus | None = None
        self._thread = threading.Thread(target=self._refresh, name="foxglove-refresh", daemon=True)
        self._thread.start()

    @property
    def url(self) -> str:
        host = f"[{self.host}]" if ":" in self.host else self.host
        return f"ws://{host}:{self.port}"

    def attach(self, bus: Bus) -> None:
        """Follow ``bus`` from now on, and begin with what the site's queryables hold."""
        from mrta.runtime.recording import seed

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

    def close(self) -> None:
        self._stop.set()
        self._wake.set()
        if self._handle is not None:
            self._handle.undeclare()
            self._handle = None
        self._thread.join(timeout=5.0)
        self.feed.close()
        self.server.stop()

    def __enter__(self) -> LiveView:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()
