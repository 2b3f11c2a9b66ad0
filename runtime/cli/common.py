"""Argument helpers shared by several commands.

Numeric option types (``type=`` of ``add_argument``) that refuse what would make a
command meaningless, with one line saying why: NaN, ±inf, values beyond
``MAX_MAGNITUDE``, and values below the option's minimum (``--speedup 0``). A plain
``type=float`` or ``type=int`` option gets ``positive_float`` or ``positive_int`` from
``mrta.runtime.cli.guard_numbers`` unless it is listed there; an option whose range is
different says so with one of these types.
"""

from __future__ import annotations

import argparse
import json
import sys
from collections.abc import Callable
from typing import Any

from mrta.core.loader import apply_overrides, load_world
from mrta.core.world import World, value_problem
from mrta.runtime.bus.config import endpoint_problem


def number_type(
    kind: type[float] | type[int], *, minimum: float | None, strict: bool = False, name: str = ""
) -> Callable[[str], float]:
    """An argparse type: a finite ``kind`` at most ``MAX_MAGNITUDE``, ``>= minimum`` (``>`` when ``strict``)."""

    def parse(text: str) -> float:
        try:
            value = kind(text)
        except ValueError:
            noun = "a whole number" if kind is int else "a number"
            raise argparse.ArgumentTypeError(f"{text!r} is not {noun}") from None
        problem = value_problem(value)
        if problem is None and minimum is not None:
            if strict and not value > minimum:
                problem = f"{text} must be greater than {minimum:g}"
            elif not strict and not value >= minimum:
                problem = f"{text} must be {minimum:g} or more"
        if problem is not None:
            raise argparse.ArgumentTypeError(problem)
        return value

    parse.__name__ = name or f"{kind.__name__}_option"
    return parse


positive_float = number_type(float, minimum=0.0, strict=True, name="positive_float")
non_negative_float = number_type(float, minimum=0.0, name="non_negative_float")
signed_float = number_type(float, minimum=None, name="signed_float")
positive_int = number_type(int, minimum=1, name="positive_int")
non_negative_int = number_type(int, minimum=0, name="non_negative_int")


def endpoint(text: str) -> str:
    """An argparse type for ``--connect``/``--listen``: ``tcp/HOST:PORT`` and friends."""
    problem = endpoint_problem(text)
    if problem is not None:
        raise argparse.ArgumentTypeError(problem)
    return text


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

    def handler(_args: argparse.Namespace) -> int:
        parser.print_help()
        return 2

    parser.set_defaults(handler=handler)
