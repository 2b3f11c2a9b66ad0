"""``mrta run WORLD``: the built-in launch file, its own router, and a watcher on the bus.

The watcher is a client session of its own that follows the verification state, tasks,
plans and progress, so that ``--until-verified`` can stop everything once the
environment LTL holds for ``n_s`` suffix cycles and print what it took. With
``--record run.mcap`` a ``Recorder`` on the same session writes every message of the
site from the moment the router is up until shutdown, for ``mrta report`` and Foxglove;
with ``--foxglove HOST:PORT`` a ``LiveView`` serves the running site to Foxglove. Both
also get the processes' log lines (``LogTee``).
"""

from __future__ import annotations

import queue
import signal
import sys
import tempfile
import time
from collections.abc import Collection
from dataclasses import dataclass, field
from pathlib import Path
from typing import IO, Any

from mrta.core.world import World
from mrta.runtime import messages as m
from mrta.runtime.bus.base import Sample
from mrta.runtime.keys import Keys
from mrta.runtime.launcher import Launcher
from mrta.runtime.launchfile import LaunchFile, write_json
from mrta.runtime.security.senders import Gate

PROGRESS_PERIOD = 5.0  # wall seconds between progress lines
STUCK_GRACE = 3.0  # wall seconds the fail-safe state must hold before --until-verified gives up
DISPUTE_GRACE = 3.0  # wall seconds a "verified" may disagree with the readings heard before it is refused


@dataclass
class Repair:
    task_id: str
    region: str
    formula: str
    robots: list[str] = field(default_factory=list)
    revisions: int = 0
    status: str = "inferred"
    delivered: dict[str, float] = field(default_factory=dict)
    removed: dict[str, float] = field(default_factory=dict)
    sim_time: float = 0.0
    wall: float = 0.0
    gap: float = 0.0  # of the latest plan: above 0 it was answered at the allocator's deadline, not proven
    first_gap: float = 0.0  # of the first plan (a revision "optimum proven" may have followed it)


class RunWatcher:
    """Follows one site's bus and keeps what a run summary needs.

    The verdict is earned, not taken on trust: a ``VerificationState`` counts only from
    the key of one of ``monitors`` (the launch file's monitor ids; the ACL lets nobody
    else put there), and "verified" only while no region breaks its thresholds in the
    readings this watcher heard itself (the world's initial amounts, then every reading,
    ordered as the monitor orders them).
    """

    def __init__(self, world: World, bus: Any, monitors: Collection[str] = ("monitor",)) -> None:
        self.world = world
        self.keys = Keys(world.site.name)
        self.bus = bus
        self.decoder = m.Decoder()
        self.gate = Gate(self.decoder, "run")
        self.monitors = frozenset(monitors)
        self.heard: dict[str, dict[str, float]] = world.initial_state()
        self._latest: dict[tuple[str, str], m.ResourceReading] = {}
        self.inbox: queue.Queue[Sample] = queue.Queue()
        self.started = time.monotonic()
        self.repairs: dict[str, Repair] = {}
        self.completions: dict[str, int] = {}
        self.state: m.VerificationState | None = None
        self.state_sample: Sample | None = None  # as heard, for the recorder
        self.verified_at: float | None = None
        self.failsafes: list[m.FailSafe] = []
        self.stuck_reports: list[str] = []  # what the supervisor's health says is stuck
        self.degraded: dict[str, str] = {}  # process -> why it works on with less (its heartbeat)
        k = self.keys
        for key in (
            k.verification(),
            k.task(),
            k.plan(),
            k.progress(),
            k.failsafe(),
            k.health(),
            k.resource(),
            k.heartbeat(),
        ):
            bus.subscribe(key, self.inbox.put)

    def pump(self, timeout: float = 0.1) -> None:
        try:
            sample = self.inbox.get(timeout=timeout)
        except queue.Empty:
            return
        while True:
            self._handle(sample)
            try:
                sample = self.inbox.get_nowait()
            except queue.Empty:
                return

    def _handle(self, sample: Sample) -> None:
        msg = self.decoder.decode(sample.payload, sample.key)
        now = time.monotonic() - self.started
        if isinstance(msg, m.ResourceReading):
            self._reading(msg, sample.key)
        elif isinstance(msg, m.VerificationState):
            by = self.keys.last_chunk(sample.key)
            if by not in self.monitors:
                self.gate.refuse("verification", sample.key, by, "not-monitor", f"{by!r} is not this run's monitor")
                return
            self.state, self.state_sample = msg, sample
            if msg.verified and self.verified_at is None:
                self.verified_at = now
            elif not msg.verified:
                self.verified_at = None
        elif isinstance(msg, m.VerifiedTask):
            self.repairs.setdefault(msg.id, Repair(msg.id, msg.region, msg.formula, wall=now))
        elif isinstance(msg, m.AllocationPlan):
            r = self.repairs.setdefault(msg.task_id, Repair(msg.task_id, msg.region, msg.formula, wall=now))
            r.robots = sorted(set(r.robots) | set(msg.robots))
            r.revisions = max(r.revisions, msg.revision)
            r.status = "allocated"
            if msg.revision >= r.revisions:
                r.gap = msg.gap
            if msg.revision == 0:
                r.first_gap = msg.gap
        elif isinstance(msg, m.ExecutionProgress) and msg.status in {"completed", "aborted"}:
            for reading in msg.readings:  # what the repair changed, as the monitor takes it
                self._reading(reading, "")
            self.completions[msg.task_id] = self.completions.get(msg.task_id, 0) + 1
            r = self.repairs.setdefault(msg.task_id, Repair(msg.task_id, msg.region, "", wall=now))
            r.robots = sorted(set(r.robots) | set(msg.robots))  # a plan not heard: its end names them
            r.status, r.delivered, r.removed, r.sim_time, r.wall = (
                msg.status,
                msg.delivered,
                msg.removed,
                msg.sim_time,
                now,
            )
        elif isinstance(msg, m.FailSafe):
            self.failsafes.append(msg)
        elif isinstance(msg, m.Health):
            self.stuck_reports = list(msg.stuck)
        elif isinstance(msg, m.Heartbeat):
            if msg.degraded:
                self.degraded[msg.process] = msg.degraded
            else:
                self.degraded.pop(msg.process, None)

    def _reading(self, r: m.ResourceReading, key: str) -> None:
        if key:
            admitted = self.gate.by_key(r, key)  # the sender from the key, time from our clock
            if admitted is None:
                return
            r = admitted
        held = self.heard.get(r.region)
        cell = (r.region, r.resource)
        if held is not None and m.newer(r, self._latest.get(cell)):
            self._latest[cell] = r
            held[r.resource] = r.amount

    def disagreement(self) -> list[str]:
        """Watched regions that break their thresholds in the readings heard here: "p1: water 0 (at least 8)"."""
        found = []
        watched = self.world.proposition_of_region  # the regions the environment LTL speaks of
        for region in self.world.regions:
            if region.id not in watched:
                continue
            held = self.heard.get(region.id, {})
            broken = region.violations(held)
            if broken:
                cells = [
                    f"{res} {held.get(res, 0.0):g} ({'at least' if region.thresholds[res] > 0 else 'at most'} "
                    f"{abs(region.thresholds[res]):g})"
                    for res in sorted(broken)
                ]
                found.append(f"{region.id}: {', '.join(cells)}")
        return found

    @property
    def claimed(self) -> bool:
        """Does the monitor say verified (whatever the readings heard here say)?"""
        return self.state is not None and self.state.verified

    @property
    def verified(self) -> bool:
        """The monitor says verified, and the readings heard here agree."""
        return self.claimed and not self.disagreement()

    def stuck(self) -> list[str]:
        """The broken regions, when every one is in the fail-safe and no task runs: nothing can change any more."""
        if self.state is None or self.state.verified:
            return []
        broken = sorted(set(self.state.violated) | set(self.state.pending))
        failed = {f.region for f in self.failsafes}
        running = any(r.status in {"inferred", "allocated"} for r in self.repairs.values())
        return broken if broken and set(broken) <= failed and not running else []

    def broken(self) -> list[str]:
        if self.state is None:
            return ["no verification state received"]
        # Only regions that break their thresholds now (a pending one may already be fine),
        # in the site's units: "p1: water 3 L short".
        lines = []
        for r in sorted(set(self.state.violated) | set(self.state.pending)):
            gaps = self.world.region(r).violations(self.state.readings.get(r, {}))
            if gaps:
                lines.append(f"{r}: " + ", ".join(self._gap(res, gap) for res, gap in sorted(gaps.items())))
        return lines

    def _gap(self, resource: str, gap: float) -> str:
        known = self.world.resource_by_name.get(resource)
        unit = f" {known.unit}" if known and known.unit else ""
        return f"{resource} {abs(gap):g}{unit} {'short' if gap > 0 else 'over'}"

    def progress(self) -> str:
        """One line on how far the run is: repairs done and running, what is still broken."""
        counts: dict[str, int] = {}
        for r in self.repairs.values():
            counts[r.status] = counts.get(r.status, 0) + 1
        running = counts.get("inferred", 0) + counts.get("allocated", 0)
        if self.verified:
            state = "verified"
        elif self.claimed:
            state = f"the monitor says verified, the readings heard do not: {'; '.join(self.disagreement())}"
        elif self.state is None:
            state = "waiting for the monitor"
        else:
            broken = sorted(set(self.state.violated) | set(self.state.pending))
            state = f"broken: {', '.join(broken)}" if broken else "checking"
        if self.stuck_reports:
            state += f"  |  STUCK: {'; '.join(self.stuck_reports)}"
        if self.degraded:
            state += f"  |  DEGRADED: {'; '.join(f'{p}: {why}' for p, why in sorted(self.degraded.items()))}"
        return (
            f"[run] {time.monotonic() - self.started:5.1f} s  repairs done {counts.get('completed', 0)}, "
            f"running {running}, failed {counts.get('aborted', 0) + len(self.failsafes)}  |  {state}"
        )

    def catch_up(self, timeout: float = 1.0) -> int:
        """Count every completion before the summary: what is queued, then what the holders answer.

        The readings that verify can arrive before the completion they belong to (another
        key): the tasks heard of but not seen to end are asked for on ``holding/*``
        (allocator, simulator; ``runtime/processes/reconcile.py``). The completions added.
        """
        from mrta.runtime.processes.reconcile import ask

        self.pump(0.0)
        open_ = {r.task_id: r.region for r in self.repairs.values() if r.status in {"inferred", "allocated"}}
        if not open_:
            return 0
        found = ask(self.bus, self.keys, self.decoder, open_.values(), timeout=timeout)
        added = 0
        for task_id, end in found.ended.items():
            if task_id in open_ and task_id not in self.completions:
                self._handle(Sample(self.keys.progress(end.region), m.encode(end)))
                added += 1
        return added

    def summary(self) -> str:
        elapsed = time.monotonic() - self.started
        done = [r for r in self.repairs.values() if r.status == "completed"]
        robots = sorted({rid for r in done for rid in r.robots})
        n_s = self.state.suffix_cycles if self.state else self.world.environment.suffix_cycles
        lines = [
            f"site {self.world.site.name}: "
            + (f"environment LTL verified for {n_s} suffix cycles" if self.verified else "NOT verified")
            + (
                f" (the monitor said so, the readings heard do not: {'; '.join(self.disagreement())})"
                if self.claimed and not self.verified
                else ""
            ),
            f"  {len(done)} repair(s), {len(robots)} robot(s) used: {', '.join(robots) or '-'}",
            f"  wall time {elapsed:.1f} s" + (f", simulated time {max((r.sim_time for r in done), default=0):.1f} s"),
        ]
        for r in sorted(self.repairs.values(), key=lambda r: r.wall):
            moved = ", ".join(
                [f"+{a:g} {k}" for k, a in r.delivered.items()] + [f"-{a:g} {k}" for k, a in r.removed.items()]
            )
            realloc = f", {r.revisions} reallocation(s)" if r.revisions else ""
            if r.gap > 0:
                realloc += f", plan not proven optimal within the allocator's deadline: gap {r.gap:.2%}"
            elif r.first_gap > 0:
                realloc += f", first plan at gap {r.first_gap:.2%}, then proven"
            lines.append(
                f"  {r.task_id:<14} {r.region:<4} {r.status:<9} {r.formula:<28} robots {','.join(r.robots) or '-'}"
                f"{realloc}  {moved}  (t={r.sim_time:.1f} sim s)"
            )
        if self.state is not None:
            lines.append("  final readings:")
            for region in self.world.regions:
                held = self.state.readings.get(region.id, {})
                # A region with requirements: those; a supply or an acceptor: what it holds
                # (so a run that lost cargo or drained a supplier twice shows it here too).
                names = list(region.thresholds) or sorted(held)
                if not names:
                    continue
                cells = ", ".join(f"{res}={held.get(res, 0.0):g}" for res in names)
                lines.append(f"    {region.id:<4} {region.name:<34} {cells}")
        for f in {f.region: f for f in self.failsafes}.values():  # the latest per region
            lines.append(f"  fail-safe at {f.region}: {f.message}")
        return "\n".join(lines)


def run(
    world: World,
    launch: LaunchFile,
    *,
    until_verified: bool,
    timeout: float | None,
    out: IO[str] | None = None,
    record: str | Path | None = None,
    foxglove: tuple[str, int] | None = None,
    on_summary: Any = None,
) -> int:
    """Start the launch file's site and (optionally) stop once verified; the exit code."""
    from mrta.runtime.bus.zenoh_bus import ZenohBus
    from mrta.runtime.foxglove.feed import LogTee
    from mrta.runtime.recording.recorder import Recorder

    tee = LogTee(out if out is not None else sys.stdout)
    out = tee  # type: ignore[assignment]  # a text stream: the launcher only writes and flushes
    live = None
    if foxglove is not None:
        from mrta.runtime.foxglove.server import LiveView

        live = LiveView(world.site.name, world, *foxglove)  # binds first: a busy port fails before any launch
        tee.attach(live.log_line)
    # A signal only appends (Event.set takes a lock a second signal inside the handler would deadlock on).
    asked: list[int] = []
    previous = {sig: signal.signal(sig, lambda s, _f: asked.append(s)) for sig in (signal.SIGINT, signal.SIGTERM)}
    with tempfile.TemporaryDirectory(prefix="mrta-run-") as tmp:
        path = write_json(launch, Path(tmp) / "launch.json")
        launcher = Launcher(launch, path, out=out)
        bus = None
        recorder: Recorder | None = None
        watcher: RunWatcher | None = None
        code = 0
        deadline = time.monotonic() + timeout if timeout else None
        try:
            launcher.start()
            # The watcher is an identity of its own (``run``, read-only) on the run's router.
            bus = ZenohBus.open([launcher.connect], timeout=15.0, config_file=launcher.credentials_file("run"))
            if record is not None:
                recorder = Recorder(bus, world.site.name, record, world=world)
                recorder.seed()
                tee.attach(recorder.writer.log_line)
            if live is not None:
                live.attach(bus)
                live.attach_sensor([launcher.connect], launcher.credentials_file("sensor"))  # client publish
                launcher.group.say(f"[run] Foxglove live view on {live.url} (layout: docs/foxglove-layout.json)")
            monitors = [p.id for p in launch.process if p.kind == "monitor"] or ["monitor"]
            watcher = RunWatcher(world, bus, monitors)
            claimed_since: float | None = None
            next_progress = time.monotonic() + PROGRESS_PERIOD
            stuck_since: float | None = None
            while not asked:
                watcher.pump(0.1)
                if time.monotonic() >= next_progress:
                    # Progress on long runs, between the processes' own log lines.
                    launcher.group.say(watcher.progress())
                    next_progress += PROGRESS_PERIOD
                step = launcher.step()
                if step is not None:
                    code = step or 1  # the site ending on its own before verification is a failure
                    launcher.group.say(f"[run] the launch ended before verification (exit {step})")
                    break
                if until_verified and watcher.verified:
                    code = 0
                    break
                # "Verified" while the readings heard here break a threshold: give the readings
                # in flight a moment (other keys, other order), then say which region and why.
                disputed = until_verified and watcher.claimed and not watcher.verified
                claimed_since = (claimed_since or time.monotonic()) if disputed else None
                if claimed_since is not None and time.monotonic() - claimed_since >= DISPUTE_GRACE:
                    launcher.group.say(
                        "[run] the monitor says verified, but the readings heard break thresholds: "
                        f"{'; '.join(watcher.disagreement())}"
                    )
                    code = 1
                    break
                if launcher.group.out_closed:
                    code = 141  # nobody reads our output any more (`| head`): stop, as if by SIGPIPE
                    break
                # Every broken region in the fail-safe and no task running: waiting cannot verify.
                stuck = watcher.stuck() if until_verified else []
                stuck_since = (stuck_since or time.monotonic()) if stuck else None
                if stuck_since is not None and time.monotonic() - stuck_since >= STUCK_GRACE:
                    launcher.group.say(
                        f"[run] nothing can change any more: {', '.join(stuck)} in the fail-safe, no task running"
                    )
                    code = 1
                    break
                if deadline is not None and time.monotonic() > deadline:
                    launcher.group.say(
                        f"[run] timed out after {timeout:g} s; still broken: "
                        f"{'; '.join(watcher.broken()) or 'nothing (not yet verified)'}"
                    )
                    code = 1
                    break
            watcher.catch_up()  # no completion missed: heard late, or only the holders have it
            launcher.group.say("[run] summary\n" + watcher.summary())
            if on_summary is not None:
                on_summary(watcher, code)  # `mrta run --json` (mrta.runtime.run_json)
        finally:
            if recorder is not None:
                if watcher is not None and watcher.state_sample is not None:
                    recorder.make_sure(watcher.state_sample.key, watcher.state_sample.payload)
                recorder.close()
                launcher.group.say(f"[run] recorded {recorder.count} messages in {record}")
            if live is not None:
                live.close()
            if bus is not None:
                bus.close()
            launcher.stop()
            for sig, handler in previous.items():
                signal.signal(sig, handler)
    return code
