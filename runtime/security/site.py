"""``mrta deploy init DIR --hosts a=ADDR,b=ADDR``: everything a multi-host site needs.

    DIR/ca/ca.pem, ca-key.pem       the site CA (keep ca-key.pem off the hosts)
    DIR/acl.json5                   the generated ACL (also inside each router.json5)
    DIR/<host>/router.json5         the host's router: loopback for its processes, mutual
                                    TLS on ADDR:7448 for the other routers; its password
                                    dictionary and the ACL
    DIR/<host>/passwords.txt        user:password of every identity (0600)
    DIR/<host>/tls/                 ca.pem, router.pem, router-key.pem, and a certificate
                                    per process of the host (<id>.pem, <id>-key.pem)
    DIR/<host>/credentials/<id>.json5   per-identity user/password (0600)
    DIR/<host>/site.toml            a launch file for the host's processes
    DIR/<host>/world/               the site's world

The first host is the hub: the others' routers link to it. Paths inside the files are
absolute: ``--install-root`` is where each host's folder will be copied on that host
(e.g. ``/etc/mrta``); by default the folders are used in place.
"""

from __future__ import annotations

import json
import shutil
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from mrta.core.errors import InputError
from mrta.runtime.keys import check_chunk
from mrta.runtime.security.acl import acl_json5, build_acl
from mrta.runtime.security.certs import Authority, write_cert, write_key
from mrta.runtime.security.credentials import client_fragment, new_password, write_private
from mrta.runtime.security.policy import role_of

LOCAL_PORT = 7447  # each host's processes reach their own router on loopback here
LINK_PORT = 7448  # routers reach each other here, over mutual TLS

# Where the processes run by default: the hub thinks, the second host executes, the third senses.
DEFAULT_PLACEMENT = (("monitor", "infer", "allocate"), ("sim",), ("sensor",))


@dataclass(frozen=True)
class Host:
    name: str
    address: str
    processes: tuple[str, ...] = ()

    @property
    def router(self) -> str:
        return f"router-{self.name}"


def parse_hosts(text: str, placement: Mapping[str, Sequence[str]] | None = None) -> list[Host]:
    """``a=198.18.0.1,b=198.18.0.2`` (or just ``a,b``: the names are the addresses)."""
    hosts: list[Host] = []
    for i, item in enumerate(p.strip() for p in text.split(",") if p.strip()):
        name, _, address = item.partition("=")
        check_chunk(name, "host name")
        if placement is not None and name in placement:
            procs = tuple(placement[name])
        else:
            procs = DEFAULT_PLACEMENT[i] if i < len(DEFAULT_PLACEMENT) else ()
        hosts.append(Host(name, address or name, procs))
    if not hosts:
        raise InputError("--hosts: give at least one host, e.g. --hosts a=198.18.0.1,b=198.18.0.2")
    if len({h.name for h in hosts}) != len(hosts):
        raise InputError("--hosts: a host name is given twice")
    return hosts


def endpoint(proto: str, address: str, port: int) -> str:
    return f"{proto}/[{address}]:{port}" if ":" in address else f"{proto}/{address}:{port}"


def init_site(
    folder: str | Path,
    hosts: Sequence[Host],
    *,
    site: str,
    world: str | Path | None = None,
    install_root: str | None = None,
    backend: str = "symbolic",
) -> Path:
    out = Path(folder).resolve()
    if out.exists() and any(out.iterdir()):
        raise InputError(f"{out} is not empty; deploy init writes a new folder (remove it or pick another)")
    out.mkdir(parents=True, exist_ok=True)
    identities: dict[str, str] = {"run": "observer", "sensor": "sensor"}
    for host in hosts:
        for pid in host.processes:
            identities[check_chunk(pid, "process id")] = role_of(pid.split("-")[0])
        if any(role_of(p.split("-")[0]) in {"monitor", "infer", "allocate", "sim"} for p in host.processes):
            identities.setdefault("supervise", "supervise")
    routers = [h.router for h in hosts]
    passwords = {u: new_password() for u in [*identities, *routers]}
    ca = Authority.create(f"mrta {site} CA")
    write_cert(out / "ca" / "ca.pem", ca.cert)
    write_key(out / "ca" / "ca-key.pem", ca.key)
    (out / "acl.json5").write_text(acl_json5(site, identities, routers), encoding="utf-8")
    acl = build_acl(site, identities, routers)
    hub = hosts[0]
    for host in hosts:
        here = out / host.name
        root = Path(install_root) if install_root else here
        tls = here / "tls"
        write_cert(tls / "ca.pem", ca.cert)
        key, cert = ca.issue(host.router, [host.address, host.name])
        write_cert(tls / "router.pem", cert)
        write_key(tls / "router-key.pem", key)
        for pid in dict.fromkeys([*host.processes, "sensor"]):
            key, cert = ca.issue(pid, [host.address, host.name])
            write_cert(tls / f"{pid}.pem", cert)
            write_key(tls / f"{pid}-key.pem", key)
        write_private(here / "passwords.txt", "".join(f"{u}:{p}\n" for u, p in passwords.items()))
        for user in identities:
            write_private(
                here / "credentials" / f"{user}.json5",
                json.dumps(client_fragment(user, passwords[user]), indent=2) + "\n",
            )
        config = router_config(host, hub, root, passwords[host.router], acl)
        write_private(here / "router.json5", _header(host) + json.dumps(config, indent=2) + "\n")
        if world is not None:
            _copy_world(Path(world), here / "world")
        if host.processes:
            (here / "site.toml").write_text(launch_file(host, root, backend), encoding="utf-8")
    return out


def router_config(host: Host, hub: Host, root: Path, password: str, acl: dict[str, Any]) -> dict[str, Any]:
    tls = root / "tls"
    return {
        "mode": "router",
        "listen": {
            "endpoints": [f"tcp/127.0.0.1:{LOCAL_PORT}", endpoint("tls", host.address, LINK_PORT)],
        },
        "connect": {"endpoints": [] if host is hub else [endpoint("tls", hub.address, LINK_PORT)]},
        "scouting": {"multicast": {"enabled": False}, "gossip": {"enabled": True, "multihop": False}},
        "adminspace": {"enabled": False},
        "transport": {
            "shared_memory": {"enabled": False},
            "auth": {
                "usrpwd": {
                    "user": host.router,
                    "password": password,
                    "dictionary_file": str(root / "passwords.txt"),
                }
            },
            "link": {
                "tls": {
                    "root_ca_certificate": str(tls / "ca.pem"),
                    "listen_certificate": str(tls / "router.pem"),
                    "listen_private_key": str(tls / "router-key.pem"),
                    "connect_certificate": str(tls / "router.pem"),
                    "connect_private_key": str(tls / "router-key.pem"),
                    "enable_mtls": True,
                    "verify_name_on_connect": True,
                }
            },
        },
        "access_control": acl,
    }


def _header(host: Host) -> str:
    return (
        f"// Router of host {host.name} ({host.address}), made by `mrta deploy init`.\n"
        f"// Start: mrta router --zenoh-config router.json5 --allow-remote  (it listens on {host.address}).\n"
    )


def launch_file(host: Host, root: Path, backend: str) -> str:
    lines = [
        f"# Host {host.name}: its processes, connected to the host's own router (started separately).",
        f"# Start: MRTA_CREDENTIALS_DIR={root / 'credentials'} mrta launch {root / 'site.toml'}",
        "[launch]",
        f'world = "{root / "world"}"',
        'router = ""',
        f'connect = "tcp/127.0.0.1:{LOCAL_PORT}"',
        "supervised = true",
        "",
    ]
    for pid in host.processes:
        kind = role_of(pid.split("-")[0])
        if kind == "sensor":
            continue  # sensors publish with `mrta publish` or your own code
        lines += ["[[process]]", f'id = "{pid}"', f'kind = "{kind}"']
        if kind == "infer":
            lines.append(f'args = ["--backend", "{backend}", "--prompt-set", "default"]')
        if kind == "sim":
            lines.append('args = ["--speedup", "20", "--engine", "kinematic"]')
        lines.append("")
    return "\n".join(lines)


def _copy_world(src: Path, dest: Path) -> None:
    if not src.exists():
        raise InputError(f"--world {src}: no such file or folder")
    if src.is_dir():
        shutil.copytree(src, dest, ignore=shutil.ignore_patterns("__pycache__", "*.mcap"))
    else:
        dest.mkdir(parents=True, exist_ok=True)
        shutil.copy2(src, dest / "world.toml")
