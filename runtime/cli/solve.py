"""``mrta solve``: the whole loop offline — verify, infer, allocate, execute — and report."""

from __future__ import annotations

import argparse
import sys

from mrta.core.check import check_report
from mrta.core.robot_tree import AT_HOME
from mrta.core.solve import SolveReport, report_json, solve
from mrta.core.verdict import broken_text
from mrta.runtime.cli.common import add_override_arguments, add_world_argument, print_json, world_from_args


def register(sub: argparse._SubParsersAction) -> None:  # type: ignore[type-arg]
    parser = sub.add_parser(
        "solve",
        help="verify the environment LTL offline, repairing broken regions",
        description=(
            "Run the resource planning tree over a site without a bus: every region found broken on the "
            "chosen path gets a verified robot formula, an allocated fleet and an offline execution. "
            "Exit 0 when the environment LTL is verified — an accepting run whose inspected regions all end within "
            "their thresholds (docs/semantics.md, 'Verified') — 1 otherwise, with the reason."
        ),
    )
    add_world_argument(parser)
    add_override_arguments(parser)
    parser.add_argument("--json", action="store_true", help="print the report as JSON")
    parser.add_argument(
        "--check",
        action="store_true",
        help="re-check every repair independently of the planner: its visits against its formula (Spot) and "
        "the site's rules, the allocation against the amounts, the final readings against the thresholds; "
        "exit 1 on any failure",
    )
    parser.add_argument("--backend", default="symbolic", help="LLM backend plugin (default: symbolic)")
    parser.add_argument("--allocator", default="ortools", help="allocator plugin (default: ortools)")
    parser.add_argument("--prompt-set", default="default", help="prompt set plugin (default: default)")
    parser.add_argument("--max-regenerations", type=int, default=3, metavar="N", help="N_m (default: 3)")
    parser.add_argument("--suffix-cycles", type=int, default=None, metavar="N", help="override n_s")
    parser.set_defaults(handler=run)


def run(args: argparse.Namespace) -> int:
    world = world_from_args(args)
    report = solve(
        world,
        backend=args.backend,
        allocator=args.allocator,
        max_regenerations=args.max_regenerations,
        prompt_set=args.prompt_set,
        suffix_cycles=args.suffix_cycles,
    )
    doc = report_json(report)
    if args.json:
        print_json(doc)
    else:
        print(render(report))
    if args.check:
        failures = check_report(world, doc)
        # With --json, stdout stays one JSON document; the check speaks on stderr.
        out = sys.stderr if args.json else sys.stdout
        for failure in failures:
            print(f"check: {failure}", file=out)
        print(f"check: {len(doc['repairs'])} repairs re-checked, {len(failures)} failures", file=out)
        if failures:
            return 1
    return 0 if report.satisfied else 1


def _amounts(cells: dict[str, float], units: dict[str, str]) -> str:
    return ", ".join(f"{r} {abs(a):g}{(' ' + units[r]) if units.get(r) else ''}" for r, a in cells.items())


def render(report: SolveReport) -> str:
    world, plan = report.world, report.plan
    units = {r.name: r.unit for r in world.resources}
    lines = [f"{world.site.name}: {world.environment.ltl}  (n_s = {plan.suffix_cycles})", ""]
    if plan.satisfied:
        lines.append("verification path")
        for stage, indices in plan.stages.items():
            steps = " -> ".join(plan.path[i].region or "q0" for i in indices)
            lines.append(f"  {stage:<5} {steps}")
    else:
        lines.append("no verification path found")
    for k, record in enumerate(report.repairs, 1):
        p, issue = record.plan, record.issue
        broken = []
        if issue.deficits:
            broken.append("short of " + _amounts(issue.deficits, units))
        if issue.surpluses:
            broken.append("excess " + _amounts(issue.surpluses, units))
        lines += [
            "",
            f"repair {k}  {world.region(record.region).label}: {'; '.join(broken)}",
            f"  formula   {record.formula}"
            + (f"  (after {record.regenerations} regeneration(s))" if record.regenerations else "")
            + ("  (task library)" if record.from_library else ""),
            "  robots    "
            + ", ".join(
                f"{rid} ({', '.join(f'{c} {v:g}' for c, v in caps.items())})"
                + (f" from {start}" if start != AT_HOME else "")
                for rid, caps, start in zip(
                    p.robot_ids, p.capabilities, p.starts or (AT_HOME,) * len(p.robot_ids), strict=True
                )
            ),
            f"  visits    {' -> '.join(p.visits)}",
            f"  cost      {p.cost:.3f} (makespan; summed travel {p.objective:.3f}, {p.solver})",
        ]
        for fb in record.feedback:
            lines.append(f"  feedback  {fb}")
    lines.append("")
    lines.append(f"total cost {plan.cost:.3f}" if plan.satisfied else "total cost -")
    lines.append("timings    " + ", ".join(f"{m} {s * 1000:.1f} ms" for m, s in report.timings.items()))
    verdict = report.verdict
    for failure in dict.fromkeys([*report.failures, *verdict.reasons]):
        lines.append(f"problem    {failure}")
    for region, cells in verdict.unrequired.items():
        lines.append(f"note       {broken_text(world, region, cells)}, but the verified run never inspects it")
    lines.append("satisfied" if verdict.verified else "NOT satisfied")
    return "\n".join(lines)
