"""``mrta ltl show``: the Büchi automaton of a formula, as a table, HOA or DOT."""

from __future__ import annotations

import argparse

from mrta.core import ltl
from mrta.runtime.cli.common import show_help


def register(sub: argparse._SubParsersAction) -> None:  # type: ignore[type-arg]
    group = sub.add_parser("ltl", help="work with LTL formulas", description="Work with LTL formulas.")
    actions = group.add_subparsers(dest="ltl_command", metavar="ACTION")
    show = actions.add_parser(
        "show",
        help="print the Büchi automaton of a formula",
        description=(
            "Translate a formula (Spot or LTL2BA syntax) into a state-based Büchi automaton with Spot "
            "and print it. The table lists, per state, the successors under each one-proposition "
            "letter ({} is the void letter)."
        ),
        epilog='example: mrta ltl show "GF pi1 & GF pi2" --format dot | dot -Tpng > aut.png',
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    show.add_argument("formula", help='e.g. "GF pi1 && GF pi2" or "F(p6 & F(p7 & F p1))"')
    show.add_argument(
        "--format", choices=["table", "hoa", "dot"], default="table", help="output format (default: table)"
    )
    show.set_defaults(handler=run_show)
    show_help(group)


def run_show(args: argparse.Namespace) -> int:
    aut = ltl.translate(args.formula)
    if args.format == "hoa":
        print(aut.hoa(), end="")
    elif args.format == "dot":
        print(aut.dot(), end="")
    else:
        print(table(aut))
    return 0


def table(aut: ltl.Automaton) -> str:
    letters = ["{}"] + [f"{{{p}}}" for p in aut.alphabet]
    width = max(8, *(len(x) for x in letters)) + 2
    lines = [
        f"formula   {aut.formula}",
        f"states    {aut.num_states}, initial {aut.initial}, accepting {sorted(aut.accepting)}",
        "",
        "state     " + "".join(f"{x:<{width}}" for x in letters),
    ]
    for s in range(aut.num_states):
        mark = ("->" if s == aut.initial else "  ") + ("*" if aut.is_accepting(s) else " ")
        cells = ["{" + ",".join(map(str, dst)) + "}" if dst else "-" for dst in aut.successors[s]]
        lines.append(f"{mark}{s:<7}" + "".join(f"{c:<{width}}" for c in cells))
    lines.append("\n-> initial, * accepting; cells give successor states, - none")
    return "\n".join(lines)
