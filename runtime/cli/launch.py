"""``mrta launch FILE.toml`` and ``mrta run WORLD``."""

from __future__ import annotations

import argparse
import signal
import sys
import threading
from pathlib import Path

from msgspec.structs import replace

from mrta.core.errors import InputError
from mrta.core.loader import load_world, resolve_world_path
from mrta.runtime.cli.infer import preflight_launch
from mrta.runtime.cli.preflight import check_plugin_names
from mrta.runtime.engine import ENGINES
from mrta.runtime.launchfile import add_args, default_launch_path, load_launch_file, override_args


def register(sub: argparse._SubParsersAction) -> None:  # type: ignore[type-arg]
    launch = sub.add_parser(
        "launch",
        help="start the processes of a launch file",
        description="Start a site router and the processes of a launch file, restart them by their policy, "
        "and stop everything in order (SIGINT → SIGTERM → SIGKILL) on Ctrl-C.",
        epilog="example: mrta launch examples/chemlab/robots.toml   (a router, the processes, one process per robot)",
    )
    launch.add_argument("file", metavar="FILE.toml")
    launch.add_argument("--world", help="override the launch file's [launch] world")
    launch.set_defaults(handler=run_launch)

    run = sub.add_parser(
        "run",
        help="run a whole site: router, monitor, inference, allocation, simulator, supervisor",
        description="Run a site with the built-in launch file and its own loopback router on a free port.",
        epilog="example: mrta run examples/chemlab --until-verified --timeout 60",
    )
    run.add_argument("world", metavar="WORLD", help="site file (TOML) or a folder holding world.toml")
    run.add_argument(
        "--until-verified",
        action="store_true",
        help="exit 0 once the environment LTL is verified for n_s cycles, with a summary",
    )
    run.add_argument("--timeout", type=float, metavar="S", help="exit 1 after S seconds, saying what is still broken")
    run.add_argument("--launch", metavar="FILE", help="a launch file instead of the built-in one")
    run.add_argument("--backend", help="LLM backend plugin for inference (default: the launch file's, symbolic)")
    run.add_argument(
        "--backend-config",
        action="append",
        default=[],
        metavar="KEY=VALUE",
        help="backend option for inference, e.g. model=llama3.1 (repeatable; see docs/llm.md)",
    )
    run.add_argument("--prompt-set", help="prompt set plugin")
    run.add_argument(
        "--deadline",
        type=float,
        metavar="S",
        help="seconds one region's inference may take, regenerations included (default 30; a CPU model needs more)",
    )
    run.add_argument("--max-regenerations", type=int, metavar="N", help="N_m, regenerations before the fail-safe")
    run.add_argument("--allocator", help="allocator plugin (default: the launch file's, ortools)")
    run.add_argument("--speedup", type=float, help="simulated seconds per wall second")
    run.add_argument(
        "--engine",
        choices=ENGINES,
        help="simulator engine: pybullet (the built-in launch file's: walls, A* paths, physics), kinematic "
        "(the same paths, no physics: faster), or external (no simulator: one robot process per robot, "
        "`mrta robot`, handed its legs over the bus)",
    )
    run.add_argument(
        "--record",
        metavar="RUN.mcap",
        help="record the run into an MCAP file that Foxglove opens (and mrta report / mrta replay read)",
    )
    run.add_argument(
        "--foxglove",
        nargs="?",
        const="127.0.0.1:8765",
        metavar="HOST:PORT",
        help="serve the running site to Foxglove over WebSocket (default 127.0.0.1:8765; port 0: any free one)",
    )
    run.add_argument(
        "--foxglove-allow-remote",
        action="store_true",
        help="let --foxglove listen on a non-loopback address (no authentication: anyone reaching it sees the site)",
    )
    run.add_argument(
        "--json",
        action="store_true",
        help="print the summary as one JSON document on stdout (the processes' lines go to stderr)",
    )
    run.set_defaults(handler=run_run)


def run_launch(args: argparse.Namespace) -> int:
    from mrta.runtime.launcher import Launcher

    launch = load_launch_file(args.file, world=str(resolve_world_path(args.world)) if args.world else None)
    check_plugin_names(launch)  # every plugin name, before any process starts (exit 2)
    preflight_launch(launch)
    stop = threading.Event()
    for sig in (signal.SIGINT, signal.SIGTERM):
        signal.signal(sig, lambda *_: stop.set())
    code: int = Launcher(launch, args.file).run(stop)
    return code


def run_run(args: argparse.Namespace) -> int:
    from mrta.runtime.run import run

    world_path = resolve_world_path(args.world).resolve()
    world = load_world(world_path)
    launch = load_launch_file(args.launch or default_launch_path(), world=str(world_path))
    for value, kind, flag in (
        (args.backend, "infer", "--backend"),
        (args.prompt_set, "infer", "--prompt-set"),
        (args.deadline, "infer", "--deadline"),
        (args.max_regenerations, "infer", "--max-regenerations"),
        (args.allocator, "allocate", "--allocator"),
        (args.speedup, "sim", "--speedup"),
        (args.engine, "sim", "--engine"),
    ):
        if value is not None:
            launch = override_args(launch, kind, flag, str(value))
    for item in args.backend_config:
        launch = add_args(launch, "infer", ["--backend-config", item])
    if args.engine == "external":
        from mrta.runtime.robots_launch import with_robots

        # One process per robot (``mrta robot``), the sim process as their executor.
        launch = with_robots(replace(launch, launch=replace(launch.launch, executor="external")))
    check_plugin_names(launch)  # every plugin name, before any process starts (exit 2)
    preflight_launch(launch)  # a misconfigured backend: one clear error (exit 2) before any process starts
    record = Path(args.record) if args.record else None
    if record is not None and not record.parent.is_dir():
        raise InputError(f"--record {record}: no such folder {record.parent}")
    if record is not None and record.is_dir():
        raise InputError(f"--record {record}: is a folder; give a file name, e.g. --record {record / 'run.mcap'}")
    live = None
    if args.foxglove is not None:
        from mrta.runtime.foxglove.server import check_endpoint, parse_endpoint

        live = parse_endpoint(args.foxglove)
        warning = check_endpoint(*live, allow_remote=args.foxglove_allow_remote)
        if warning:
            print(warning, file=sys.stderr)
    on_summary = None
    if args.json:
        from mrta.runtime.cli.common import print_json
        from mrta.runtime.run_json import summary_doc

        def on_summary(watcher: object, code: int) -> None:
            print_json(summary_doc(watcher, code))  # type: ignore[arg-type]

    code: int = run(
        world,
        launch,
        until_verified=args.until_verified,
        timeout=args.timeout,
        record=record,
        foxglove=live,
        out=sys.stderr if args.json else None,
        on_summary=on_summary,
    )
    return code
