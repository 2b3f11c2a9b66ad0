"""``mrta deploy init DIR --hosts …``, ``deploy rotate DIR HOST`` and ``mrta deploy acl``: a site's security, generated.

``init`` writes a CA, per-router and per-process certificates, router configs linked
over mutual TLS, per-identity credentials, the ACL and a launch file per host, each host
only its own secrets (see ``mrta.runtime.security.site``); ``rotate`` replaces one host's. ``acl`` prints the router ACL for a set of process ids,
generated from ``runtime/keys.py`` and the key policy, so it can never drift by hand.
"""

from __future__ import annotations

import argparse
import sys

from mrta.core.errors import InputError
from mrta.runtime.cli.common import show_help

DEFAULT_IDS = "monitor,infer,allocate,sim,supervise,sensor,run"


def register(sub: argparse._SubParsersAction) -> None:  # type: ignore[type-arg]
    group = sub.add_parser(
        "deploy",
        help="security for a site: certificates, credentials, router configs, the ACL",
        description="Generate what a secure (multi-host) site needs.",
    )
    cmds = group.add_subparsers(dest="deploy_command", metavar="COMMAND")
    show_help(group)
    init = cmds.add_parser(
        "init",
        help="a CA, certificates, credentials, router configs and the ACL for each host",
        description="Write a new folder with everything each host of a site needs (one subfolder per host).",
    )
    init.add_argument("dir", metavar="DIR", help="the folder to create (must be new or empty)")
    init.add_argument(
        "--hosts",
        required=True,
        metavar="A[=ADDR],B[=ADDR]",
        help="the site's hosts, hub first; ADDR is where the other routers reach it (default: the name)",
    )
    init.add_argument(
        "--place",
        action="append",
        default=[],
        metavar="HOST=ID[,ID]",
        help="processes of a host (default: monitor,infer,allocate on the first, sim on the second, "
        "sensor on the third); repeatable",
    )
    init.add_argument("--world", metavar="WORLD", help="the site's world (file or folder), copied to each host")
    init.add_argument("--site", help="the site name (default: the world's)")
    init.add_argument("--install-root", metavar="PATH", help="where the host folders will live (e.g. /etc/mrta)")
    init.add_argument("--backend", default="symbolic", help="inference backend in the hub's launch file")
    init.set_defaults(handler=run_init)
    rotate = cmds.add_parser(
        "rotate",
        help="new passwords, keys and certificates for one host (after it was lost or compromised)",
        description="Give HOST new credentials, TLS keys and certificates (signed by DIR/ca), and the hub "
        "the host's new router password; then copy the folders it names to their hosts and restart them.",
        epilog="example: mrta deploy rotate site c",
    )
    rotate.add_argument("dir", metavar="DIR", help="the folder `mrta deploy init` wrote")
    rotate.add_argument("host", metavar="HOST", help="the host whose secrets to replace")
    rotate.set_defaults(handler=run_rotate)
    acl = cmds.add_parser(
        "acl",
        help="print the router ACL generated from the key layout",
        description="Print a Zenoh access_control config: each identity may put only its own keys.",
    )
    acl.add_argument("--site", required=True, help="the site name (the second key chunk)")
    acl.add_argument(
        "--ids",
        default=DEFAULT_IDS,
        metavar="ID[=ROLE],…",
        help=f"process ids (role: their kind, or sensor/observer; default {DEFAULT_IDS}, run is an observer)",
    )
    acl.add_argument("--routers", default="", metavar="NAME,…", help="user names of linked routers")
    acl.set_defaults(handler=run_acl)


def parse_ids(text: str) -> dict[str, str]:
    from mrta.runtime.keys import check_chunk
    from mrta.runtime.security.policy import ROLES, role_of

    ids: dict[str, str] = {}
    for item in (p.strip() for p in text.split(",") if p.strip()):
        name, _, role = item.partition("=")
        check_chunk(name, "process id")
        role = role or ("observer" if name == "run" else role_of(name.split("-")[0]))
        if role not in ROLES:
            raise InputError(f"--ids {item}: unknown role {role!r}; one of {', '.join(ROLES)}")
        ids[name] = role
    return ids


def run_acl(args: argparse.Namespace) -> int:
    from mrta.runtime.keys import check_chunk
    from mrta.runtime.security.acl import acl_json5

    check_chunk(args.site, "site")
    routers = [r.strip() for r in args.routers.split(",") if r.strip()]
    sys.stdout.write(acl_json5(args.site, parse_ids(args.ids), routers))
    return 0


def run_rotate(args: argparse.Namespace) -> int:
    from mrta.runtime.security.site import rotate_host

    changed = rotate_host(args.dir, args.host)
    print(f"host {args.host}: new passwords, keys and certificates; the old ones no longer get in")
    print(f"  copy {', '.join(f'{args.dir}/{h}/' for h in changed)} to {'their hosts' if len(changed) > 1 else 'it'}")
    print(f"  and restart the router{'s' if len(changed) > 1 else ''} and processes there")
    return 0


def run_init(args: argparse.Namespace) -> int:
    from mrta.runtime.security.site import init_site, parse_hosts

    placement: dict[str, list[str]] = {}
    for item in args.place:
        host, _, ids = item.partition("=")
        if not ids:
            raise InputError(f"--place {item}: expected HOST=ID[,ID], e.g. --place b=sim")
        placement[host] = [i.strip() for i in ids.split(",") if i.strip()]
    hosts = parse_hosts(args.hosts, placement)
    unknown = set(placement) - {h.name for h in hosts}
    if unknown:
        raise InputError(f"--place names unknown host(s) {', '.join(sorted(unknown))}; hosts: {args.hosts}")
    site = args.site
    if args.world:
        from mrta.core.loader import load_world, resolve_world_path

        world_path = resolve_world_path(args.world)
        site = site or load_world(world_path).site.name
    else:
        world_path = None
    if not site:
        raise InputError("give --world (the site's world) or --site NAME")
    out = init_site(args.dir, hosts, site=site, world=world_path, install_root=args.install_root, backend=args.backend)
    print(f"site {site}: {len(hosts)} host(s) in {out}")
    for h in hosts:
        print(f"  {h.name} ({h.address}): router-{h.name}, processes {', '.join(h.processes) or '-'}")
    print(f"  keep {out / 'ca' / 'ca-key.pem'} off the hosts; copy each host's folder to it")
    return 0
