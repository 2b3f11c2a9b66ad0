"""``mrta plugins``: what is installed, by kind, with the plugin module that provides it."""

from __future__ import annotations

import argparse

from mrta.core import registry
from mrta.runtime.cli.common import print_json


def register(sub: argparse._SubParsersAction) -> None:  # type: ignore[type-arg]
    parser = sub.add_parser(
        "plugins",
        help="list installed plugins (backends, prompt sets, allocators, robot types)",
        description="List every backend, prompt set, allocator and robot type, built-in "
        "or installed through the `mrta` entry-point group.",
    )
    parser.add_argument("--json", action="store_true", help="print a JSON list")
    parser.set_defaults(handler=run)


def installed() -> list[dict[str, str]]:
    rows = []
    for kind in registry.KINDS:
        for name, (_thing, plugin) in sorted(registry.registry(kind).items()):
            rows.append({"kind": kind, "name": name, "plugin": plugin})
    return rows


def run(args: argparse.Namespace) -> int:
    rows = installed()
    if args.json:
        print_json(rows)
        return 0
    width = max((len(r["name"]) for r in rows), default=4)
    print(f"{'KIND':<11} {'NAME':<{width}}  PLUGIN")
    for r in rows:
        print(f"{r['kind']:<11} {r['name']:<{width}}  {r['plugin']}")
    return 0
