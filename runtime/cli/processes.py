"""``mrta process KIND`` (and ``mrta monitor|allocate|sim|supervise``), ``mrta router``.

Runs one process of a site. ``mrta process infer`` is the inference *process*; the top
level ``mrta infer`` is the offline command of ``mrta.runtime.cli.infer``, so a kind
whose name is already taken by another command gets no top-level shortcut.

Every process connects to the site's router (``--connect``, default ``$MRTA_CONNECT`` or
``tcp/127.0.0.1:7447``), holds a liveliness token ``mrta/<site>/alive/<id>``, and stops
cleanly on SIGINT or SIGTERM.
"""

from __future__ import annotations

import argparse
import importlib
import os
import signal
import time

from mrta.core.loader import load_world
from mrta.runtime.bus.config import DEFAULT_ENDPOINT
from mrta.runtime.cli.common import endpoint, positive_float, show_help

PROCESSES = {
    "monitor": ("mrta.runtime.processes.monitor", "environment monitor: readings → violations, verification state"),
    "infer": ("mrta.runtime.processes.infer", "inference: violations → verified robot tasks"),
    "allocate": ("mrta.runtime.processes.allocate", "allocation: verified tasks → robot plans, reallocation"),
    "sim": (
        "mrta.runtime.processes.sim",
        "simulator (PyBullet engine, or the fast kinematic one): executes plans, publishes readings",
    ),
    "supervise": ("mrta.runtime.processes.supervise", "supervisor: health, restarts, fail-safe"),
    "robot": (
        "mrta.runtime.robot_driver",
        "one simulated robot as its own process (--id ROBOT), for the external engine (sim --engine external)",
    ),
}


def register(sub: argparse._SubParsersAction) -> None:  # type: ignore[type-arg]
    group = sub.add_parser(
        "process",
        help="run one bus process of a site (monitor, infer, allocate, sim, supervise, robot)",
        description="Run one process of a site on the bus, connected to the site router.",
    )
    kinds = group.add_subparsers(dest="process_kind", metavar="KIND")
    show_help(group)
    for name in PROCESSES:
        add_process_parser(kinds, name)
        if name not in sub.choices:
            add_process_parser(sub, name)
    router = sub.add_parser(
        "router",
        help="open the site's Zenoh router (loopback by default)",
        description="Open the site's Zenoh router session (mode router). Every process connects to it.",
    )
    router.add_argument(
        "--listen",
        action="append",
        default=[],
        type=endpoint,
        metavar="ENDPOINT",
        help=f"endpoint to listen on (default {DEFAULT_ENDPOINT}; repeatable)",
    )
    router.add_argument(
        "--connect",
        action="append",
        default=[],
        type=endpoint,
        metavar="ENDPOINT",
        help="another site router to link to (multi-host sites; repeatable)",
    )
    router.add_argument(
        "--zenoh-config",
        metavar="FILE",
        help="a zenohd-style JSON5 config to start from (its listen endpoints stand unless --listen is given)",
    )
    router.add_argument(
        "--allow-remote",
        action="store_true",
        help="allow listening beyond loopback (a warning names each such endpoint)",
    )
    router.set_defaults(handler=run_router)


def add_process_parser(sub: argparse._SubParsersAction, name: str) -> argparse.ArgumentParser:  # type: ignore[type-arg]
    module_name, summary = PROCESSES[name]
    parser: argparse.ArgumentParser = sub.add_parser(
        name, help=summary, description=summary[0].upper() + summary[1:] + "."
    )
    add_process_arguments(parser, name)
    importlib.import_module(module_name).add_arguments(parser)
    parser.set_defaults(handler=lambda args, _m=module_name: run_process(_m, args))
    return parser


def add_process_arguments(
    parser: argparse.ArgumentParser | argparse._ArgumentGroup, name: str, world_dest: str = "world"
) -> None:
    """The options every bus process takes; ``world_dest`` lets a command keep a positional WORLD."""
    parser.add_argument(
        "--world", dest=world_dest, required=world_dest == "world", metavar="WORLD", help="site file (TOML) or folder"
    )
    parser.add_argument(
        "--connect",
        action="append",
        default=[],
        type=endpoint,
        metavar="ENDPOINT",
        help=f"router endpoint (default $MRTA_CONNECT or {DEFAULT_ENDPOINT}; repeatable)",
    )
    parser.add_argument("--id", default=name, help=f"process id for liveliness and logs (default {name})")
    parser.add_argument("--log-level", default="INFO", choices=["DEBUG", "INFO", "WARNING", "ERROR"])
    parser.add_argument(
        "--zenoh-config", metavar="FILE", help="a Zenoh JSON5 config (TLS, access control) to start from"
    )
    parser.add_argument(
        "--connect-timeout", type=positive_float, default=15.0, metavar="S", help="seconds to wait for the router"
    )


def run_process(module_name: str, args: argparse.Namespace) -> int:
    from mrta.runtime import lifeline
    from mrta.runtime.bus.zenoh_bus import ZenohBus
    from mrta.runtime.keys import check_chunk
    from mrta.runtime.process import configure_logging, serve
    from mrta.runtime.processes.journal import check_state_dir, state_dir_from

    configure_logging(args.log_level)
    world = load_world(args.world)
    check_chunk(args.id, "process id")
    module = importlib.import_module(module_name)
    state_dir = state_dir_from(getattr(args, "state_dir", None))
    if state_dir is not None and not os.environ.get(lifeline.PARENT_ENV):
        # Unusable: one line naming it, exit 1 (not a run that forgets). A launcher checked
        # its folder at start; a child it restarts later goes on degraded instead (the disk
        # filled up during the run: the site keeps working).
        check_state_dir(state_dir)
    bus = ZenohBus.open(args.connect or None, timeout=args.connect_timeout, config_file=args.zenoh_config)
    try:
        process = module.build(world, bus, args)
        return int(serve(process))
    finally:
        bus.close()


def run_router(args: argparse.Namespace) -> int:
    from mrta.runtime import lifeline
    from mrta.runtime.bus import config as zconfig
    from mrta.runtime.bus.zenoh_bus import Router
    from mrta.runtime.process import configure_logging
    from mrta.runtime.security.exposure import check_listen

    configure_logging()
    # With a config file that names its own endpoints and no flags, the file's stand
    # (multi-host deployments); a file without any falls back to loopback, never to
    # Zenoh's all-interfaces default.
    from_file = zconfig.file_listen_endpoints(args.zenoh_config) if args.zenoh_config and not args.listen else []
    listen = None if from_file else (args.listen or [DEFAULT_ENDPOINT])
    check_listen(from_file or listen or [], args.allow_remote, "the router")
    connect = None if args.zenoh_config and not args.connect else args.connect
    asked: list[int] = []

    def on_signal(signum: int, _frame: object) -> None:
        lifeline.hard_exit_if_orphaned()
        # No lock here (Event.set takes one): a second signal landing inside this handler
        # deadlocked on it, and the router never closed (issue 20, the close hang).
        asked.append(signum)

    for sig in (signal.SIGINT, signal.SIGTERM):
        signal.signal(sig, on_signal)
    with Router(listen, connect, config_file=args.zenoh_config) as router:
        print(f"router listening on {', '.join(router.listen)}", flush=True)
        while not asked:
            time.sleep(0.1)
    return 0
