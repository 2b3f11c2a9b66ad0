"""``mrta foxglove``: the Foxglove live view of a site already running, or of a recording.

    mrta foxglove --connect tcp/10.0.0.1:7447 --world examples/chemlab   # any router of the site
    mrta foxglove --replay run.mcap --speed 5                          # a recording, as if live

Foxglove (app, web, or Lichtblick) → Open connection → ``ws://127.0.0.1:8765``; both
WebSocket subprotocols are accepted. On a bus the session authenticates as
``$MRTA_CREDENTIALS`` (an ``observer``: it reads only); ``--sensor-credentials FILE``
(a ``sensor`` identity) lets Foxglove clients publish disturbances. A replay needs no
bus: the recording's messages go straight to the view (the world from the recording).
"""

from __future__ import annotations

import argparse
import signal
import sys
import threading

from mrta.core.errors import InputError
from mrta.runtime.cli.common import endpoint, non_negative_float, positive_float


def register(sub: argparse._SubParsersAction) -> None:  # type: ignore[type-arg]
    parser = sub.add_parser(
        "foxglove",
        help="serve a running site (or a recording) to Foxglove over WebSocket",
        description="Serve a site's bus, or a recording played back, to Foxglove: the same channels as "
        "mrta run --foxglove (the scene, robots' frames, levels, every bus message).",
        epilog="examples:\n"
        "  mrta foxglove --connect tcp/127.0.0.1:7447 --world examples/chemlab\n"
        "  mrta foxglove --replay run.mcap --speed 5",
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    source = parser.add_mutually_exclusive_group(required=True)
    source.add_argument(
        "--connect", action="append", type=endpoint, metavar="ENDPOINT", help="a router of the site (repeatable)"
    )
    source.add_argument("--replay", metavar="RUN.mcap", help="a recording (mrta run --record) instead of a bus")
    parser.add_argument("--world", metavar="WORLD", help="the site file (a recording carries its own)")
    parser.add_argument("--site", help="the site's name, without a world (bus channels only, no scene)")
    parser.add_argument("--listen", default="127.0.0.1:8765", metavar="HOST:PORT", help="where Foxglove connects")
    parser.add_argument("--allow-remote", action="store_true", help="listen beyond loopback (no authentication)")
    parser.add_argument("--speed", type=non_negative_float, default=1.0, help="replay pace (0: as fast as possible)")
    parser.add_argument("--sensor-credentials", metavar="FILE", help="a sensor identity's file: clients may publish")
    parser.add_argument("--connect-timeout", type=positive_float, default=10.0, metavar="S")
    parser.set_defaults(handler=run_foxglove)


def run_foxglove(args: argparse.Namespace) -> int:
    from mrta.core.loader import load_world
    from mrta.runtime.foxglove.server import LiveView, check_endpoint, parse_endpoint

    host, port = parse_endpoint(args.listen, "--listen")
    warning = check_endpoint(host, port, allow_remote=args.allow_remote, option="--listen")
    if warning:
        print(warning, file=sys.stderr)
    world = load_world(args.world) if args.world else None
    if args.replay:
        from mrta.runtime.recording.recorder import count_messages, recorded_world

        count_messages(args.replay)  # a missing or broken file is an error before anything listens
        world = world or recorded_world(args.replay)
    site = world.site.name if world is not None else args.site
    if not site:
        raise InputError("mrta foxglove: give --world WORLD (or --site NAME) to say which site to show")
    stop = threading.Event()
    for sig in (signal.SIGINT, signal.SIGTERM):
        signal.signal(sig, lambda *_: stop.set())
    with LiveView(site, world, host, port) as live:
        print(f"Foxglove live view on {live.url} (layout: docs/foxglove-layout.json); Ctrl-C stops", flush=True)
        if args.replay:
            from mrta.runtime.recording.recorder import replay

            def show(key: str, payload: bytes) -> None:
                live.feed.on_message(key, payload)

            count = replay(args.replay, show, speed=args.speed, progress=False)
            print(f"replayed {count} messages; still serving the end of it (Ctrl-C stops)", flush=True)
            stop.wait()
            return 0
        from mrta.runtime.bus.zenoh_bus import ZenohBus

        bus = ZenohBus.open(args.connect, timeout=args.connect_timeout)
        try:
            live.attach(bus)
            if args.sensor_credentials:
                live.attach_sensor(args.connect, args.sensor_credentials)
            stop.wait()
        finally:
            bus.close()
    return 0
