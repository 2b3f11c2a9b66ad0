"""The ``mrta`` command line.

Each command group lives in its own module with a ``register(subparsers)`` function;
``COMMANDS`` lists them in the order ``mrta --help`` shows them. A command handler
returns the process exit code. User mistakes raise ``InputError`` and end here as one
line on stderr and exit code 2, never a traceback.
"""

from __future__ import annotations

import argparse
import importlib
import sys
from collections.abc import Sequence

from mrta.core.errors import InputError

# Command modules, each registering one or more sub-commands.
COMMANDS = [
    "mrta.runtime.cli.world",
    "mrta.runtime.cli.ltl",
    "mrta.runtime.cli.solve",
    "mrta.runtime.cli.bench",
    "mrta.runtime.cli.infer",
    "mrta.runtime.cli.processes",
    "mrta.runtime.cli.launch",
    "mrta.runtime.cli.deploy",
    "mrta.runtime.cli.publish",
    "mrta.runtime.cli.plugins",
    "mrta.runtime.cli.report",
    "mrta.runtime.cli.replay",
]

EXAMPLES = """\
getting started:
  mrta run examples/chemlab --until-verified     the whole site on a local bus, until verified
  mrta world check examples/chemlab              validate a site and summarise it
  mrta solve examples/chemlab                    verify, infer, allocate and repair offline

one step at a time:
  mrta infer examples/chemlab --region p1        a verified robot task for a broken region
  mrta verify examples/chemlab --region p1 --ltl "F(p6 & F(p7 & F p1))"
  mrta ltl show "GF pi1 & GF pi2"                the Büchi automaton of a formula (Spot)

on a bus, across machines:
  mrta router                                    the site's Zenoh router on tcp/127.0.0.1:7447
  mrta monitor --world examples/chemlab          one process (also: infer --connect, allocate, sim, supervise)
  mrta launch deploy/site.toml --world examples/chemlab   processes of a launch file
  mrta publish resource --world examples/chemlab --region p1 --resource water --amount 2.5
  mrta deploy init site --hosts a=10.0.0.1,b=10.0.0.2 --world examples/chemlab   CA, certificates, ACL

measuring and looking:
  mrta bench robots --repeat 3                   the paper's sweeps beside its figures
  mrta run examples/chemlab --until-verified --record run.mcap && mrta report run.mcap --out report/

Exit codes: 0 success, 1 the task was rejected or the run did not verify, 2 bad input.
"""


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="mrta",
        description=(
            "Keep a site's resources within their requirements: infer robot tasks as LTL, "
            "verify them formally, allocate a heterogeneous fleet, execute and feed back."
        ),
        epilog=EXAMPLES,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    for name in COMMANDS:
        module = importlib.import_module(name)
        module.register(sub)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    if not getattr(args, "handler", None):
        parser.print_help()
        return 2
    try:
        code: int = args.handler(args)
    except InputError as exc:
        print(f"mrta: error: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        return 130
    return code


if __name__ == "__main__":
    sys.exit(main())
