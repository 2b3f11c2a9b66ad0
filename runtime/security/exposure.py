"""Loopback unless told otherwise: a listen endpoint beyond this machine needs an opt-in."""

from __future__ import annotations

import ipaddress
import sys
from collections.abc import Iterable
from typing import IO

from mrta.core.errors import InputError

_LOCAL_NAMES = {"localhost", "localhost.localdomain", "ip6-localhost"}


def host_of(endpoint: str) -> str:
    """``tcp/127.0.0.1:7447#iface=lo`` -> ``127.0.0.1``; ``tcp/[::1]:7447`` -> ``::1``."""
    rest = endpoint.partition("/")[2].split("#", 1)[0].split("?", 1)[0]
    host = rest.rpartition(":")[0] if ":" in rest else rest
    return host.strip("[]")


def is_local(endpoint: str) -> bool:
    proto = endpoint.partition("/")[0]
    if proto.startswith("unixsock"):
        return True
    host = host_of(endpoint)
    if host.lower() in _LOCAL_NAMES:
        return True
    try:
        return ipaddress.ip_address(host).is_loopback
    except ValueError:
        return False  # a host name: it may resolve anywhere


def check_listen(endpoints: Iterable[str], allow_remote: bool, what: str, out: IO[str] | None = None) -> None:
    """Refuse non-loopback ``endpoints`` without ``allow_remote``; with it, warn naming each one."""
    remote = [e for e in endpoints if not is_local(e)]
    if not remote:
        return
    if not allow_remote:
        raise InputError(
            f"{what} would listen on {', '.join(remote)}, beyond this machine; "
            "use a 127.0.0.1 endpoint, or opt in with --allow-remote (launch file: allow_remote = true)"
        )
    stream = out if out is not None else sys.stderr
    for endpoint in remote:
        stream.write(f"warning: {what} listens on {endpoint}: reachable from other machines\n")
    stream.flush()
