"""``mrta bench``: the paper's scalability sweeps, timed here and set beside the paper's figures."""

from __future__ import annotations

import argparse
import importlib
import json
import sys
from typing import Any

from mrta.runtime.cli.common import print_json

SWEEPS = ("robots", "resources", "regions")


def register(sub: argparse._SubParsersAction) -> None:  # type: ignore[type-arg]
    parser = sub.add_parser(
        "bench",
        help="run the paper's scalability sweeps",
        description=(
            "Time the tree search (Tree^M, Tree^A, the ILPs, offline execution) on generated worlds for the "
            "paper's sweeps — robots, resource types, task regions — and print the median next to the paper's "
            "figure. 'inference' times the Inference Module instead."
        ),
    )
    parser.add_argument("sweep", nargs="?", default="all", choices=[*SWEEPS, "inference", "all"])
    parser.add_argument("--repeat", type=int, default=3, metavar="N", help="runs per point; the median is shown")
    parser.add_argument("--points", default="", metavar="N,N,...", help="only these sizes (e.g. 6,60)")
    parser.add_argument("--allocator", default="ortools", help="allocator plugin (default: ortools)")
    parser.add_argument("--baseline", choices=["monolithic"], help="also solve each point as one global ILP")
    parser.add_argument("--seed", type=int, default=0, help="seed for the inference benchmark")
    parser.add_argument("--json", action="store_true", help="print results as JSON")
    parser.set_defaults(handler=run)


def run(args: argparse.Namespace) -> int:
    from mrta.core import bench  # imported here: OR-Tools and Spot load only for this command

    points = [int(p) for p in args.points.split(",") if p.strip()] or None
    sweeps = list(SWEEPS) if args.sweep == "all" else [args.sweep] if args.sweep != "inference" else []
    doc: dict[str, Any] = {}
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
        )
        doc["points"] = [p.as_dict() for p in results]
    if args.sweep in ("inference", "all"):
        try:
            inference_bench = importlib.import_module("mrta.core.inference_bench")
        except ModuleNotFoundError:
            print("mrta bench inference: mrta.core.inference_bench is not installed; skipped", file=sys.stderr)
            if args.sweep == "inference":
                return 1
        else:
            result = inference_bench.run(repeat=args.repeat, seed=args.seed)
            doc["inference"] = result
            if not args.json:
                print()
                print(result if isinstance(result, str) else _inference_text(result))
    if args.json:
        print_json(doc)
    return 0


def _inference_text(result: Any) -> str:
    render = getattr(result, "table", None)
    if callable(render):
        return str(render())
    return json.dumps(result, indent=2, default=str) if isinstance(result, dict) else str(result)
