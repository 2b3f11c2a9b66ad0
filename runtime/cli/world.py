"""``mrta world check``: validate a site file and print a one-screen summary."""

from __future__ import annotations

import argparse
import sys
from collections import Counter

from mrta.core import ltl, world_check
from mrta.core.fleet import fleet_of
from mrta.core.world import World
from mrta.runtime.cli.common import add_override_arguments, add_world_argument, show_help, world_from_args


def register(sub: argparse._SubParsersAction) -> None:  # type: ignore[type-arg]
    world = sub.add_parser("world", help="inspect site files", description="Inspect site files.")
    actions = world.add_subparsers(dest="world_command", metavar="ACTION")
    check = actions.add_parser(
        "check",
        help="validate a site and summarise it",
        description=(
            "Validate a site file: schema, references between tables, thresholds, capabilities "
            "and the environment LTL (it must have an accepting run, one region at a time); a watched threshold "
            "needs a robot that can carry its resource. Warns where no supplier, converter or acceptor can "
            "restore a threshold. Exit 0 when valid (with a summary), 2 on any problem."
        ),
    )
    add_world_argument(check)
    add_override_arguments(check)
    check.set_defaults(handler=run_check)
    show_help(world)


def run_check(args: argparse.Namespace) -> int:
    world = world_from_args(args)
    problems = world_check.errors(world)
    for problem in problems:
        print(f"mrta: error: {problem}", file=sys.stderr)
    if problems:
        return 2
    print(summary(world))
    for warning in world_check.warnings(world):
        print(f"warning: {warning}")
    return 0


def _fmt(value: float) -> str:
    return f"{value:g}"


def summary(world: World) -> str:
    env = world.environment
    aut = ltl.translate(env.ltl, sorted(env.propositions))
    fleet = fleet_of(world)
    lines = [
        f"{world.site.name}: {world.site.title}".rstrip(": ") + f"  ({world.source})",
        f"environment LTL  {env.ltl}",
        f"                 {aut.num_states} automaton states, {len(aut.accepting)} accepting; "
        f"n_s = {env.suffix_cycles}, c_v = {_fmt(env.verification_cost)}",
        "",
        "regions",
    ]
    bound = world.proposition_of_region
    rows = []
    for region in world.regions:
        broken = region.violations()
        state = (
            "ok"
            if not broken
            else "BROKEN: "
            + ", ".join(
                f"{res} {'short' if amount > 0 else 'over'} by {_fmt(abs(amount))}" for res, amount in broken.items()
            )
        )
        held = ", ".join(f"{res}={_fmt(v)}" for res, v in region.resources.items()) or "-"
        th = ", ".join(f"{res}{'>=' if v > 0 else '<='}{_fmt(abs(v))}" for res, v in region.thresholds.items() if v)
        rows.append((region.id, bound.get(region.id, ""), region.name, held, th or "-", state if th else ""))
    widths = [max(len(row[k]) for row in rows) for k in range(5)]
    for row in rows:
        cells = [f"{row[k]:<{widths[k]}}" for k in range(5)] + [row[5]]
        lines.append("  " + "  ".join(cells).rstrip())
    units = {r.name: r.unit for r in world.resources}
    lines += [
        "",
        "resources  " + ", ".join(f"{r.name} [{units[r.name] or '-'}] <- {r.capability_name}" for r in world.resources),
    ]
    facts = (
        [f"{s.region} supplies {s.resource}" for s in world.suppliers]
        + [f"{a.region} accepts {a.resource}" for a in world.acceptors]
        + [f"{c.region} converts {c.input} -> {c.output} x{_fmt(c.ratio)}" for c in world.converters]
        + [
            f"visit {r.visit} before "
            + (f"fetching {r.before_fetching}" if r.before_fetching else f"visiting {r.before_visiting}")
            for r in world.rules
        ]
    )
    lines.append("site facts " + ("; ".join(facts) if facts else "(none)"))
    classes = Counter(fleet.classes)
    totals = ", ".join(f"{name}={_fmt(v)}" for name, v in fleet.totals().items())
    lines.append(f"robots     {len(fleet)} ({', '.join(f'{n} {c}' for c, n in classes.items())}); total {totals}")
    if world.site.standby:
        lines.append(f"standby    {world.site.standby}")
    broken_regions = [r.id for r in world.regions if r.violations() and r.id in bound]
    lines += ["", f"valid; {len(broken_regions)} watched region(s) currently break their thresholds"]
    return "\n".join(lines)
