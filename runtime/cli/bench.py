"""``mrta bench``: the paper's scalability sweeps, timed here and set beside the paper's figures."""

from __future__ import annotations

import argparse
import sys
from typing import Any

from mrta.core.loader import load_world, resolve_world_path
from mrta.runtime.cli.common import print_json

SWEEPS = ("robots", "robots-real", "resources", "regions")
HARD = ("hard-fleet", "hard-fleet10", "hard-types", "hard-regions")


def register(sub: argparse._SubParsersAction) -> None:  # type: ignore[type-arg]
    parser = sub.add_parser(
        "bench",
        help="run the paper's scalability sweeps and the hard instance families",
        description=(
            "Time the tree search (Tree^M, Tree^A, the ILPs, offline execution) on generated worlds for the "
            "paper's sweeps — robots, resource types, task regions — and print the median next to the paper's "
            "figure. 'hard' (or one hard-* family) times seeded hard instances cold (a fresh process, Spot "
            "included) and warm, beside the LP-relaxation floor of the same ILPs. 'objectives' compares the "
            "summed-travel-time and makespan objectives on random plans. 'inference' times the Inference "
            "Module; 'latency' the live loop over a router (--large: 10 regions x 3,000 robots); 'faults' the "
            "fault matrix; 'chaos' a soak of --minutes under random faults and disturbances, its invariants checked."
        ),
    )
    parser.add_argument(
        "sweep",
        nargs="?",
        default="all",
        choices=[*SWEEPS, *HARD, "hard", "objectives", "inference", "latency", "faults", "chaos", "all"],
    )
    parser.add_argument("--repeat", type=int, default=3, metavar="N", help="runs per point; the median is shown")
    parser.add_argument("--points", default="", metavar="N,N,...", help="only these sizes (e.g. 6,60)")
    parser.add_argument("--allocator", default="ortools", help="allocator plugin (default: ortools)")
    parser.add_argument("--baseline", choices=["monolithic"], help="also solve each point as one global ILP")
    parser.add_argument("--seed", type=int, default=0, help="seed for the inference benchmark")
    parser.add_argument(
        "--world",
        default="examples/chemlab",
        metavar="WORLD",
        help="site for 'inference' and 'latency' (default: examples/chemlab)",
    )
    parser.add_argument(
        "--disturbances", type=int, default=200, metavar="N", help="disturbances for 'latency' (default: 200)"
    )
    parser.add_argument("--no-cold", action="store_true", help="hard families: skip the fresh-process (cold) runs")
    parser.add_argument(
        "--large", action="store_true", help="latency: a generated site of 10 regions x 3,000 real-valued robots"
    )
    parser.add_argument("--plans", type=int, default=300, metavar="N", help="objectives: random plans (default 300)")
    parser.add_argument(
        "--only", default="", metavar="FAULT,...", help="'faults': only these (see mrta.runtime.fault_bench)"
    )
    parser.add_argument(
        "--minutes", type=float, default=3.0, metavar="M", help="'chaos': how long the soak runs (default 3)"
    )
    parser.add_argument("--json", action="store_true", help="print results as JSON")
    parser.set_defaults(handler=run)


def run(args: argparse.Namespace) -> int:
    if args.sweep == "chaos":  # not part of "all": a soak of its own (mrta.runtime.chaos_bench)
        from mrta.runtime import chaos_bench

        return chaos_bench.main(args, {})
    from mrta.core import bench  # imported here: OR-Tools and Spot load only for this command

    points = [int(p) for p in args.points.split(",") if p.strip()] or None
    sweeps = list(SWEEPS) if args.sweep == "all" else [args.sweep] if args.sweep in SWEEPS else []
    doc: dict[str, Any] = {}
    if args.repeat < 1:
        print("mrta bench: --repeat must be at least 1", file=sys.stderr)
        return 2
    if sweeps:

        def progress(point: bench.Point) -> None:
            if not args.json:
                print(bench.table([point]).splitlines()[1], flush=True)

        if not args.json:
            print(bench.table([]), flush=True)
        results = bench.run(
            sweeps,
            repeat=args.repeat,
            points=points,
            allocator=args.allocator,
            baseline=args.baseline,
            progress=progress,
            starting=_say,
        )
        doc["points"] = [p.as_dict() for p in results]
    families = [h.removeprefix("hard-") for h in HARD] if args.sweep == "hard" else []
    if args.sweep in HARD:
        families = [args.sweep.removeprefix("hard-")]
    if families:
        doc["hard"] = _hard(families, points, args)
    if args.sweep == "objectives":
        from mrta.core import hard_bench

        _say(f"comparing the objectives on {args.plans} random plans")
        doc["objectives"] = hard_bench.compare_objectives(args.plans, seed=args.seed)
        if not args.json:
            print(_objectives_text(doc["objectives"]))
    if args.sweep in ("inference", "all"):
        from mrta.core import inference_bench

        _say("timing the inference module")
        result = inference_bench.run(repeat=args.repeat, seed=args.seed, world=load_world(args.world))
        doc["inference"] = result
        if not args.json:
            print()
            print(_inference_text(result))
        # The loop with model-like answers at every example site (chemlab, warehouse, greenhouse).
        loop = inference_bench.model_like(repeat=args.repeat, seed=args.seed)
        doc["model_like"] = loop
        if not args.json:
            print()
            print(inference_bench.model_like_text(loop))
    if args.sweep == "latency":
        # Not part of "all": it starts a router and the processes, and takes about a minute.
        from mrta.runtime import latency_bench

        if args.large:
            latency = latency_bench.run_large(args.disturbances, say=_say)
        else:
            _say(f"latency: starting a router and the processes for {args.disturbances} disturbances")
            latency = latency_bench.run(args.disturbances, world_path=resolve_world_path(args.world))
        doc["latency"] = latency
        if not args.json:
            print(
                f"latency over {args.disturbances} disturbances (reading → violation → task → plan, model time "
                f"excluded): median {latency['median_ms']:.1f} ms, p99 {latency['p99_ms']:.1f} ms "
                f"(target p99 < 50 ms), max {latency['max_ms']:.1f} ms"
            )
    if args.sweep == "faults":
        # Not part of "all" either: each try is a whole `mrta run` with a fault injected.
        from mrta.runtime import fault_bench

        return fault_bench.main(args, doc)
    if args.json:
        print_json(doc)
    return 0


def _say(text: str) -> None:
    """Progress on stderr (also with --json): long benches never run silent."""
    print(f"… {text}", file=sys.stderr, flush=True)


def _hard(families: list[str], points: list[int] | None, args: argparse.Namespace) -> list[dict[str, Any]]:
    from mrta.core import hard_bench

    rows = []
    if not args.json:
        print(hard_bench.table([]), flush=True)
    for family in families:
        for size in hard_bench.points(family):
            if points and size not in points:
                continue
            point = hard_bench.run_point(
                family, size, repeat=args.repeat, allocator=args.allocator, cold=not args.no_cold, say=_say
            )
            rows.append(point.as_dict())
            if not args.json:
                print(hard_bench.table([point]).splitlines()[1], flush=True)
    return rows


def _objectives_text(result: dict[str, Any]) -> str:
    lines = [f"objectives on {result['plans']} random plans: makespan team against the summed-time team (8)"]
    for key, what in (
        ("route", "route known to the allocator"),
        ("first_hop", "first hop only, before the route refit"),
    ):
        r = result[key]
        lines.append(
            f"  {what}: finishes sooner in {r['shorter_share']:.0%} of plans (median {r['makespan_saved_median']:.1%}, "
            f"max {r['makespan_saved_max']:.1%} sooner), later in {r['longer']}; summed travel time "
            f"+{r['summed_time_extra_median']:.1%} (median) when sooner"
        )
    return "\n".join(lines)


# Table IV of the paper (time in s, success rates), for the rows we can compare with.
PAPER_TABLE_IV = {
    "rule_based": (2.41, 0.42, 0.68, 0.26, 0.64, 0.08),
    "symbolic": (8.17, 0.99, 1.00, 1.00, 1.00, 0.96),  # the paper's LLM method ("Ours")
}


def _inference_text(result: dict[str, Any]) -> str:
    """Success rate per scenario category (Table IV), ours beside the paper's."""
    cols = ("success_rate", "SR-SS", "SR-SM", "SR-MS", "SR-MM")
    lines = [
        f"inference on {result['site']}: {len(result['scenarios'])} scenarios x {result['repeat']} repeat(s)",
        f"{'method':<12}{'time s':>10}{'SR':>7}{'SR-SS':>7}{'SR-SM':>7}{'SR-MS':>7}{'SR-MM':>7}   paper (time, SR…)",
    ]
    for method, row in result["methods"].items():
        paper = PAPER_TABLE_IV.get(method)
        ref = "  ".join(f"{v:g}" for v in paper) if paper else "-"
        rates = "".join(f"{row[c]:>7.2f}" for c in cols)
        lines.append(f"{method:<12}{row['time_s']:>10.4f}{rates}   {ref}")
    lines.append("paper: 'symbolic' is compared with the paper's LLM method (GPT-4o), 'rule_based' with its baseline")
    return "\n".join(lines)
