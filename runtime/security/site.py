"""``mrta deploy init DIR --hosts a=ADDR,b=ADDR``: everything a multi-host site needs.

    DIR/ca/ca.pem, ca-key.pem       the site CA (keep ca-key.pem off the hosts)
    DIR/site.json                   what was made: hosts, their identities (``deploy rotate`` reads it)
    DIR/<host>/router.json5         the host's router: loopback for its processes, mutual
                                    TLS on ADDR:7448 for the other routers; its password
                                    dictionary and its ACL
    DIR/<host>/passwords.txt        user:password of the host's own identities, and of the
                                    routers that link to it (0600)
    DIR/<host>/tls/                 ca.pem, router.pem, router-key.pem, and a certificate
                                    per identity of the host (<id>.pem, <id>-key.pem)
    DIR/<host>/credentials/<id>.json5   per-identity user/password (0600), the host's identities only
    DIR/<host>/site.toml            a launch file for the host's processes
    DIR/<host>/world/               the site's world

Each host holds only its own secrets: the credentials and keys of the identities it runs
(an identity on two hosts, ``supervise``, has a password per host), and its router's
dictionary only those and the routers that link to it. Each router link carries the rules
of the identities behind it and nothing more: the hub lets host C's router forward only
what C's sensor may put, so a compromised host can say only what its own identities may.
``rotate_host`` gives one host new passwords, keys and certificates.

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
from mrta.runtime.security.acl import build_acl
from mrta.runtime.security.certs import Authority, write_cert, write_key
from mrta.runtime.security.credentials import DICTIONARY, client_fragment, new_password, write_private
from mrta.runtime.security.policy import role_of

LOCAL_PORT = 7447  # each host's processes reach their own router on loopback here
LINK_PORT = 7448  # routers reach each other here, over mutual TLS
MANIFEST = "site.json"

# Where the processes run by default: the hub thinks, the second host executes, the third senses.
DEFAULT_PLACEMENT = (("monitor", "infer", "allocate"), ("sim",), ("sensor",))
MRTA_ROLES = frozenset({"monitor", "infer", "allocate", "sim"})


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


def host_identities(hosts: Sequence[Host]) -> dict[str, dict[str, str]]:
    """host -> its identities (user -> role): its processes, a supervisor and the read-only
    ``run`` where mrta processes run, ``sensor`` where placed (on the hub if nowhere)."""
    out: dict[str, dict[str, str]] = {}
    for host in hosts:
        ids = {check_chunk(pid, "process id"): role_of(pid.split("-")[0]) for pid in host.processes}
        if any(role in MRTA_ROLES for role in ids.values()):
            ids.setdefault("supervise", "supervise")
            ids.setdefault("run", "observer")
        out[host.name] = ids
    if not any("sensor" in ids for ids in out.values()):
        out[hosts[0].name]["sensor"] = "sensor"
    return out


def _forwards(hosts: Sequence[Host], ids: Mapping[str, Mapping[str, str]], here: Host) -> dict[str, list[str]]:
    """The router links of ``here`` and, for each, the identities whose messages it brings."""
    hub = hosts[0]
    if here is hub:
        return {h.router: sorted(ids[h.name]) for h in hosts[1:]}
    behind = sorted({u for h in hosts if h is not here for u in ids[h.name]})
    return {hub.router: behind}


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
    ids = host_identities(hosts)
    ca = Authority.create(f"mrta {site} CA")
    write_cert(out / "ca" / "ca.pem", ca.cert)
    write_key(out / "ca" / "ca-key.pem", ca.key)
    manifest = {
        "site": site,
        "install_root": install_root,
        "hosts": [{"name": h.name, "address": h.address, "processes": list(h.processes)} for h in hosts],
        "identities": ids,
    }
    (out / MANIFEST).write_text(json.dumps(manifest, indent=2) + "\n", encoding="utf-8")
    # A router's own password (it presents it when it links to the hub) and every
    # identity's, one per host: nothing secret is shared between two hosts.
    links = {h.router: new_password() for h in hosts}
    for host in hosts:
        here = out / host.name
        _write_secrets(out, hosts, ids, host, ca, links[host.router], {u: new_password() for u in ids[host.name]})
        if host is not hosts[0]:
            _set_dictionary_line(out / hosts[0].name / DICTIONARY, host.router, links[host.router])
        if world is not None:
            _copy_world(Path(world), here / "world")
        if host.processes:
            root = Path(install_root) if install_root else here
            (here / "site.toml").write_text(launch_file(host, root, backend), encoding="utf-8")
    return out


def _write_secrets(
    out: Path,
    hosts: Sequence[Host],
    ids: Mapping[str, Mapping[str, str]],
    host: Host,
    ca: Authority,
    link_password: str,
    passwords: Mapping[str, str],
) -> None:
    """A host's keys, certificates, credentials, dictionary (its own lines) and router config."""
    here = out / host.name
    manifest = json.loads((out / MANIFEST).read_text(encoding="utf-8"))
    root = Path(manifest["install_root"]) if manifest.get("install_root") else here
    tls = here / "tls"
    write_cert(tls / "ca.pem", ca.cert)
    key, cert = ca.issue(host.router, [host.address, host.name])
    write_cert(tls / "router.pem", cert)
    write_key(tls / "router-key.pem", key)
    for pid in ids[host.name]:
        key, cert = ca.issue(pid, [host.address, host.name])
        write_cert(tls / f"{pid}.pem", cert)
        write_key(tls / f"{pid}-key.pem", key)
    for user, password in passwords.items():
        write_private(
            here / "credentials" / f"{user}.json5", json.dumps(client_fragment(user, password), indent=2) + "\n"
        )
        _set_dictionary_line(here / DICTIONARY, user, password)
    roles = {u: r for h in hosts for u, r in ids[h.name].items()}
    forwards = _forwards(hosts, ids, host)
    acl = build_acl(manifest["site"], roles, sorted(forwards), forwards)
    config = router_config(host, hosts[0], root, link_password, acl)
    write_private(here / "router.json5", _header(host) + json.dumps(config, indent=2) + "\n")


def _set_dictionary_line(path: Path, user: str, password: str) -> None:
    """Put (or replace) ``user``'s line in a router's password dictionary."""
    lines = path.read_text(encoding="utf-8").splitlines() if path.exists() else []
    kept = [line for line in lines if line.split(":", 1)[0] != user]
    write_private(path, "".join(f"{line}\n" for line in [*kept, f"{user}:{password}"]))


def rotate_host(folder: str | Path, name: str) -> list[str]:
    """New passwords, keys and certificates for host ``name``; the hosts whose folder changed."""
    out = Path(folder).resolve()
    try:
        manifest = json.loads((out / MANIFEST).read_text(encoding="utf-8"))
        ca = Authority.load(out / "ca" / "ca.pem", out / "ca" / "ca-key.pem")
    except (OSError, ValueError) as exc:
        raise InputError(f"{out}: not a folder made by `mrta deploy init` ({exc})") from None
    hosts = [Host(h["name"], h["address"], tuple(h["processes"])) for h in manifest["hosts"]]
    ids: dict[str, dict[str, str]] = manifest["identities"]
    host = next((h for h in hosts if h.name == name), None)
    if host is None:
        raise InputError(f"unknown host {name!r}; hosts: {', '.join(h.name for h in hosts)}")
    (out / host.name / DICTIONARY).unlink(missing_ok=True)
    shutil.rmtree(out / host.name / "credentials", ignore_errors=True)
    shutil.rmtree(out / host.name / "tls", ignore_errors=True)
    link = new_password()
    _write_secrets(out, hosts, ids, host, ca, link, {u: new_password() for u in ids[host.name]})
    changed = [host.name]
    if host is hosts[0]:
        # The hub's dictionary keeps the other routers' lines (their passwords did not change).
        for other in hosts[1:]:
            old = _link_password(out / other.name / "router.json5")
            if old is not None:
                _set_dictionary_line(out / host.name / DICTIONARY, other.router, old)
    else:
        _set_dictionary_line(out / hosts[0].name / DICTIONARY, host.router, link)
        changed.append(hosts[0].name)
    return changed


def _link_password(router_file: Path) -> str | None:
    """The password a host's router presents when it links (from its router.json5)."""
    text = router_file.read_text(encoding="utf-8")
    body = text[text.index("{") :]
    return json.loads(body).get("transport", {}).get("auth", {}).get("usrpwd", {}).get("password")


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
