"""Zenoh session configurations: loopback, explicit endpoints, no multicast scouting.

Every session mrta opens goes through these builders so that the safe defaults cannot
be forgotten: multicast scouting off (it would send UDP packets to the LAN), gossip
limited to direct neighbours, explicit ``tcp/127.0.0.1:<port>`` endpoints. Processes
are Zenoh *clients* (a client listens on nothing); the site's single router is the
only session that listens. Since Zenoh 1.9 peers no longer relay for each other, so
clients-to-one-router is the topology that works.
"""

from __future__ import annotations

import json
import os
import socket
from collections.abc import Sequence
from typing import Any

from mrta.core.errors import InputError

DEFAULT_PORT = 7447
DEFAULT_ENDPOINT = f"tcp/127.0.0.1:{DEFAULT_PORT}"
# ``MRTA_CONNECT`` lets an operator point every process at a remote router without flags.
ENV_CONNECT = "MRTA_CONNECT"
LEASE_MS = 4000


def free_port(host: str = "127.0.0.1") -> int:
    """A TCP port nobody listens on now (bind to port 0, read it back, release it)."""
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind((host, 0))
        return int(s.getsockname()[1])


def loopback_endpoint(port: int | None = None) -> str:
    return f"tcp/127.0.0.1:{port if port is not None else free_port()}"


def endpoint_problem(endpoint: str) -> str | None:
    """Why ``endpoint`` is not a Zenoh endpoint we can use, or ``None``.

    ``<proto>/<host>:<port>`` (``tcp``, ``tls``, ``quic``, ``udp``; port 0-65535, 0 meaning
    a free one where we listen), optionally followed by Zenoh's ``?metadata`` or
    ``#config``; ``unixsock-stream/<path>``.
    """
    if not isinstance(endpoint, str):
        return f"{endpoint!r} is not an endpoint"
    proto, _, rest = endpoint.partition("/")
    if proto not in {"tcp", "tls", "quic", "udp", "unixsock-stream"} or not rest:
        return f"bad Zenoh endpoint {endpoint!r}; expected e.g. tcp/127.0.0.1:7447"
    if proto == "unixsock-stream":
        return None
    address = rest.split("?", 1)[0].split("#", 1)[0]
    host, colon, port = address.rpartition(":")
    if not colon or not host:
        return f"bad Zenoh endpoint {endpoint!r}: no port; expected {proto}/HOST:PORT, e.g. {proto}/127.0.0.1:7447"
    if not port.isdigit() or int(port) > 65535:
        return f"bad Zenoh endpoint {endpoint!r}: port {port!r} is not a number from 0 to 65535"
    return None


def check_endpoint(endpoint: str) -> str:
    problem = endpoint_problem(endpoint)
    if problem is not None:
        raise InputError(problem)
    return endpoint


def _base(mode: str) -> dict[str, Any]:
    return {
        "mode": mode,
        "scouting/multicast/enabled": False,
        # Gossip only to direct neighbours: a session never learns (and dials) addresses
        # beyond the endpoints we gave it.
        "scouting/gossip/enabled": True,
        "scouting/gossip/multihop": False,
        # Shared memory is an optimisation we do not need; keep the transport plain TCP.
        "transport/shared_memory/enabled": False,
        # A link silent for LEASE_MS is closed: a frozen (SIGSTOPped) process loses its
        # session, hence its liveliness token, within that time instead of Zenoh's 10 s, so
        # health stops calling it alive; on resume it reconnects and recovers (see zenoh_bus).
        "transport/link/tx/lease": LEASE_MS,
        "transport/link/tx/keep_alive": 4,
        # Advanced publishers timestamp what they cache (history by age needs it).
        "timestamping/enabled": True,
    }


def client_settings(connect: Sequence[str]) -> dict[str, Any]:
    settings = _base("client")
    settings["connect/endpoints"] = [check_endpoint(e) for e in connect]
    settings["listen/endpoints"] = []
    return settings


def router_settings(listen: Sequence[str] | None, connect: Sequence[str] | None = ()) -> dict[str, Any]:
    """A site router: listens on ``listen``, links to other routers on ``connect``.

    ``None`` leaves the endpoints to the config file (``mrta router --zenoh-config``).
    """
    settings = _base("router")
    if listen is not None:
        settings["listen/endpoints"] = [check_endpoint(e) for e in listen]
    if connect is not None:
        settings["connect/endpoints"] = [check_endpoint(e) for e in connect]
    # The router answers admin queries only on loopback clients' request; no REST plugin.
    settings["adminspace/enabled"] = False
    return settings


def build(settings: dict[str, Any], config_file: str | None = None) -> Any:
    """A ``zenoh.Config`` from an optional JSON5 file plus our settings on top."""
    import zenoh

    if config_file:
        try:
            config = zenoh.Config.from_file(config_file)
        except Exception as exc:  # zenoh raises its own ZError with a readable message
            raise InputError(f"cannot read Zenoh config {config_file}: {exc}") from None
    else:
        config = zenoh.Config()
    for key, value in settings.items():
        config.insert_json5(key, json.dumps(value))
    if settings.get("mode") == "client":
        for key, value in client_auth().items():
            config.insert_json5(key, json.dumps(value))
    return config


def client_auth(credentials: str | None = None) -> dict[str, Any]:
    """User/password settings from ``credentials`` or ``$MRTA_CREDENTIALS`` (a file path); none if unset.

    The password is read from the file here, in the process that uses it, so it never
    appears on a command line or in a child's environment.
    """
    from mrta.runtime.security.credentials import ENV_CREDENTIALS, read_usrpwd

    path = credentials or os.environ.get(ENV_CREDENTIALS)
    if not path:
        return {}
    user, password = read_usrpwd(path)
    return {"transport/auth/usrpwd/user": user, "transport/auth/usrpwd/password": password}


def user_of(config: Any) -> str | None:
    """The ``transport.auth.usrpwd.user`` of a ``zenoh.Config`` (None: it authenticates as nobody)."""
    user = json.loads(str(config)).get("transport", {}).get("auth", {}).get("usrpwd", {}).get("user")
    return str(user) if user else None


def listen_endpoints(config: Any) -> list[str]:
    """The listen endpoints a ``zenoh.Config`` holds (a list, or per-mode lists: the router's)."""
    endpoints = json.loads(str(config)).get("listen", {}).get("endpoints") or []
    if isinstance(endpoints, dict):
        endpoints = endpoints.get("router") or []
    return [str(e) for e in endpoints]


def file_listen_endpoints(config_file: str) -> list[str]:
    """The listen endpoints ``config_file`` itself sets (not Zenoh's all-interfaces default)."""
    import zenoh

    config = build({}, config_file)
    given = json.loads(str(config)).get("listen", {}).get("endpoints")
    if given == json.loads(str(zenoh.Config())).get("listen", {}).get("endpoints"):
        return []
    return listen_endpoints(config)


def default_connect() -> list[str]:
    value = os.environ.get(ENV_CONNECT)
    if value is None:
        return [DEFAULT_ENDPOINT]
    problem = endpoint_problem(value)
    if problem is not None:
        raise InputError(f"${ENV_CONNECT}: {problem}")
    return [value]
