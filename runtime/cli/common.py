"""Argument helpers shared by several commands."""

from __future__ import annotations

import argparse
import json
import sys
from typing import Any

from mrta.core.loader import apply_overrides, load_world
from mrta.core.world import World


def add_world_argument(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("world", metavar="WORLD", help="site file (TOML) or a folder holding world.toml")


def add_override_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument(
        "--set",
        dest="sets",
        action="append",
        default=[],
        metavar="REGION.RESOURCE=VALUE",
        help="override a reading, e.g. --set p1.water=3 (repeatable)",
    )
    parser.add_argument(
        "--threshold",
        dest="thresholds",
        action="append",
        default=[],
        metavar="REGION.RESOURCE=VALUE",
        help="override a threshold (> 0 at least, < 0 at most |v|, 0 none), e.g. --threshold p1.water=8",
    )


def world_from_args(args: argparse.Namespace) -> World:
    world = load_world(args.world)
    sets, thresholds = getattr(args, "sets", []), getattr(args, "thresholds", [])
    if sets or thresholds:
        world = apply_overrides(world, sets, thresholds)
    return world


def print_json(doc: Any) -> None:
    json.dump(doc, sys.stdout, indent=2, sort_keys=False)
    sys.stdout.write("\n")


def show_help(parser: argparse.ArgumentParser) -> None:
    """A command group called without an action prints its help and exits 2 (a usage error)."""
    parser.set_defaults(handler=lambda _args: (parser.print_help(), 2)[1])  # type: ignore[func-returns-value]
