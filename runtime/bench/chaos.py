"""A chaos soak: ``mrta bench chaos --minutes M [--seed S]``.

One long ``mrta run examples/chemlab`` (its own router, supervisor and processes, a
persistent state folder) under constant trouble, with its invariants checked all the time:

* **disturbances** every ``DISTURB_EVERY`` seconds: each watched region (one with
  thresholds) is broken a little with probability ``BREAK_CHANCE``, and the supplies are
  topped up (the water reservoir, the wastewater, the reagent and instrument stocks), so
  the site always has work it can do;
* a **fault** every 10–20 s (seeded): SIGKILL or SIGSTOP (3–12 s) of one of sim, monitor,
  infer, allocate, supervise and the router; two of them at once; or a **power cut** —
  every process of the site SIGKILLed at the same instant, then ``mrta run`` started again
  on the same state folder;
* **invariants**, from a bus session of its own on the site's router:

  - every violation is repaired or sent to the fail-safe within ``REPAIR_BOUND`` seconds
    (a region's *episode* opens with its first violation and closes with a completed
    repair, a fail-safe, or a verification state that no longer lists it);
  - no repair is done twice: one task's completion always says the same (the executor never
    ran it again), and no two tasks of one region execute at once (both reporting progress
    within ``OVERLAP`` seconds, neither ended). Two tasks closing one violation id is no
    breach: a violation redelivered for a region broken again since is repaired again, by
    design (judged by the site's readings, not the id);
  - no cargo vanishes: in every progress, ``loaded = delivered + removed + lost + carried``;
  - never "verified" while a watched region breaks its thresholds: neither in the
    verification state's own readings, nor by the site's latest readings when they are
    older than ``VERIFY_LAG`` seconds at the time of the state;
  - nothing is left running at the end (``mrta run`` stopped with SIGINT).

It prints the counts; exit 1 when an invariant was broken.
"""

from __future__ import annotations

import contextlib
import logging
import queue
import random
import signal
import tempfile
import threading
import time
from collections import Counter
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from mrta.runtime.bench import faults as fb
from mrta.runtime.keys import Keys

DISTURB_EVERY = 4.0
BREAK_CHANCE = 0.3
FAULT_EVERY = (10.0, 20.0)
FREEZE = (3.0, 12.0)
REPAIR_BOUND = 90.0  # seconds; the longest episode seen under these faults was 11 s (power cuts included)
VERIFY_LAG = 5.0
OVERLAP = 20.0  # seconds: a task with progress this recent and no end is executing
TARGETS = ("sim", "monitor", "infer", "allocate", "supervise", "router")
# How each fault kind is drawn: (kind, weight).
KINDS = (("sigkill", 0.35), ("sigstop", 0.25), ("two", 0.25), ("power-cut", 0.15))
# Stocks topped up every round (chemlab's suppliers and acceptors), so repairs stay feasible.
TOP_UP = {("p7", "water"): 30.0, ("p6", "wastewater"): 40.0, ("p6", "water"): 0.0, ("p2", "reagent"): 60.0}
EPSILON = 1e-6


@dataclass
class Counts:
    """What a soak did and saw; the lists are the invariants broken (empty: held)."""

    minutes: float
    seed: int
    disturbances: int = 0
    faults: Counter[str] = field(default_factory=Counter)
    skipped: int = 0  # faults whose target was not running at that instant (being restarted)
    violations: int = 0  # episodes opened
    repaired: int = 0
    failsafes: int = 0
    resolved: int = 0  # episodes the site closed otherwise (a later reading, a completion for the region)
    completions: int = 0
    longest: float = 0.0  # seconds, the longest episode closed
    unrepaired: list[str] = field(default_factory=list)
    twice: list[str] = field(default_factory=list)
    cargo: list[str] = field(default_factory=list)
    false_verified: list[str] = field(default_factory=list)
    left_running: list[str] = field(default_factory=list)
    run_ended: list[str] = field(default_factory=list)  # `mrta run` ended on its own

    def broken(self) -> list[str]:
        named = {
            "violation neither repaired nor sent to the fail-safe in time": self.unrepaired,
            "repair done twice": self.twice,
            "cargo vanished": self.cargo,
            "verified while a region broke its thresholds": self.false_verified,
            "left running at the end": self.left_running,
            "mrta run ended on its own": self.run_ended,
        }
        return [f"{what}: {item}" for what, items in named.items() for item in items]

    def text(self) -> str:
        faults = ", ".join(f"{k} {n}" for k, n in sorted(self.faults.items())) or "none"
        held = "every invariant held" if not self.broken() else f"{len(self.broken())} invariant breach(es)"
        return "\n".join(
            [
                f"chaos soak: {self.minutes:g} min, seed {self.seed}",
                f"  faults {sum(self.faults.values())} ({faults}); {self.skipped} skipped (target restarting)",
                f"  disturbances {self.disturbances}",
                f"  violations {self.violations}: repaired {self.repaired}, fail-safe {self.failsafes}, "
                f"resolved otherwise {self.resolved}; longest {self.longest:.0f} s (bound {REPAIR_BOUND:g} s)",
                f"  completed tasks {self.completions}",
                f"  invariants: {held}",
                *(f"    {b}" for b in self.broken()),
            ]
        )

    def doc(self) -> dict[str, Any]:
        return {
            "minutes": self.minutes,
            "seed": self.seed,
            "disturbances": self.disturbances,
            "faults": dict(self.faults),
            "skipped": self.skipped,
            "violations": self.violations,
            "repaired": self.repaired,
            "failsafes": self.failsafes,
            "resolved": self.resolved,
            "completions": self.completions,
            "longest_s": self.longest,
            "broken": self.broken(),
        }


class Checker:
    """The invariants over what the site says on the bus (fed on the soak's own thread)."""

    def __init__(self, world: Any, counts: Counts) -> None:
        from mrta.runtime import messages as m

        self.m = m
        self.world = world
        self.counts = counts
        self.watched = [r.id for r in world.regions if r.thresholds]
        self.decoder = m.Decoder()
        self.open: dict[str, tuple[float, str]] = {}  # region -> (since, violation id)
        self.flagged: set[tuple[str, float]] = set()
        self.ends: dict[str, tuple[float, dict[str, float], dict[str, float]]] = {}
        self.active: dict[str, dict[str, float]] = {}  # region -> task id -> when its progress was last heard
        self.overlaps: set[tuple[str, str]] = set()
        self.readings: dict[tuple[str, str], tuple[float, float]] = {}  # cell -> (amount, sent)

    def take(self, payload: bytes, key: str, now: float) -> None:
        m = self.m
        msg = self.decoder.decode(payload, key)
        if isinstance(msg, m.ResourceReading):
            held = self.readings.get((msg.region, msg.resource))
            if held is None or msg.sent >= held[1]:
                self.readings[(msg.region, msg.resource)] = (msg.amount, msg.sent)
        elif isinstance(msg, m.Violation) and msg.region in self.watched and msg.region not in self.open:
            self.open[msg.region] = (now, msg.id)
            self.counts.violations += 1
        elif isinstance(msg, m.ExecutionProgress):
            self._progress(msg, now)
        elif isinstance(msg, m.FailSafe):
            if self._close(msg.region, now):
                self.counts.failsafes += 1
        elif isinstance(msg, m.VerificationState):
            self._verification(msg, now)

    def _progress(self, p: Any, now: float) -> None:
        for resource in {*p.loaded, *p.delivered, *p.removed, *p.lost, *p.carried}:
            loaded = p.loaded.get(resource, 0.0)
            out = sum(d.get(resource, 0.0) for d in (p.delivered, p.removed, p.lost, p.carried))
            if abs(loaded - out) > EPSILON * (1.0 + abs(loaded)) and len(self.counts.cargo) < 20:
                self.counts.cargo.append(f"{p.task_id} {p.status}: {resource} loaded {loaded:g} but accounted {out:g}")
        running = self.active.setdefault(p.region, {})
        if p.status in {"started", "visited"} and p.task_id not in self.ends:
            for other, at in running.items():
                pair = (min(other, p.task_id), max(other, p.task_id))
                if other != p.task_id and now - at <= OVERLAP and pair not in self.overlaps:
                    self.overlaps.add(pair)
                    self.counts.twice.append(f"{p.region}: tasks {pair[0]} and {pair[1]} executing at once")
            running[p.task_id] = now
        if p.status not in {"completed", "aborted"}:
            return
        running.pop(p.task_id, None)
        if p.status != "completed":
            return
        said = (p.sim_time, dict(p.delivered), dict(p.removed))
        first = self.ends.setdefault(p.task_id, said)
        if first is said:
            self.counts.completions += 1
        elif first != said:
            self.counts.twice.append(f"task {p.task_id} completed twice: {first} then {said}")
        if self._close(p.region, now):
            self.counts.repaired += 1

    def _verification(self, s: Any, now: float) -> None:
        for region in [r for r in self.open if r not in s.violated and r not in s.pending]:
            if self._close(region, now):
                self.counts.resolved += 1
        if not s.verified:
            return
        for region in self.watched:
            own = self.world.region(region).violations(s.readings.get(region, {}))
            cells = {res: v for (reg, res), v in self.readings.items() if reg == region}
            latest = max((sent for _, sent in cells.values()), default=0.0)
            amounts = {**self.world.initial_state().get(region, {}), **{res: a for res, (a, _) in cells.items()}}
            stale_broken = cells and latest < s.sent - VERIFY_LAG and self.world.region(region).violations(amounts)
            if (own or stale_broken) and len(self.counts.false_verified) < 20:
                what = own or self.world.region(region).violations(amounts)
                self.counts.false_verified.append(f"verified while {region} is {what}")

    def _close(self, region: str, now: float) -> bool:
        held = self.open.pop(region, None)
        if held is None:
            return False
        self.counts.longest = max(self.counts.longest, now - held[0])
        return True

    def check_bounds(self, now: float) -> None:
        for region, (since, vid) in self.open.items():
            if now - since > REPAIR_BOUND and (region, since) not in self.flagged:
                self.flagged.add((region, since))
                self.counts.unrepaired.append(f"{region} ({vid}) open for {now - since:.0f} s")


class Site:
    """One life of ``mrta run`` (until a power cut) and the soak's bus session on its router."""

    def __init__(self, world_dir: Path, state_dir: str, seconds: float, checker: Checker) -> None:
        self.run = fb.Run(world_dir, seconds + 120.0, until_verified=False, state_dir=state_dir)
        self.checker = checker
        self.inbox: queue.Queue[tuple[str, bytes]] = queue.Queue()
        self.bus: Any = None
        self.ended: int | None = None

    def pump_lines(self) -> None:
        while True:
            try:
                line = self.run.next_line(timeout=0.0)
            except queue.Empty:
                return
            if line is None:
                self.ended = self.run.popen.wait()
                return
            if len(self.run.output) > 5000:
                del self.run.output[:1000]

    def connect(self, timeout: float = 60.0) -> None:
        deadline = time.monotonic() + timeout
        while not (self.run.endpoint and self.run.credentials):
            if time.monotonic() > deadline or self.ended is not None:
                raise RuntimeError("mrta run did not come up:\n" + "\n".join(self.run.output[-30:]))
            self.pump_lines()
            time.sleep(0.05)
        self.bus = fb._open_bus(self.run)
        keys = Keys(self.checker.world.site.name)
        for key in (keys.resource(), keys.violation(), keys.task(), keys.progress(), keys.failsafe()):
            self.bus.subscribe(key, self._heard)
        self.bus.subscribe(keys.verification(), self._heard)

    def _heard(self, sample: Any) -> None:
        self.inbox.put((sample.key, sample.payload))  # on the bus thread: nothing else

    def drain(self, now: float) -> None:
        while True:
            try:
                key, payload = self.inbox.get_nowait()
            except queue.Empty:
                return
            self.checker.take(payload, key, now)

    def disturb(self, rng: random.Random, counts: Counts) -> None:
        from mrta.runtime import messages as m

        if self.bus is None:
            return
        world = self.checker.world
        keys = Keys(world.site.name)
        sends: list[tuple[str, str, float]] = [(r, res, a) for (r, res), a in TOP_UP.items()]
        for region in self.checker.watched:
            if rng.random() >= BREAK_CHANCE:
                continue
            resource, threshold = rng.choice(sorted(world.region(region).thresholds.items()))
            step = rng.uniform(1.0, 3.0)
            # > 0 "at least": a little short of it; < 0 "at most |x|": a little above it.
            amount = max(0.0, threshold - step) if threshold > 0 else abs(threshold) + step
            sends.append((region, resource, round(amount, 2)))
        # The soak speaks as the sensor (its credentials): the key names the sender, and the
        # payload must agree with it or the executor refuses the disturbance.
        for region, resource, amount in sends:
            d = m.Disturbance(region=region, resource=resource, amount=amount, mode="set")
            with contextlib.suppress(Exception):
                self.bus.publish(keys.disturbance(region, "sensor"), m.encode(m.stamp(d, "sensor")))
                counts.disturbances += 1

    def close_bus(self) -> None:
        bus, self.bus = self.bus, None
        if bus is not None:
            # Towards a router that died in the same instant a close can hang: not ours to wait for.
            threading.Thread(target=bus.close, daemon=True).start()


def draw(rng: random.Random) -> tuple[str, list[tuple[str, float]]]:
    """The next fault: its kind and its targets, each with how long it is frozen (0: killed).

    Drawn from the seed alone (never from what the site does meanwhile), so a seed always
    gives the same sequence of faults.
    """
    kind = rng.choices([k for k, _ in KINDS], [w for _, w in KINDS])[0]
    roles = [rng.choice(TARGETS)] if kind in {"sigkill", "sigstop"} else rng.sample(TARGETS, 2)
    frozen = [kind == "sigstop" or (kind == "two" and i == 1 and rng.random() < 0.5) for i in range(len(roles))]
    seconds = [rng.uniform(*FREEZE) for _ in roles]
    return kind, [(role, s if f else 0.0) for role, f, s in zip(roles, frozen, seconds, strict=True)]


def _inject(site: Site, kind: str, targets: list[tuple[str, float]], counts: Counts, frozen: list[Any]) -> None:
    for role, seconds in targets:
        try:
            proc = site.run.child(role)
        except LookupError:
            counts.skipped += 1
            continue
        with contextlib.suppress(Exception):
            if seconds:
                proc.send_signal(signal.SIGSTOP)
                frozen.append(proc)
                timer = threading.Timer(seconds, _thaw, args=(proc,))
                timer.daemon = True
                timer.start()
            else:
                proc.kill()
    counts.faults[kind] += 1


def _thaw(proc: Any) -> None:
    with contextlib.suppress(Exception):
        proc.send_signal(signal.SIGCONT)


def _power_cut(site: Site) -> list[Any]:
    """Every process of the site SIGKILLed at once; those still running after 15 s."""
    import psutil

    procs = site.run.descendants()
    with contextlib.suppress(psutil.Error):
        procs.append(psutil.Process(site.run.popen.pid))
    for proc in procs:
        with contextlib.suppress(Exception):
            proc.kill()
    site.close_bus()
    with contextlib.suppress(Exception):
        site.run.popen.wait(timeout=15)
    return fb.still_running(procs, timeout=15.0)


def _stop(site: Site, counts: Counts) -> None:
    """End the soak as a user would (SIGINT to `mrta run`); nothing may be left running."""
    procs = site.run.descendants()
    names = {p.pid: fb._name(p) for p in procs}
    for proc in procs:
        _thaw(proc)
    site.close_bus()
    with contextlib.suppress(Exception):
        site.run.popen.send_signal(signal.SIGINT)
    try:
        site.run.popen.wait(timeout=60)
    except Exception:
        counts.left_running.append("mrta run itself (no exit 60 s after SIGINT)")
    alive = fb.still_running(procs, timeout=15.0)
    counts.left_running += [f"{names.get(p.pid, p.pid)} ({fb._state(p)})" for p in alive]
    site.run.kill_all()


def soak(
    minutes: float, seed: int = 0, world_dir: Path = fb.CHEMLAB, say: Callable[[str], None] | None = None
) -> Counts:
    """A soak of ``minutes`` (faults and disturbances all along); the counts and the breaches."""
    from mrta.core.loader import load_world

    world = load_world(world_dir)
    rng = random.Random(seed)  # the faults
    disturbing = random.Random(seed + 1)  # the disturbances
    counts = Counts(minutes=minutes, seed=seed)
    checker = Checker(world, counts)
    seconds = minutes * 60.0
    state = tempfile.TemporaryDirectory(prefix="mrta-chaos-state-")
    started = time.monotonic()
    site = Site(world_dir, state.name, seconds, checker)
    frozen: list[Any] = []
    try:
        site.connect()
        next_disturb = time.monotonic() + DISTURB_EVERY
        next_fault = time.monotonic() + rng.uniform(*FAULT_EVERY)
        next_say = time.monotonic() + 30.0
        told = 0  # breaches said so far
        while (now := time.monotonic()) < started + seconds:
            site.pump_lines()
            if site.ended is not None:
                counts.run_ended.append(f"exit {site.ended}: " + " | ".join(site.run.output[-5:]))
                site = _restart(site, world_dir, state.name, started + seconds - now, checker)
                continue
            site.drain(now)
            checker.check_bounds(now)
            if now >= next_disturb:
                site.disturb(disturbing, counts)
                next_disturb += DISTURB_EVERY
            if now >= next_fault:
                kind, targets = draw(rng)
                if kind == "power-cut":
                    counts.faults[kind] += 1
                    counts.left_running += [f"{fb._name(p)} after the power cut" for p in _power_cut(site)]
                    site = _restart(site, world_dir, state.name, started + seconds - now, checker)
                else:
                    _inject(site, kind, targets, counts, frozen)
                next_fault = time.monotonic() + rng.uniform(*FAULT_EVERY)
            if say is not None and len(counts.broken()) > told:
                for breach in counts.broken()[told:]:
                    say(f"[chaos] {(now - started) / 60:4.1f} min: BREACH {breach}")
                told = len(counts.broken())
            if say is not None and now >= next_say:
                next_say += 30.0
                say(
                    f"[chaos] {(now - started) / 60:4.1f} min: faults {sum(counts.faults.values())}, "
                    f"violations {counts.violations}, repaired {counts.repaired}, fail-safe {counts.failsafes}, "
                    f"breaches {len(counts.broken())}"
                )
            time.sleep(0.05)
        # Settle: the last disturbances and faults get their bound to be repaired in.
        site.drain(time.monotonic())
    finally:
        _stop(site, counts)
        state.cleanup()
    return counts


def _restart(site: Site, world_dir: Path, state_dir: str, left: float, checker: Checker) -> Site:
    site.close_bus()
    site.run.kill_all()
    again = Site(world_dir, state_dir, max(left, 30.0), checker)
    again.connect()
    return again


def main(args: Any, doc: dict[str, Any]) -> int:
    """``mrta bench chaos``: the counts; exit 1 when an invariant was broken."""
    from mrta.core.errors import InputError
    from mrta.core.loader import resolve_world_path
    from mrta.runtime.cli.common import print_json

    if not args.minutes > 0:
        raise InputError(f"--minutes {args.minutes:g}: must be a positive number of minutes")
    world = resolve_world_path(args.world).parent
    logging.getLogger("mrta.bus").setLevel(logging.ERROR)  # our session sees the router faults we inject
    if not args.json:
        print(f"chaos soak of `mrta run {args.world}` for {args.minutes:g} min, seed {args.seed}", flush=True)
    counts = soak(args.minutes, args.seed, world, say=None if args.json else lambda s: print(s, flush=True))
    if args.json:
        doc["chaos"] = counts.doc()
        print_json(doc)
    else:
        print(counts.text())
    return 1 if counts.broken() else 0
