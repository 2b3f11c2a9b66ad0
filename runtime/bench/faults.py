"""Fault injection on a real run: ``mrta run WORLD --until-verified`` with one fault at its first plan.

Each try starts ``mrta run`` as its own OS process (its own loopback router, supervisor
and the four working processes), waits for the first ``plan`` line the allocator logs,
injects the fault, and reads the run's summary:

* **verified** — the run ended with the environment LTL verified;
* **final readings** — equal to a fault-free run's (the chemlab ends exactly at its
  thresholds, so a second repair of any region shows);
* **tasks lost** — regions broken at the start that ended with neither a repair (listed
  completed, or the fault-free final readings) nor a fail-safe; **tasks duplicated** — completed repairs beyond one per region;
* **time to recover** — from the injection to the end of the run.

The faults are the rows of the table in issue 9. The child processes of ``mrta run``
are found with psutil by their command line (``-m mrta.runtime process sim …``,
``-m mrta.runtime router …``), so a fault hits exactly one of them.

    mrta bench faults [--repeat N] [--only sigkill-router,…]
"""

from __future__ import annotations

import contextlib
import logging
import math
import os
import queue
import re
import signal
import subprocess
import sys
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

CHEMLAB = Path(__file__).resolve().parents[2] / "examples" / "chemlab"
PLAN_LINE = re.compile(r"^\[allocate\] .*\bplan \S+ r\d+:")
COMPLETION_LINE = re.compile(r"^\[sim\] .*\btask \S+ completed at t=")
ROUTER_LINE = re.compile(r"router listening on (tcp/\S+)")
# The run's router admits only its own identities; the injections play its sensor.
CREDENTIALS_LINE = re.compile(r"\[launch\] credentials in (\S+)")
READING = re.compile(r"([A-Za-z_][\w.\-]*)=([^,\s]+)")
REPAIR_LINE = re.compile(r"^  (\S+)\s+(\S+)\s+(completed|aborted|allocated|inferred)\s")
FAILSAFE_LINE = re.compile(r"^  fail-safe at (\S+):")
FREEZE_SECONDS = 10.0
BIG_PAYLOAD = 10 * 1024 * 1024


@dataclass
class Outcome:
    """What one try of ``mrta run`` ended with."""

    fault: str
    exit_code: int | None
    verified: bool
    injected: bool
    final: dict[str, dict[str, float]] = field(default_factory=dict)
    completed: dict[str, int] = field(default_factory=dict)  # region -> completed repairs
    failsafes: set[str] = field(default_factory=set)
    recover_s: float | None = None
    left_running: list[str] = field(default_factory=list)  # children alive after `mrta run` died
    check: str = ""  # the fault's own verdict ("" when it has none, else what went wrong)
    output: list[str] = field(default_factory=list)

    def lost(self, broken: set[str], baseline: Outcome | None = None) -> int:
        """Regions broken at the start that were neither repaired nor sent to the fail-safe.

        A repair counts when the summary lists it completed, or when the region ends with a
        fault-free run's readings: ``mrta run`` may stop on verification a moment before it
        hears the last completion (the readings that verify come first).
        """
        return sum(
            1
            for r in broken
            if not self.completed.get(r)
            and r not in self.failsafes
            and (baseline is None or r not in baseline.final or self.final.get(r) != baseline.final[r])
        )

    def duplicated(self) -> int:
        return sum(max(0, n - 1) for n in self.completed.values())

    def tail(self, n: int = 60) -> str:
        return "\n".join(self.output[-n:])


class Run:
    """One ``mrta run`` child, its output lines, and its descendants."""

    def __init__(
        self,
        world: Path,
        timeout: float,
        extra: list[str] | None = None,
        until_verified: bool = True,
        state_dir: str | None = None,
    ) -> None:
        argv = [sys.executable, "-m", "mrta.runtime", "run", str(world)]
        argv += ["--until-verified"] if until_verified else []
        argv += ["--timeout", f"{timeout:g}"]
        env = {**os.environ, "PYTHONUNBUFFERED": "1"}
        env.pop("MRTA_STATE_DIR", None)  # each try starts from a clean site ...
        if state_dir:
            env["MRTA_STATE_DIR"] = state_dir  # ... but a site restarted after a power cut (mrta.runtime.bench.chaos)
        self.popen = subprocess.Popen(
            [*argv, *(extra or [])],
            stdout=subprocess.PIPE,
            stderr=subprocess.STDOUT,
            stdin=subprocess.DEVNULL,
            text=True,
            env=env,
            start_new_session=True,  # a fault that kills `mrta run` leaves no one to signal our group
        )
        self.lines: queue.Queue[str | None] = queue.Queue()
        self.output: list[str] = []
        self.endpoint = ""
        self.credentials = ""
        threading.Thread(target=self._read, daemon=True).start()

    def _read(self) -> None:
        assert self.popen.stdout is not None
        for line in self.popen.stdout:
            self.lines.put(line.rstrip("\n"))
        self.lines.put(None)

    def next_line(self, timeout: float) -> str | None:
        """The next output line, ``None`` at the end; raises ``queue.Empty`` on timeout."""
        line = self.lines.get(timeout=timeout)
        if line is not None:
            self.output.append(line)
            if not self.endpoint and (m := ROUTER_LINE.search(line)):
                self.endpoint = m.group(1)
            if not self.credentials and (m := CREDENTIALS_LINE.search(line)):
                self.credentials = m.group(1)
        return line

    def descendants(self) -> list[Any]:
        import psutil

        try:
            return list(psutil.Process(self.popen.pid).children(recursive=True))
        except psutil.NoSuchProcess:
            return []

    def child(self, role: str) -> Any:
        """The live descendant running ``role`` (``sim``, ``monitor``, …, ``supervise`` or ``router``)."""
        for proc in self.descendants():
            if _role(proc) == role:
                return proc
        raise LookupError(f"no {role} process under mrta run (pid {self.popen.pid})")

    def kill_all(self) -> None:
        for proc in self.descendants():
            with contextlib.suppress(Exception):
                proc.kill()
        if self.popen.poll() is None:
            self.popen.kill()
        self.popen.wait()


@dataclass
class Fault:
    name: str
    what: str
    inject: Callable[[Run, Outcome], None]
    # A fault that ends the run itself is judged by its own check, not by verification.
    ends_run: bool = False


def _signal(role: str, sig: int) -> Callable[[Run, Outcome], None]:
    def inject(run: Run, _o: Outcome) -> None:
        run.child(role).send_signal(sig)

    return inject


def _freeze(role: str, seconds: float) -> Callable[[Run, Outcome], None]:
    def inject(run: Run, _o: Outcome) -> None:
        proc = run.child(role)
        proc.send_signal(signal.SIGSTOP)

        def thaw() -> None:
            with contextlib.suppress(Exception):
                proc.send_signal(signal.SIGCONT)

        timer = threading.Timer(seconds, thaw)
        timer.daemon = True
        timer.start()

    return inject


def _kill_run(run: Run, outcome: Outcome) -> None:
    children = run.descendants()
    names = {p.pid: _name(p) for p in children}
    # "None left" means something only if they were all there to be left: the router, the
    # supervisor and the processes it started (its children, not ours).
    missing = sorted(set(RUN_ROLES) - {_role(p) for p in children})
    run.popen.kill()
    alive = still_running(children, timeout=15.0)
    outcome.left_running = [f"{names[p.pid]} ({_state(p)})" for p in alive]
    for proc in alive:
        with contextlib.suppress(Exception):
            proc.kill()
    found = [f"found no {', '.join(missing)} under mrta run before the kill"] if missing else []
    left = [f"left running: {', '.join(outcome.left_running)}"] if outcome.left_running else []
    outcome.check = "; ".join(found + left)


# What ``mrta run`` of the built-in launch file has running at its first plan.
RUN_ROLES = ("router", "supervise", "sim", "monitor", "infer", "allocate")


def _role(proc: Any) -> str:
    """The mrta role a process runs (``router``, ``sim``, …), or "" for anything else."""
    try:
        cmd = proc.cmdline()
    except Exception:
        return ""
    if "mrta.runtime" not in cmd:
        return ""
    rest = cmd[cmd.index("mrta.runtime") + 1 :]
    if rest[:1] == ["process"]:
        return rest[1] if len(rest) > 1 else ""
    return rest[0] if rest else ""


def _name(proc: Any) -> str:
    try:
        return " ".join(proc.cmdline()[2:5])
    except Exception:
        return f"pid {proc.pid}"


def still_running(procs: list[Any], timeout: float) -> list[Any]:
    """The psutil processes of ``procs`` still running after up to ``timeout`` s of waiting.

    Polled rather than psutil.wait_procs: they are not our children, and one that has exited
    but is not reaped yet (a zombie, until init gets to it) is gone, not left running.
    """
    deadline = time.monotonic() + timeout
    while (alive := [p for p in procs if _running(p)]) and time.monotonic() < deadline:
        time.sleep(0.1)
    return alive


def _running(proc: Any) -> bool:
    import psutil

    try:
        return bool(proc.is_running() and proc.status() != psutil.STATUS_ZOMBIE)
    except psutil.Error:
        return False


def _state(proc: Any) -> str:
    """How a process left running stands: enough to tell a hang from a slow shutdown."""
    try:
        return f"{proc.status()}, parent {proc.ppid()}, {len(proc.threads())} threads"
    except Exception:
        return "gone"


def _open_bus(run: Run) -> Any:
    from mrta.runtime.bus.zenoh_bus import ZenohBus

    return ZenohBus.open([run.endpoint], timeout=10.0, config_file=f"{run.credentials}/sensor.json5")


def _sensor_during_outage(run: Run, outcome: Outcome) -> None:
    """A sensor linked before the router dies publishes while it is down; the reading must arrive."""
    import psutil

    from mrta.runtime import messages as m
    from mrta.runtime.keys import Keys
    from mrta.runtime.sensor import Sensor

    bus = _open_bus(run)
    keys = Keys("chemlab")
    states: list[m.VerificationState] = []
    decoder = m.Decoder()

    def on_state(sample: Any) -> None:
        msg = decoder.decode(sample.payload, sample.key)
        if isinstance(msg, m.VerificationState):
            states.append(msg)

    bus.subscribe(keys.verification(), on_state)
    sensor = Sensor("chemlab", bus=bus, wait=0)  # the router is down: flush below says what happened
    router = run.child("router")
    router.kill()
    psutil.wait_procs([router], timeout=5.0)
    # No threshold and no repair concerns p5's reagent: the reading changes nothing but
    # itself, so it shows whether it arrived.
    sensor.publish("p5", "reagent", 7.0, "g")
    try:
        bus.flush(15.0)
    except Exception as exc:  # the honest alternative to delivery: the sender is told
        outcome.check = f"sensor told: {exc}"

    def verdict() -> None:
        last = states[-1].readings.get("p5", {}).get("reagent") if states else None
        if last != 7.0 and not outcome.check.startswith("sensor told"):
            outcome.check = f"reading published during the router outage lost (p5 reagent {last})"
        bus.close()

    outcome_hooks[id(outcome)] = verdict


def _big_payloads(run: Run, outcome: Outcome) -> None:
    """A misbehaving client floods plan and resource keys with 10 MB payloads while the real plans go out.

    Each key is flooded as an identity the ACL lets put it (a plan as the allocator's), so
    the payloads reach the processes rather than being dropped at the router. The router
    delivers every key to every identity: a listener hearing the huge plans shows that the
    simulator and inference (which listen to plans) were sent them too.
    """
    import zenoh

    from mrta.runtime.bus import config as zconfig

    def session(identity: str) -> Any:
        return zenoh.open(zconfig.build(zconfig.client_settings([run.endpoint]), f"{run.credentials}/{identity}.json5"))

    from mrta.runtime.keys import Keys

    keys = Keys("chemlab")
    writers = {kind: _writer(kind) for kind in ("plan", "resource")}
    floods = {kind: session(writer) for kind, writer in writers.items()}
    # Resource keys end in the sender's identity (the ACL binds it): flood under the writer's own.
    junk_key = {
        "plan": lambda i: keys.plan(f"junk-{i}"),
        "resource": lambda i: keys.resource(f"junk-{i}", writers["resource"]),
    }
    listener = session("sensor")
    heard: list[int] = []

    def on_plan(sample: Any) -> None:
        if str(sample.key_expr).rsplit("/", 1)[-1].startswith("junk-"):
            heard.append(len(sample.payload.to_bytes()))

    subscriber = listener.declare_subscriber("mrta/chemlab/plan/*", on_plan)

    def flood() -> None:
        junk = os.urandom(BIG_PAYLOAD)
        try:
            for i in range(6):
                for kind, flooding in floods.items():
                    flooding.put(junk_key[kind](i), junk)
                time.sleep(0.2)
        finally:
            time.sleep(1.0)
            for flooding in floods.values():
                flooding.close()

    threading.Thread(target=flood, daemon=True).start()

    def verdict() -> None:
        with contextlib.suppress(Exception):
            subscriber.undeclare()
            listener.close()
        if BIG_PAYLOAD not in heard and not outcome.check:
            outcome.check = "no 10 MB plan reached the site's listeners (dropped at the router?)"

    outcome_hooks[id(outcome)] = verdict


def _writer(kind: str) -> str:
    """An identity the ACL lets put keys of ``kind``: a sensor where one may, else the owner."""
    from mrta.runtime.security.policy import KEY_POLICY

    put = KEY_POLICY[kind].put
    return "sensor" if "sensor" in put else put[0]


def _nan_disturbance(run: Run, _o: Outcome) -> None:
    """``mrta publish disturbance --amount nan`` as a raw message (bypassing the CLI's own check)."""
    from mrta.runtime import messages as m
    from mrta.runtime.keys import Keys

    bus = _open_bus(run)
    try:
        d = m.Disturbance(region="p2", resource="water", amount=math.nan, mode="set")
        bus.publish(Keys("chemlab").disturbance("p2", "sensor"), m.encode(m.stamp(d, "sensor")))
        time.sleep(0.5)
    finally:
        bus.close()


def _freeze_then_kill_at_completion(run: Run, outcome: Outcome) -> None:
    """Monitor and infer frozen at the first plan, then SIGKILLed with the sim at the next completion.

    They miss the completion and restart from journals that say the task is out; the
    simulator restarts from one that says it ended: only its holders know how it ended.
    """
    frozen = [run.child("monitor"), run.child("infer")]
    for proc in frozen:
        proc.send_signal(signal.SIGSTOP)

    def on_line(line: str) -> None:
        if COMPLETION_LINE.search(line):
            del line_hooks[id(outcome)]
            for proc in [*frozen, run.child("sim")]:
                with contextlib.suppress(Exception):
                    proc.kill()

    line_hooks[id(outcome)] = on_line


# Verdicts a fault settles after the run ended (the sensor's reading must be in the last state).
outcome_hooks: dict[int, Callable[[], None]] = {}
# Faults in two steps: called with every later line of `mrta run` until they remove themselves.
line_hooks: dict[int, Callable[[str], None]] = {}

FAULTS: dict[str, Fault] = {
    f.name: f
    for f in (
        Fault("sigkill-sim", "SIGKILL the simulator", _signal("sim", signal.SIGKILL)),
        Fault("sigkill-router", "SIGKILL the router (the launcher restarts it on its port)", _signal("router", 9)),
        Fault("sigstop-allocate", f"SIGSTOP the allocator {FREEZE_SECONDS:g} s, then SIGCONT", _freeze("allocate", 10)),
        Fault("sigkill-monitor", "SIGKILL the monitor", _signal("monitor", signal.SIGKILL)),
        Fault("sigkill-supervise", "SIGKILL the supervisor", _signal("supervise", signal.SIGKILL)),
        Fault("sigkill-run", "SIGKILL `mrta run` itself: no child may be left", _kill_run, ends_run=True),
        Fault("sensor-outage", "a sensor reading published while the router is down", _sensor_during_outage),
        Fault("big-payloads", "10 MB payloads on plan and resource keys around the first plan", _big_payloads),
        Fault("nan-disturbance", "a NaN disturbance on p2 water", _nan_disturbance),
        Fault(
            "freeze-kill-at-completion",
            "SIGSTOP monitor and infer, then SIGKILL them and the sim at the next completion",
            _freeze_then_kill_at_completion,
        ),
    )
}


def run_once(fault: Fault | None, world: Path = CHEMLAB, timeout: float = 45.0) -> Outcome:
    """One ``mrta run --until-verified`` with ``fault`` injected at its first plan line."""
    run = Run(world, timeout)
    outcome = Outcome(fault.name if fault else "none", None, False, False)
    injected_at = 0.0
    deadline = time.monotonic() + timeout + 30.0
    try:
        while time.monotonic() < deadline:
            try:
                line = run.next_line(timeout=1.0)
            except queue.Empty:
                if fault is not None and fault.ends_run and outcome.injected:
                    break
                continue
            if line is None:
                break
            if (step := line_hooks.get(id(outcome))) is not None:
                step(line)
            if fault is not None and not outcome.injected and PLAN_LINE.search(line):
                outcome.injected, injected_at = True, time.monotonic()
                try:
                    fault.inject(run, outcome)
                except Exception as exc:
                    outcome.check = f"injection failed: {exc}"
                if fault.ends_run:
                    break
        if fault is None or not fault.ends_run:
            try:
                outcome.exit_code = run.popen.wait(timeout=max(1.0, deadline - time.monotonic()))
            except subprocess.TimeoutExpired:
                outcome.check = outcome.check or "mrta run did not end"
            while True:  # the reader thread has the rest
                try:
                    if run.next_line(timeout=2.0) is None:
                        break
                except queue.Empty:
                    break
            outcome.recover_s = (time.monotonic() - injected_at) if outcome.injected else None
    finally:
        run.kill_all()
        line_hooks.pop(id(outcome), None)
        hook = outcome_hooks.pop(id(outcome), None)
        if hook is not None:
            hook()
    outcome.output = run.output
    _read_summary(outcome)
    return outcome


def _read_summary(outcome: Outcome) -> None:
    in_summary = in_readings = False
    for line in outcome.output:
        if line.startswith("[run] summary"):
            in_summary, in_readings = True, False
            outcome.final, outcome.completed, outcome.failsafes = {}, {}, set()
            continue
        if not in_summary:
            continue
        if line.startswith("site "):
            outcome.verified = "NOT verified" not in line and "verified" in line
        elif line.strip() == "final readings:":
            in_readings = True
        elif (fs := FAILSAFE_LINE.match(line)) is not None:
            outcome.failsafes.add(fs.group(1))
        elif in_readings and line.startswith("    "):
            region = line.split()[0]
            outcome.final[region] = {k: float(v) for k, v in READING.findall(line)}
        elif (rep := REPAIR_LINE.match(line)) is not None and rep.group(3) == "completed":
            outcome.completed[rep.group(2)] = outcome.completed.get(rep.group(2), 0) + 1
        elif line.startswith("["):
            in_readings = False


def problems(outcome: Outcome, baseline: Outcome | None, broken: set[str]) -> list[str]:
    """What is wrong with a try (empty when the run survived its fault)."""
    fault = FAULTS.get(outcome.fault)
    if fault is not None and fault.ends_run:
        return [outcome.check] if outcome.check else []
    found = [outcome.check] if outcome.check else []
    if not outcome.injected:
        found.append("the fault was never injected (no plan line)")
    if not outcome.verified:
        found.append(f"run not verified (exit {outcome.exit_code})")
    if baseline is not None and outcome.final != baseline.final:
        found.append(f"final readings {outcome.final} differ from a fault-free run's {baseline.final}")
    if outcome.lost(broken, baseline):
        found.append(f"{outcome.lost(broken, baseline)} region(s) neither repaired nor sent to the fail-safe")
    if outcome.duplicated():
        found.append(f"{outcome.duplicated()} repair(s) done twice: {outcome.completed}")
    return found


def broken_regions(world: Path = CHEMLAB) -> set[str]:
    from mrta.core.loader import load_world

    w = load_world(world)
    return {r.id for r in w.regions if r.thresholds and w.region(r.id).violations(r.resources)}


@dataclass
class Row:
    fault: str
    tries: int = 0
    verified: int = 0
    lost: int = 0
    duplicated: int = 0
    recover: list[float] = field(default_factory=list)
    failures: list[str] = field(default_factory=list)

    def text(self) -> str:
        rec = f"{sorted(self.recover)[len(self.recover) // 2]:.1f}" if self.recover else "-"
        return f"{self.fault:<18}{self.tries:>6}{self.verified:>10}{self.lost:>12}{self.duplicated:>12}{rec:>12}"


HEADER = f"{'fault':<18}{'tries':>6}{'verified':>10}{'tasks lost':>12}{'duplicated':>12}{'recover s':>12}"


def bench(
    repeat: int = 1,
    only: list[str] | None = None,
    world: Path = CHEMLAB,
    progress: Callable[[Row], None] | None = None,
) -> list[Row]:
    """Every fault (or ``only`` those), ``repeat`` tries each, against one fault-free baseline."""
    broken = broken_regions(world)
    baseline = run_once(None, world)
    if not baseline.verified:
        raise RuntimeError("the fault-free run did not verify:\n" + baseline.tail())
    rows = []
    for name in only or list(FAULTS):
        fault = FAULTS[name]
        row = Row(name)
        for _ in range(repeat):
            outcome = run_once(fault, world)
            found = problems(outcome, baseline, broken)
            row.tries += 1
            ok = not found
            row.verified += int(ok if fault.ends_run else outcome.verified)
            row.lost += 0 if fault.ends_run else outcome.lost(broken, baseline)
            row.duplicated += 0 if fault.ends_run else outcome.duplicated()
            if outcome.recover_s is not None and ok:
                row.recover.append(outcome.recover_s)
            row.failures.extend(found)
        rows.append(row)
        if progress is not None:
            progress(row)
    return rows


def main(args: Any, doc: dict[str, Any]) -> int:
    """``mrta bench faults``: one line per fault; exit 1 when a fault was not survived."""
    from mrta.core.errors import InputError
    from mrta.core.loader import resolve_world_path
    from mrta.runtime.cli.common import print_json

    only = [f.strip() for f in args.only.split(",") if f.strip()] or None
    unknown = [f for f in only or [] if f not in FAULTS]
    if unknown:
        raise InputError(f"unknown fault {', '.join(unknown)}; faults: {', '.join(FAULTS)}")
    world = resolve_world_path(args.world).parent
    # The harness's own session sees the router faults it injects; that is no news.
    logging.getLogger("mrta.bus").setLevel(logging.ERROR)
    if not args.json:
        print(
            f"fault injection at the first plan of `mrta run {args.world} --until-verified`, {args.repeat} tries each"
        )
        print(HEADER, flush=True)
    rows = bench(
        repeat=args.repeat,
        only=only,
        world=world,
        progress=None if args.json else lambda r: print(r.text(), flush=True),
    )
    failures = [f"{r.fault}: {f}" for r in rows for f in r.failures]
    if args.json:
        doc["faults"] = [
            {
                "fault": r.fault,
                "tries": r.tries,
                "verified": r.verified,
                "tasks_lost": r.lost,
                "tasks_duplicated": r.duplicated,
                "recover_s": r.recover,
                "failures": r.failures,
            }
            for r in rows
        ]
        print_json(doc)
    else:
        print("('verified' of sigkill-run: tries that left no child process running)")
        for f in failures:
            print(f"  {f}")
    return 1 if failures else 0
