"""``mrta infer`` and ``mrta verify``: the Inference Module and its formal verifier, offline.

``mrta infer WORLD --region R`` runs generation → verification → regeneration for the
issue at R and prints the formula, every attempt with its verdict, and the timings
(exit 0 verified, 1 fail-safe). ``mrta verify WORLD --region R --ltl F`` checks one
formula (exit 0 accepted, 1 rejected). Both exit 2 on bad input, and 0 with "nothing to
repair" when R meets its thresholds.
"""

from __future__ import annotations

import argparse
import contextlib
import os
import sys
import threading
import time
from collections.abc import Iterator, Mapping
from pathlib import Path
from typing import Any

import msgspec

from mrta.core.errors import InputError
from mrta.core.inference import Inference, InferenceResult, check_backend
from mrta.core.issue import Issue, describe
from mrta.core.verify import verify
from mrta.core.world import World
from mrta.runtime.cli.common import add_override_arguments, add_world_argument, print_json, world_from_args
from mrta.runtime.cli.processes import add_process_arguments
from mrta.runtime.launchfile import LaunchFile


def register(sub: argparse._SubParsersAction) -> None:  # type: ignore[type-arg]
    infer = sub.add_parser(
        "infer",
        help="infer a verified robot task for a broken region",
        description=(
            "Describe the issue at a region, generate a robot LTL formula with a backend, verify it "
            "formally, regenerate with the failures as negative examples, and give up with a fail-safe "
            "after --max-regenerations. Exit 0 with a verified formula, 1 on the fail-safe, 2 on bad input."
        ),
        epilog=(
            "examples:\n"
            "  mrta infer examples/chemlab --region p1 --json          one task, offline\n"
            "  mrta infer --world examples/chemlab --connect tcp/127.0.0.1:7447\n"
            "                                                          the inference process on a site bus"
        ),
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    infer.add_argument("world", nargs="?", metavar="WORLD", help="site file (TOML) or a folder holding world.toml")
    infer.add_argument("--region", metavar="R", help="the region to repair, e.g. p1 (offline mode)")
    add_override_arguments(infer)
    infer.add_argument("--backend", default="symbolic", help="LLM backend plugin (default: symbolic, no network)")
    infer.add_argument(
        "--backend-config",
        action="append",
        default=[],
        metavar="KEY=VALUE",
        help="backend option, e.g. model=gpt-4o, base_url=http://127.0.0.1:8000/v1, timeout=30 (repeatable)",
    )
    infer.add_argument(
        "--prompt-set",
        default="auto",
        help="prompt set plugin (default: auto — few-shot for a model without a chat template, else default)",
    )
    infer.add_argument("--max-regenerations", type=int, default=3, metavar="N", help="N_m (default: 3)")
    infer.add_argument(
        "--deadline",
        type=float,
        metavar="S",
        help="seconds the whole inference may take, regenerations included, before the fail-safe "
        "(default: none offline, 30 as a bus process)",
    )
    infer.add_argument("--quiet", action="store_true", help="no progress lines on stderr while the model thinks")
    infer.add_argument("--model-review", action="store_true", help="also ask the model to review (prompt P2)")
    infer.add_argument(
        "--library",
        metavar="PATH",
        help="task library file (default: $MRTA_TASK_LIBRARY or ~/.cache/mrta/tasks.sqlite)",
    )
    infer.add_argument("--no-cache", action="store_true", help="bypass the task library (no lookup, no store)")
    infer.add_argument("--json", action="store_true", help="print the whole result as JSON")
    bus = infer.add_argument_group("as a bus process (given --connect; same as `mrta process infer`)")
    add_process_arguments(bus, "infer", world_dest="world_option")
    infer.set_defaults(handler=run_infer)

    check = sub.add_parser(
        "verify",
        help="formally verify a robot formula for a broken region",
        description=(
            "Check a robot LTL formula against the issue at a region: it parses and names only this "
            "site's regions; it is satisfiable one region at a time and can finish; and it cannot be "
            "bypassed (sources before the region, acceptors after it) on any run that also respects the "
            "site's ordering rules, which the planner enforces on every plan (an accepted formula lists the "
            "rules its plan will respect). Exit 0 accepted, 1 rejected (with reasons and a bypassing run), "
            "2 bad input."
        ),
        epilog=(
            "examples:\n"
            '  mrta verify examples/chemlab --region p1 --ltl "F(p6 & F(p7 & F p1))"   accepted: recycled and\n'
            "      reservoir water (the reservoir alone holds 4 L of the 5 L needed)\n"
            '  mrta verify examples/greenhouse --region bed --ltl "F(tank & F bed)"   accepted: the planner\n'
            "      visits the pump first (a site rule)\n"
            '  mrta verify examples/chemlab --region p1 --ltl "F(p7 & F p1)" --json   rejected, with a bypassing run'
        ),
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    add_world_argument(check)
    check.add_argument("--region", required=True, metavar="R", help="the region to repair")
    add_override_arguments(check)
    check.add_argument(
        "--ltl", required=True, metavar="FORMULA", help='e.g. "F(p6 & F(p7 & F p1))" (Spot or LTL2BA syntax)'
    )
    check.add_argument("--json", action="store_true", help='print {"ok", "reasons", "counterexample", "rules"}')
    check.set_defaults(handler=run_verify)


def backend_config(items: list[str]) -> dict[str, str]:
    config: dict[str, str] = {}
    for item in items:
        key, sep, value = item.partition("=")
        if not sep or not key.strip():
            raise InputError(f"--backend-config {item!r}: expected KEY=VALUE, e.g. --backend-config model=gpt-4o")
        config[key.strip()] = value
    return config


def preflight_launch(launch: LaunchFile) -> None:
    """Check the backend of every inference process of a launch before anything starts (exit 2 on a misconfiguration).

    Without it a missing key or an unreachable server shows up as a process that dies and
    is restarted, or as one fail-safe per region, long after the command was typed.
    """
    import importlib

    module = importlib.import_module("mrta.runtime.processes.infer")
    parser = argparse.ArgumentParser(add_help=False, exit_on_error=False)
    module.add_arguments(parser)
    for spec in launch.process:
        if spec.kind != "infer":
            continue
        try:
            args, _ = parser.parse_known_args(spec.args)
        except argparse.ArgumentError as exc:
            raise InputError(f"{launch.source or 'launch file'}: process {spec.id!r}: {exc}") from None
        where = f"{launch.source or 'launch file'}: process {spec.id!r}"
        if not args.deadline > 0:
            raise InputError(f"{where}: --deadline {args.deadline:g}: must be a positive number of seconds")
        if args.max_regenerations < 0:
            raise InputError(f"{where}: --max-regenerations {args.max_regenerations}: must be 0 or more")
        # The process will run with its own `env` (OPENAI_BASE_URL, OLLAMA_HOST, …): check the
        # server it will talk to, not the one this shell's environment names.
        with _environment(spec.env):
            backend = check_backend(args.backend, backend_config(args.backend_config))
        note = deadline_note(backend, args.deadline, args.max_regenerations)
        if note:
            print(f"mrta: note: {where}: {note}", file=sys.stderr)


def deadline_note(backend: object, deadline: float, regenerations: int) -> str:
    """Say so when the deadline, not N_m, bounds a region's inference (a slow model then gets fewer tries)."""
    timeout = getattr(backend, "timeout", None)
    if not isinstance(timeout, (int, float)):
        return ""
    worst = (1 + regenerations) * float(timeout)
    if worst <= deadline:
        return ""
    return (
        f"the {deadline:g} s deadline comes before (1 + {regenerations}) x {float(timeout):g} s = {worst:g} s of "
        "model calls: a slow model gets fewer attempts than --max-regenerations allows (docs/llm.md)"
    )


@contextlib.contextmanager
def _environment(overrides: Mapping[str, str]) -> Iterator[None]:
    saved = {k: os.environ.get(k) for k in overrides}
    os.environ.update(overrides)
    try:
        yield
    finally:
        for key, value in saved.items():
            if value is None:
                os.environ.pop(key, None)
            else:
                os.environ[key] = value


def _issue(world: World, region: str) -> Issue | None:
    if region not in world.region_by_id:
        known = ", ".join(r.id for r in world.regions)
        raise InputError(f"--region {region!r}: no such region in site {world.site.name!r}; known: {known}")
    return describe(world, world.initial_state(), region)


def run_verify(args: argparse.Namespace) -> int:
    world = world_from_args(args)
    issue = _issue(world, args.region)
    if issue is None:
        message = f"{world.region(args.region).label} meets all its thresholds: nothing to repair"
        if args.json:
            print_json({"ok": True, "reasons": [], "counterexample": [], "message": message})
        else:
            print(message)
        return 0
    verdict = verify(world, world.initial_state(), issue, args.ltl)
    if args.json:
        print_json(
            {
                "ok": verdict.ok,
                "reasons": verdict.reasons,
                "counterexample": verdict.counterexample,
                "rules": verdict.rules,
            }
        )
    else:
        print(f"issue     {issue.text(world)}")
        print(f"formula   {args.ltl}")
        print(f"verdict   {'accepted' if verdict.ok else 'rejected'}")
        for reason in verdict.reasons:
            print(f"  - {reason}")
        if verdict.counterexample:
            print(f"bypassing run  {' → '.join(verdict.counterexample)}")
        if verdict.ok and world.rules:
            # The planner enforces the site's ordering rules on every plan of this formula.
            print("site rules " + ("the plan will respect:" if verdict.rules else "none bind this formula"))
            for rule in verdict.rules:
                print(f"  - {rule}")
    return 0 if verdict.ok else 1


def run_infer(args: argparse.Namespace) -> int:
    args.world = args.world or args.world_option
    if not args.world:
        raise InputError("mrta infer: give a site (WORLD or --world), e.g. mrta infer examples/chemlab --region p1")
    if args.connect:
        # One command name, two jobs: with --connect this is the site's inference process.
        from mrta.runtime.cli.processes import run_process
        from mrta.runtime.processes.infer import DEFAULT_DEADLINE

        if args.deadline is None:
            args.deadline = DEFAULT_DEADLINE
        check_backend(args.backend, backend_config(args.backend_config))
        return run_process("mrta.runtime.processes.infer", args)
    if not args.region:
        raise InputError("mrta infer: --region is required offline (or give --connect to run the bus process)")
    world = world_from_args(args)
    if _issue(world, args.region) is None:
        print(f"{world.region(args.region).label} meets all its thresholds: nothing to repair")
        return 0
    if args.max_regenerations < 0:
        raise InputError(f"--max-regenerations {args.max_regenerations}: must be 0 or more")
    if args.deadline is not None and not args.deadline > 0:
        raise InputError(f"--deadline {args.deadline:g}: must be a positive number of seconds")
    config = backend_config(args.backend_config)
    # A misconfigured backend is one clear error (exit 2), not N fail-safes; the checked
    # backend is the one used (a local model loads once).
    backend = check_backend(args.backend, config)
    library = None
    if not args.no_cache:
        from mrta.runtime.task_library import SqliteTaskLibrary

        library = SqliteTaskLibrary(Path(args.library) if args.library else None)
    try:
        inference = Inference(
            world,
            backend=backend,
            backend_name=args.backend,
            prompt_set=args.prompt_set,
            max_regenerations=args.max_regenerations,
            library=library,
            model_review=args.model_review,
        )
        deadline = time.monotonic() + args.deadline if args.deadline is not None else None
        with Waiting(args.backend, quiet=args.quiet or args.json or args.backend in ("symbolic", "replay")) as wait:
            result = inference.infer(world.initial_state(), args.region, deadline=deadline, progress=wait)
    finally:
        if library is not None:
            library.close()
    # The site rules the planner will add to the accepted formula (the key, the pump).
    rules = verify(world, world.initial_state(), result.issue, result.formula).rules if result.formula else []
    if args.json:
        print_json({**result_document(result), "rules": rules})
    else:
        print(report(world, result, rules))
    return 0 if result.ok else 1


class Waiting:
    """``mrta infer``'s progress on stderr: each model call as it starts and ends, and every
    ``EVERY`` seconds while the model thinks (a CPU model can take a minute per answer)."""

    EVERY = 5.0

    def __init__(self, backend: str, quiet: bool = False) -> None:
        self.backend = backend
        self.quiet = quiet
        self.started = 0.0
        self.number = 0
        self.waiting = threading.Event()
        self.stopped = threading.Event()
        self.thread: threading.Thread | None = None

    def __enter__(self) -> Waiting:
        if not self.quiet:
            self.thread = threading.Thread(target=self._tick, name="infer-progress", daemon=True)
            self.thread.start()
        return self

    def __exit__(self, *exc: object) -> None:
        self.stopped.set()
        self.waiting.set()

    def _say(self, text: str) -> None:
        if not self.quiet:
            print(f"… {text}", file=sys.stderr, flush=True)

    def _tick(self) -> None:
        while not self.stopped.is_set():
            self.waiting.wait()
            if self.stopped.wait(self.EVERY):
                return
            if self.waiting.is_set() and not self.stopped.is_set():
                self._say(
                    f"attempt {self.number}: still waiting for {self.backend} ({time.monotonic() - self.started:.0f} s)"
                )

    def __call__(self, event: str, number: int, attempt: Any) -> None:
        if event == "asking":
            self.number, self.started = number, time.monotonic()
            self._say(f"attempt {number}: asking {self.backend}")
            self.waiting.set()
            return
        self.waiting.clear()
        seconds = time.monotonic() - self.started
        verdict = "accepted" if attempt is not None and attempt.ok else "rejected"
        shown = attempt.formula if attempt is not None and attempt.formula else "(no formula)"
        self._say(f"attempt {number}: {shown} {verdict} after {seconds:.1f} s")


def result_document(result: InferenceResult) -> dict[str, Any]:
    doc: dict[str, Any] = msgspec.to_builtins(result)
    doc["table"] = result.table_row()
    return doc


def report(world: World, result: InferenceResult, rules: list[str] | None = None) -> str:
    lines = [f"issue     {result.issue.text(world)}", ""]
    for i, a in enumerate(result.attempts, 1):
        shown = a.formula if a.formula is not None else "(no formula)"
        verdict = "accepted" if a.ok else "rejected"
        lines.append(f"attempt {i} ({a.phase})  {shown}  {verdict}")
        lines.extend(f"    - {reason}" for reason in a.reasons)
        if a.formula is None and a.raw.strip():
            # Shown here, never sent back to the model (the next prompt carries the reasons only).
            lines.append(f"    answer: {' '.join(a.raw.split())[:160]!r}")
        if a.counterexample:
            lines.append(f"    bypassing run: {' → '.join(a.counterexample)}")
    lines.append("")
    if result.ok:
        source = " (from the task library)" if result.from_library else ""
        lines.append(f"formula   {result.formula}{source}")
        needs = ", ".join(f"{cap} {amount:g}" for cap, amount in sorted(result.required.items()))
        lines.append(f"required  {needs}")
        if rules:
            lines.append("site rules the plan will respect:")
            lines.extend(f"  - {rule}" for rule in rules)
    elif result.fail_safe is not None:
        lines.append(f"FAIL-SAFE {result.fail_safe.message}")
    t = result.timings
    lines.append(
        f"timings   generation {t.get('generation', 0.0):.3f} s, verification {t.get('verification', 0.0):.3f} s, "
        f"regeneration {t.get('regeneration', 0.0):.3f} s; NR {result.regenerations}"
    )
    return "\n".join(lines)
