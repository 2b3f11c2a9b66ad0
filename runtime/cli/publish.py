"""``mrta publish resource|disturbance|robot-failure``: put one message on a site's bus."""

from __future__ import annotations

import argparse

from mrta.core.errors import InputError
from mrta.core.loader import load_world
from mrta.core.world import check_value
from mrta.runtime.bus.config import DEFAULT_ENDPOINT
from mrta.runtime.cli.common import endpoint, positive_float, show_help, signed_float
from mrta.runtime.sensor import WAIT

# An interactive command should not keep a user waiting as long as a launched process may.
CONNECT_TIMEOUT = 5.0


def register(sub: argparse._SubParsersAction) -> None:  # type: ignore[type-arg]
    group = sub.add_parser(
        "publish",
        help="publish a reading, disturbance or robot failure on the bus",
        description="Publish one message on a running site's bus (see mrta.runtime.sensor).",
    )
    kinds = group.add_subparsers(dest="publish_kind", metavar="KIND")
    show_help(group)

    def common(p: argparse.ArgumentParser) -> None:
        p.add_argument("--world", required=True, metavar="WORLD", help="site file or folder (names the site)")
        p.add_argument(
            "--connect",
            action="append",
            default=[],
            type=endpoint,
            metavar="ENDPOINT",
            help=f"router endpoint (default $MRTA_CONNECT or {DEFAULT_ENDPOINT})",
        )
        p.add_argument(
            "--connect-timeout",
            type=positive_float,
            default=CONNECT_TIMEOUT,
            metavar="S",
            help=f"seconds to wait for the router (default {CONNECT_TIMEOUT:g})",
        )
        p.add_argument(
            "--name",
            default=None,
            help="sensor name, the sender in the key (default: the user of $MRTA_CREDENTIALS, else 'sensor')",
        )
        p.add_argument(
            "--wait",
            type=positive_float,
            default=WAIT,
            metavar="S",
            help=f"seconds to wait for the consumer to confirm a reading or disturbance (default {WAIT:g})",
        )
        p.add_argument(
            "--no-wait", dest="wait", action="store_const", const=0.0, help="do not wait for the confirmation"
        )

    res = kinds.add_parser(
        "resource",
        help="a sensor reading: REGION holds AMOUNT of RESOURCE",
        epilog="example: mrta publish resource --world examples/chemlab --region p1 --resource water --amount 2.5",
    )
    common(res)
    res.add_argument("--region", required=True)
    res.add_argument("--resource", required=True)
    res.add_argument("--amount", required=True, type=signed_float, help="what the region holds now (0 or more)")
    res.set_defaults(handler=lambda a: _publish(a, "resource"))

    dist = kinds.add_parser("disturbance", help="change the simulated site: set or add AMOUNT")
    common(dist)
    dist.add_argument("--region", required=True)
    dist.add_argument("--resource", required=True)
    dist.add_argument(
        "--amount", required=True, type=signed_float, help="the new amount (set, 0 or more) or the change (add, ±)"
    )
    dist.add_argument("--mode", choices=["set", "add"], default="set")
    dist.set_defaults(handler=lambda a: _publish(a, "disturbance"))

    fail = kinds.add_parser("robot-failure", help="report that a robot stopped working")
    common(fail)
    fail.add_argument("--robot", required=True)
    fail.add_argument("--reason", default="reported from the command line")
    fail.set_defaults(handler=lambda a: _publish(a, "robot-failure"))


def _publish(args: argparse.Namespace, kind: str) -> int:
    from mrta.runtime.sensor import Sensor

    world = load_world(args.world)
    if kind != "robot-failure":
        if args.region not in world.region_by_id:
            raise InputError(f"unknown region {args.region!r}; regions: {', '.join(world.region_by_id)}")
        if args.resource not in world.resource_by_name:
            raise InputError(f"unknown resource {args.resource!r}; resources: {', '.join(world.resource_by_name)}")
        # The sign depends on the kind: a reading or a "set" is an amount, an "add" a change.
        check_value(args.amount, "--amount", non_negative=kind == "resource" or args.mode == "set")
    else:
        from mrta.core.fleet import fleet_of

        robots = fleet_of(world).ids  # generated fleets included
        if args.robot not in robots:
            raise InputError(f"unknown robot {args.robot!r}; robots: {', '.join(robots[:20])}")
    with Sensor(
        world.site.name, args.connect or None, name=args.name, timeout=args.connect_timeout, wait=args.wait
    ) as sensor:
        if kind == "resource":
            unit = world.resource_by_name[args.resource].unit
            sensor.publish(args.region, args.resource, args.amount, unit)
        elif kind == "disturbance":
            sensor.disturb(args.region, args.resource, args.amount, args.mode)
        else:
            sensor.fail_robot(args.robot, args.reason)
    confirmed = {"resource": " (the monitor has it)", "disturbance": " (the executor has it)"}
    print(f"published {kind} on site {world.site.name}{confirmed.get(kind, '') if args.wait else ''}")
    return 0
