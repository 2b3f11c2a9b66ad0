"""``mrta replay run.mcap``: play a recording back onto the bus (or draw it, with --report)."""

from __future__ import annotations

import argparse
import sys

from mrta.runtime.bus.base import Bus
from mrta.runtime.cli.common import endpoint, non_negative_float, positive_float

# An interactive command should not keep a user waiting as long as a launched process may.
CONNECT_TIMEOUT = 5.0


def register(sub: argparse._SubParsersAction) -> None:  # type: ignore[type-arg]
    parser = sub.add_parser(
        "replay",
        help="publish a recording onto the bus again, or turn it into a report",
        description=(
            "Publish every message of an MCAP recording on its original key, paced as recorded "
            "(--speed 10: ten times faster, 0: as fast as possible), with a progress bar on stderr. "
            "With --report DIR, draw the recording instead (same as mrta report)."
        ),
    )
    parser.add_argument("recording", metavar="RUN.mcap")
    parser.add_argument(
        "--speed", type=non_negative_float, default=1.0, help="pace factor (default 1.0; 0 = no pacing)"
    )
    parser.add_argument(
        "--connect",
        action="append",
        default=[],
        type=endpoint,
        metavar="ENDPOINT",
        help="Zenoh router to publish to (default: the local one, tcp/127.0.0.1:7447)",
    )
    parser.add_argument(
        "--connect-timeout",
        type=positive_float,
        default=CONNECT_TIMEOUT,
        metavar="S",
        help=f"seconds to wait for the router (default {CONNECT_TIMEOUT:g})",
    )
    parser.add_argument("--no-progress", action="store_true", help="do not draw the progress bar")
    parser.add_argument(
        "--report", metavar="DIR", help="write the report of the recording into DIR instead of publishing"
    )
    parser.add_argument("--world", metavar="WORLD", help="site file for the report (default: the one recorded)")
    parser.set_defaults(handler=run)


def run(args: argparse.Namespace) -> int:
    from mrta.runtime.recording.recorder import count_messages, damage, replay

    if args.report:
        from mrta.runtime.cli.report import load_run
        from mrta.runtime.recording.report import write_report

        for f in write_report(load_run(args.recording, args.world), args.report):
            print(f)
        return 0
    count_messages(args.recording)  # a missing or broken file is an error before we connect
    lost = damage(args.recording)  # its writer killed: replayed up to its last complete chunk
    if lost:
        print(f"mrta: warning: {lost}", file=sys.stderr)
    bus = _open_bus(args.connect, args.connect_timeout)
    try:
        count = replay(args.recording, bus, speed=args.speed, progress=not args.no_progress)
    finally:
        bus.close()
    print(f"replayed {count} messages")
    return 0


def _open_bus(endpoints: list[str], timeout: float) -> Bus:
    # The runtime owns how sessions are opened (loopback, no scouting, wait for the router).
    from mrta.runtime.bus.zenoh_bus import ZenohBus

    return ZenohBus.open(endpoints or None, timeout=timeout)
