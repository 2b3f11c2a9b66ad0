"""``mrta report RUN --out DIR``: pictures of a run (a JSON run log or an MCAP recording)."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from mrta.core.errors import InputError
from mrta.runtime import runlog


def register(sub: argparse._SubParsersAction) -> None:  # type: ignore[type-arg]
    parser = sub.add_parser(
        "report",
        help="draw a run: resource levels, robot Gantt chart, floor plan, verification path",
        description=(
            "Write PNG pictures of a run and an index.html showing them together. RUN is a JSON run log "
            "(format: docs/report.md) or an MCAP recording (mrta run --record, mrta replay)."
        ),
    )
    parser.add_argument("run", metavar="RUN", help="run log (.json) or recording (.mcap)")
    parser.add_argument("--out", required=True, metavar="DIR", help="folder for the PNGs and index.html")
    parser.add_argument(
        "--world",
        metavar="WORLD",
        help="site file for thresholds and walls (recordings only; default: the one recorded)",
    )
    parser.set_defaults(handler=run)


def load_run(path: str | Path, world: str | None = None) -> runlog.RunLog:
    file = Path(path)
    if not file.exists():
        raise InputError(f"{file}: no such run log or recording")
    if file.suffix == ".mcap":
        from mrta.core.loader import load_world
        from mrta.runtime.recording.recorder import damage, run_log_from_recording

        log = run_log_from_recording(file, world=load_world(world) if world else None)
        lost = damage(file)  # a recording whose writer was killed: read up to its last complete chunk
        if lost:
            print(f"mrta: warning: {lost}", file=sys.stderr)
        return log
    return runlog.load(file)


def run(args: argparse.Namespace) -> int:
    from mrta.runtime.recording.report import write_report

    log = load_run(args.run, args.world)
    files = write_report(log, args.out, base=Path(args.run).parent)
    for f in files:
        print(f)
    return 0
