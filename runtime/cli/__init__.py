"""The ``mrta`` command line.

Each command group lives in its own module with a ``register(subparsers)`` function;
``COMMANDS`` lists them in the order ``mrta --help`` shows them. A command handler
returns the process exit code. Nothing a user can cause ends in a traceback; it ends
here as one line on stderr:

* ``InputError`` (a bad file, option or value) and argparse's usage errors: exit 2;
* ``BusError`` (no router within the bounded wait, a port in use, missing TLS files)
  and ``OSError`` (a file that cannot be written): exit 1;
* a closed output pipe (``mrta solve --json | head``): quiet, exit 141 as if by SIGPIPE;
* Ctrl-C: exit 130.

Numeric options: ``guard_numbers`` gives every plain ``type=float`` option the type
``positive_float`` and every ``type=int`` option ``positive_int`` (finite, at most
``MAX_MAGNITUDE``, greater than 0 / at least 1), except the options of ``MAY_BE_ZERO``;
options with another range use the types of ``mrta.runtime.cli.common`` directly.
"""

from __future__ import annotations

import argparse
import importlib
import os
import re
import sys
from collections.abc import Iterator, Sequence
from typing import NoReturn

from mrta.core.errors import BusError, InputError
from mrta.runtime.cli.common import non_negative_float, non_negative_int, positive_float, positive_int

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
    "mrta.runtime.cli.foxglove",
    "mrta.runtime.cli.completion",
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
  mrta launch examples/chemlab/robots.toml       processes of a launch file (here: one per robot)
  mrta run examples/chemlab --engine external    robots as processes of their own (mrta.Robot, docs/api.md)
  mrta publish resource --world examples/chemlab --region p1 --resource water --amount 2.5
  mrta deploy init site --hosts a=10.0.0.1,b=10.0.0.2 --world examples/chemlab   CA, certificates, ACL

measuring and looking:
  mrta bench robots --repeat 3                   the paper's sweeps beside its figures
  mrta run examples/chemlab --until-verified --record run.mcap && mrta report run.mcap --out report/

Exit codes: 0 success, 1 the task was rejected, the run did not verify, or the environment
failed (no router, a port in use), 2 bad input, 130 interrupted.
"""

# Options for which 0 means something (N_m = 0: no regeneration; --speed 0: no pacing).
MAY_BE_ZERO = {"max_regenerations", "seed", "speed"}

# Zenoh appends the Rust source location to its errors: " at /root/.cargo/.../x.rs:447."
_RUST_LOCATION = re.compile(r"\s+at \S+\.rs:\d+\.?")


# What to do about the OS errors Zenoh reports when it cannot listen or read its files.
BUS_HINTS = {
    "Address already in use": "another program listens there: stop it, or choose another port",
    "Cannot assign requested address": "this machine has no such address: listen on tcp/127.0.0.1:<port>",
    "Invalid TLS": "check the certificate and key paths in the Zenoh config",
    "No such file or directory": "check the file paths given",
}


class Parser(argparse.ArgumentParser):
    """argparse, with usage errors on one line (the full usage is one ``--help`` away)."""

    def error(self, message: str) -> NoReturn:
        self.exit(2, f"{self.prog}: error: {message} (see {self.prog} --help)\n")


class _Version(argparse.Action):
    """``--version``, looked up only when asked for (the lookup scans the installed packages)."""

    def __init__(self, option_strings: Sequence[str], dest: str, **kwargs: object) -> None:
        super().__init__(option_strings, dest, nargs=0, help="print mrta's version and exit")

    def __call__(self, parser: argparse.ArgumentParser, *_args: object) -> NoReturn:
        from importlib.metadata import PackageNotFoundError, version

        try:
            text = version("mrta")
        except PackageNotFoundError:
            text = "unknown (not installed)"
        print(f"mrta {text}")
        parser.exit(0)


def _parsers(parser: argparse.ArgumentParser) -> Iterator[argparse.ArgumentParser]:
    seen: set[int] = set()
    todo = [parser]
    while todo:
        p = todo.pop()
        if id(p) in seen:
            continue
        seen.add(id(p))
        yield p
        for action in p._actions:
            if isinstance(action, argparse._SubParsersAction):
                todo.extend(action.choices.values())


def guard_numbers(parser: argparse.ArgumentParser) -> None:
    """Give every plain numeric option a type that refuses NaN, ±inf, 0 and negatives (see above)."""
    for p in _parsers(parser):
        for action in p._actions:
            if action.type is float:
                action.type = non_negative_float if action.dest in MAY_BE_ZERO else positive_float
            elif action.type is int:
                action.type = non_negative_int if action.dest in MAY_BE_ZERO else positive_int


def build_parser() -> argparse.ArgumentParser:
    parser = Parser(
        prog="mrta",
        description=(
            "Keep a site's resources within their requirements: infer robot tasks as LTL, "
            "verify them formally, allocate a heterogeneous fleet, execute and feed back."
        ),
        epilog=EXAMPLES,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    parser.add_argument("--version", action=_Version)
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    for name in COMMANDS:
        module = importlib.import_module(name)
        module.register(sub)
    guard_numbers(parser)
    for p in _parsers(parser):
        # The deepest command's parser wins: it reports unknown arguments (see main).
        p.set_defaults(_parser=p)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    try:
        return _main(argv)
    except BrokenPipeError:
        _silence_stdout()
        return 141


def _main(argv: Sequence[str] | None) -> int:
    from mrta.runtime.lifeline import watch_parent

    watch_parent()  # a child of mrta run / launch ends with its parent, even a SIGKILLed one
    parser = build_parser()
    args, extras = parser.parse_known_args(argv)
    if extras:
        # argparse would blame "mrta"; the command they were given to knows its own --help.
        args._parser.error(f"unrecognized arguments: {' '.join(extras)}")
    if not getattr(args, "handler", None):
        parser.print_help()
        return 2
    try:
        code: int = args.handler(args)
        sys.stdout.flush()  # a closed pipe shows here, inside the handler below, not at exit
    except InputError as exc:
        return _fail(2, str(exc))
    except BusError as exc:
        message = str(exc)
        hint = next((h for needle, h in BUS_HINTS.items() if needle in message), None)
        return _fail(1, f"{message}; {hint}" if hint and "; " not in message else message)
    except OSError as exc:
        if isinstance(exc, BrokenPipeError):
            raise
        where = f"{exc.filename}: " if exc.filename else ""
        return _fail(1, f"{where}{exc.strerror or exc}")
    except KeyboardInterrupt:
        return 130
    return code


def _fail(code: int, message: str) -> int:
    message = _RUST_LOCATION.sub("", message).replace("\n", " ").strip()
    print(f"mrta: error: {message}", file=sys.stderr)
    return code


def _silence_stdout() -> None:
    # Python flushes stdout again at exit; point it at /dev/null so that flush is quiet.
    try:
        devnull = os.open(os.devnull, os.O_WRONLY)
        os.dup2(devnull, sys.stdout.fileno())
    except (OSError, ValueError):
        pass


if __name__ == "__main__":
    sys.exit(main())
