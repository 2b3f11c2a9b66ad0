"""The inference process: violations → verified robot tasks.

**One repair per region.** A region has at most one handling at a time (inference
running, a task out, or the fail-safe engaged); every violation for a region already
handled — a repeat, a new id from a restarted monitor, a redelivered sample — is only
noted, never inferred again. A violation for a free region is judged by the region's
state, not its id: this process follows the readings itself (``resource/*``, ordered by
(epoch, seq) per source, and the readings a completion carries), and a violation the
readings do not bear out is held ``DEFER`` seconds for a reading that does, then dropped.
The region is free again when its task completes or aborts, or, with no task out, when
the monitor stops reporting it.

**Bounded.** Regions are inferred concurrently, at most ``--workers`` at a time and one
per region, each on a daemon thread (a hung model call never holds up the process or its
exit). Each run of the loop — waiting for a worker, generation and every regeneration —
has ``--deadline`` seconds; past it the region goes to the fail-safe, no further model
call is made for that run and its late answer is ignored. The inference core (Spot, the
verifier) runs under one lock, which the model call lets go, so only the model calls
overlap; a backend without a model call (``IN_PROCESS_BACKENDS``) holds the lock
throughout, overlaps nothing, and so runs on the process thread.

An allocator that cannot serve a task (``TaskFailed``) sends it back here: the formula
is rejected with the allocator's reason as feedback and inference runs again, until
``max_retries`` is reached; a task the allocator reports ``stuck`` goes to the fail-safe.

**Recovery.** Open tasks (``task/*``), handled violations (``violation/*``) and engaged
fail-safes (``failsafe/*``) are answered on queryables, so a restarted allocator, monitor
or supervisor finds them. A restarted inference process resumes its journal
(``--state-dir``) or, without one, takes the tasks the allocator still runs (it answers
``task/*`` too) as its own.
"""

from __future__ import annotations

import argparse
import logging
import threading
import time
import uuid
from collections import deque
from dataclasses import dataclass, field
from typing import Any

import msgspec

from mrta.core.errors import InferenceError
from mrta.core.issue import describe
from mrta.core.world import World
from mrta.runtime import messages as m
from mrta.runtime.bus.base import Bus
from mrta.runtime.logbound import short
from mrta.runtime.process import Process
from mrta.runtime.processes.journal import Journal, add_state_argument, state_dir_from
from mrta.runtime.processes.reconcile import Ended, Reconciler

DEFAULT_DEADLINE = 30.0  # seconds per region and inference run, regenerations included
DEFAULT_WORKERS = 4
DEFER = 2.5  # seconds a violation the readings do not (yet) show waits for one that does
TASK_RESEND = 2.0  # seconds before a task no plan was heard for is published again (then doubling, up to 16)
IN_PROCESS_BACKENDS = {"symbolic", "replay"}  # fast, and may use Spot: they keep the core lock


class DeadlineExceeded(InferenceError):
    """The region's inference deadline passed: no further model call."""


class _Bounded:
    """The backend the inference loop sees: no call past the region's deadline, the core lock let go meanwhile."""

    def __init__(self, backend: Any, core: threading.Lock, release: bool) -> None:
        self.backend = backend
        self.core = core
        self.release = release
        self.local = threading.local()

    def __getattr__(self, name: str) -> Any:
        return getattr(self.backend, name)

    def generate(self, request: Any) -> str:
        deadline = getattr(self.local, "deadline", None)
        if deadline is not None and time.monotonic() >= deadline:
            raise DeadlineExceeded("the inference deadline passed")
        if not self.release:
            return str(self.backend.generate(request))
        self.core.release()
        try:
            return str(self.backend.generate(request))
        finally:
            self.core.acquire()


@dataclass
class Handling:
    violation: m.Violation
    task_id: str = ""
    formula: str = ""
    feedback: list[str] = field(default_factory=list)
    rejected: list[str] = field(default_factory=list)
    retries: int = 0
    failsafe: m.FailSafe | None = None
    running: bool = False
    launched: bool = False  # its run has a worker (else it waits for one)
    run: int = 0  # which inference run is current: a late answer of an abandoned one is ignored
    deadline: float = 0.0
    aliases: set[str] = field(default_factory=set)  # other violation ids for this region meanwhile
    planned: bool = False  # the allocator has published a plan for its task
    sent_at: float = 0.0  # when its task was last published
    sends: int = 0


class HandlingEntry(msgspec.Struct, kw_only=True):
    violation: m.Violation
    task: m.VerifiedTask | None = None
    formula: str = ""
    feedback: list[str] = []
    rejected: list[str] = []
    retries: int = 0
    failsafe: m.FailSafe | None = None
    aliases: list[str] = []


class InferJournal(msgspec.Struct, kw_only=True):
    handlings: list[HandlingEntry] = []
    readings: list[m.ResourceReading] = []


class InferProcess(Process):
    kind = "infer"

    def __init__(
        self,
        world: World,
        bus: Bus,
        process_id: str | None = None,
        *,
        backend: str = "symbolic",
        prompt_set: str = "auto",
        max_regenerations: int = 3,
        max_retries: int = 3,
        deadline: float = DEFAULT_DEADLINE,
        workers: int = DEFAULT_WORKERS,
        backend_config: dict[str, str] | None = None,
        state_dir: object = None,
    ) -> None:
        super().__init__(world, bus, process_id)
        from mrta.core.inference import Inference, MemoryTaskLibrary

        # The task library lives as long as the process: a repeated issue costs no model call.
        self.inference = Inference(
            world,
            backend=backend,
            prompt_set=prompt_set,
            max_regenerations=max_regenerations,
            library=MemoryTaskLibrary(),
            backend_config=backend_config or None,
        )
        self._core = threading.Lock()
        self._bounded = _Bounded(self.inference.backend, self._core, release=backend not in IN_PROCESS_BACKENDS)
        self.inference.backend = self._bounded  # type: ignore[assignment]
        self.max_retries = max_retries
        self.deadline = deadline
        self.workers = max(1, workers)
        self.journal = Journal(state_dir, self.keys.site, self.id)  # type: ignore[arg-type]
        self.handling: dict[str, Handling] = {}
        self.tasks: dict[str, Handling] = {}
        self.readings: dict[str, dict[str, float]] = world.initial_state()
        self.latest: dict[tuple[str, str], m.ResourceReading] = {}
        self.deferred: dict[str, tuple[m.Violation, float]] = {}
        self.waiting: deque[str] = deque()  # regions waiting for a worker
        self.dropped_violations = 0
        self._tasks_open: dict[str, m.VerifiedTask] = {}
        self._answers: dict[str, list[tuple[str, bytes]]] = {"task": [], "violation": [], "failsafe": []}
        self._answers_lock = threading.Lock()
        # A task is out only while the allocator or the simulator holds it (reconcile.py).
        self.reconciler = Reconciler(self, self._under_way, self._adopt_end, self._unheld)

    def on_setup(self) -> None:
        k = self.keys
        self.listen(k.violation(), {m.Violation: self.on_violation})
        self.listen(k.progress(), {m.ExecutionProgress: self.on_progress})
        self.listen(k.task_failed(), {m.TaskFailed: self.on_task_failed})
        self.listen(k.verification(), {m.VerificationState: self.on_verification})
        self.listen(k.resource(), {m.ResourceReading: self.on_reading})
        self.listen(k.plan(), {m.AllocationPlan: self.on_plan})
        self.listen(k.heartbeat(), {m.Heartbeat: self.reconciler.watch.on_heartbeat})
        self._resume()
        self.declare(self.bus.queryable(k.task(), lambda _s: self._answer("task")))
        self.declare(self.bus.queryable(k.violation(), lambda _s: self._answer("violation")))
        self.declare(self.bus.queryable(k.failsafe(), lambda _s: self._answer("failsafe")))

    # --- answers for the queryables (read on the bus thread) ---------------------------------
    def _answer(self, what: str) -> list[tuple[str, bytes]]:
        with self._answers_lock:
            return list(self._answers[what])

    def _changed(self) -> None:
        """Handling changed: refresh what the queryables answer, and journal it soon."""
        k = self.keys
        tasks = [(k.task(t.region), m.encode(t)) for t in self._tasks_open.values()]
        violations = [(k.violation(r), m.encode(h.violation)) for r, h in self.handling.items()]
        failsafes = [(k.failsafe(r), m.encode(h.failsafe)) for r, h in self.handling.items() if h.failsafe]
        with self._answers_lock:
            self._answers = {"task": tasks, "violation": violations, "failsafe": failsafes}
        self.journal.touch()

    # --- a new life ----------------------------------------------------------------------------
    def _resume(self) -> None:
        saved = self.journal.load(InferJournal)
        if saved is not None:
            for r in saved.readings:
                self.on_reading(r, "")
            for e in saved.handlings:
                h = Handling(
                    violation=e.violation,
                    formula=e.formula,
                    feedback=list(e.feedback),
                    rejected=list(e.rejected),
                    retries=e.retries,
                    failsafe=e.failsafe,
                    aliases=set(e.aliases),
                )
                self.handling[e.violation.region] = h
                if e.task is not None:
                    self._hold(h, e.task)
                elif e.failsafe is None:
                    self._start(h)  # it was being inferred when the last life ended
            source = "journal"
        else:
            # The allocator answers the tasks it still runs: they are ours.
            for sample in self.bus.query(self.keys.task(), timeout=1.0):
                t = self.decoder.decode(sample.payload, sample.key)
                if isinstance(t, m.VerifiedTask) and t.region not in self.handling:
                    v = m.Violation(id=t.violation_id, region=t.region, issue=t.issue, state=t.state)
                    self.handling[t.region] = h = Handling(violation=v, formula=t.formula)
                    self._hold(h, t)
            source = "bus"
        self.reconciler.at_start()  # tasks that ended while we were down: their holders say how
        self._changed()
        if self.handling:
            self.log.info(
                "resumed from the %s: %s",
                source,
                ", ".join(
                    f"{r} ({h.task_id or ('fail-safe' if h.failsafe else 'inferring')})"
                    for r, h in sorted(self.handling.items())
                ),
            )

    def _hold(self, h: Handling, task: m.VerifiedTask) -> None:
        h.task_id, h.formula = task.id, task.formula
        h.planned, h.sent_at, h.sends = False, time.monotonic(), 1
        self.tasks[task.id] = h
        self._tasks_open[task.id] = task

    # --- reconciled with the holders (allocator, simulator) ----------------------------------
    def _under_way(self) -> dict[str, str]:
        return {t: h.violation.region for t, h in self.tasks.items() if self.handling.get(h.violation.region) is h}

    def _adopt_end(self, end: Ended) -> None:
        if isinstance(end, m.TaskFailed):
            self.on_task_failed(end, "")
        else:
            self.on_progress(end, "")

    def _unheld(self, task_id: str, why: str) -> None:
        """No live process holds the task: infer the region again, or let it go if it is fine."""
        h = self.tasks.pop(task_id, None)
        self._tasks_open.pop(task_id, None)
        if h is None or self.handling.get(h.violation.region) is not h:
            return
        region, h.task_id = h.violation.region, ""
        if self._broken(region):
            self.log.warning("%s: inferring %s again", why, region)
            self._changed()
            self._start(h)
        else:
            self.log.warning("%s: %s meets its thresholds; nothing more to do", why, region)
            del self.handling[region]
            self._changed()

    def _journal_state(self) -> InferJournal:
        return InferJournal(
            handlings=[
                HandlingEntry(
                    violation=h.violation,
                    task=self._tasks_open.get(h.task_id),
                    formula=h.formula,
                    feedback=h.feedback,
                    rejected=h.rejected,
                    retries=h.retries,
                    failsafe=h.failsafe,
                    aliases=sorted(h.aliases),
                )
                for h in self.handling.values()
            ],
            readings=list(self.latest.values()),
        )

    # --- the region's state --------------------------------------------------------------------
    def on_reading(self, r: m.ResourceReading, key: str) -> None:
        if key:  # sender from the key, time from our clock (mrta.runtime.security.senders)
            admitted = self.gate.by_key(r, key)
            if admitted is None:
                return
            r = admitted
        held = self.readings.get(r.region)
        if held is None or r.resource not in self.world.resource_by_name:
            return
        last = self.latest.get((r.region, r.resource))
        if not m.newer(r, last):
            return
        self.latest[(r.region, r.resource)] = r
        held[r.resource] = r.amount
        deferred = self.deferred.get(r.region)
        if deferred is not None and self._broken(r.region):
            del self.deferred[r.region]
            self.on_violation(deferred[0], "")

    def _broken(self, region: str) -> bool:
        return describe(self.world, self.readings, region) is not None

    # --- violations ------------------------------------------------------------------------------
    def on_violation(self, v: m.Violation, _key: str) -> None:
        if v.region not in self.world.region_by_id:
            self.limited.warning("unknown", "violation for unknown region %s dropped", short(v.region))
            return
        current = self.handling.get(v.region)
        if current is not None:
            # One repair per region: a repeat, a new id from a restarted monitor or a
            # redelivered sample is noted, never inferred again.
            if v.id != current.violation.id and v.id not in current.aliases:
                current.aliases.add(v.id)
                self.limited.log(
                    logging.INFO,
                    "alias",
                    "violation %s: %s is already being repaired (%s)",
                    short(v.id),
                    v.region,
                    current.violation.id,
                )
            return
        if not self._broken(v.region):
            # Judged by the readings, not the id: a stale or forged violation, or one that
            # overtook its reading (another key, another order). Wait briefly for the reading.
            if v.region not in self.deferred:
                self.deferred[v.region] = (v, time.monotonic())
            return
        self.deferred.pop(v.region, None)
        self.handling[v.region] = h = Handling(violation=v)
        self._changed()
        self._start(h)

    def _busy_workers(self) -> int:
        return sum(1 for x in self.handling.values() if x.running and x.launched)

    def _start(self, h: Handling) -> None:
        # The deadline counts from now, waiting for a worker included: the fail-safe of every
        # region comes within the deadline of its violation, however many are broken at once.
        h.running, h.launched, h.deadline = True, False, time.monotonic() + self.deadline
        h.run += 1
        if self._busy_workers() >= self.workers:
            self.waiting.append(h.violation.region)  # every worker busy: its turn comes
            return
        self._launch(h)

    def _launch(self, h: Handling) -> None:
        v, run = h.violation, h.run
        state = {r: dict(a) for r, a in v.state.items()} or self.world.initial_state()
        feedback, rejected = tuple(h.feedback), tuple(h.rejected)
        started, deadline = time.monotonic(), h.deadline
        h.launched = True

        def infer() -> tuple[Any, Exception | None]:
            self._bounded.local.deadline = deadline
            try:
                with self._core:
                    # The deadline goes to every model call too: none outlasts it (docs/llm.md).
                    result = self.inference.infer(
                        state, v.region, feedback=feedback, rejected=rejected, deadline=deadline
                    )
                    return result, None
            except Exception as exc:  # a backend crash is reported like a fail-safe, not fatal
                return None, exc

        if not self._bounded.release:
            # No model call (symbolic, replay): the run holds the core lock from start to end
            # and waits on nobody, so a thread would overlap nothing and only add its start
            # and the hand-back (0.5 ms of the reading-to-plan latency).
            result, error = infer()
            self._inferred(h, run, result, error, time.monotonic() - started)
            return

        def work() -> None:
            result, error = infer()
            if not self.stopping:
                self.post(lambda: self._inferred(h, run, result, error, time.monotonic() - started))

        # A daemon thread per run: one abandoned in a hung model call never blocks exit.
        threading.Thread(target=work, name=f"infer-{v.region}", daemon=True).start()

    def _next_waiting(self) -> None:
        while self.waiting and self._busy_workers() < self.workers:
            h = self.handling.get(self.waiting.popleft())
            if h is not None and h.running and not h.launched:
                self._launch(h)

    def _inferred(self, h: Handling, run: int, result: Any, error: Exception | None, seconds: float) -> None:
        if run != h.run or not h.running or self.handling.get(h.violation.region) is not h:
            return  # abandoned at its deadline, or the region was resolved while the model was thinking
        h.running, h.launched, h.deadline = False, False, 0.0
        self._next_waiting()
        v = h.violation
        if error is not None or not result.ok:
            reason = f"inference failed: {error}" if error is not None else ""
            self._failsafe(h, result, reason)
            return
        issue = result.issue if result.issue is not None else v.issue.to_issue()
        model = float(result.timings.get("model", 0.0))
        task = m.VerifiedTask(
            id=f"{v.region}-{uuid.uuid4().hex[:8]}",
            violation_id=v.id,
            region=v.region,
            formula=result.formula,
            issue=m.IssueData.of(issue),
            state=v.state,
            required=dict(result.required),
            attempts=len(result.attempts),
            from_library=result.from_library,
            regenerations=result.regenerations,
            model_seconds=model,
            detected=v.detected,
        )
        stamped = m.stamp(task, self.id)
        assert isinstance(stamped, m.VerifiedTask)
        self._hold(h, stamped)
        self._changed()
        # Journaled before it goes out: a restart must not infer a second task for the region.
        self.journal.save(self._journal_state(), force=True)
        self.bus.publish(self.keys.task(v.region), m.encode(stamped))
        self.published += 1
        self.log.info("task %s for %s: %s (%.3f s)", h.task_id, v.region, result.formula, seconds)

    def _failsafe(self, h: Handling, result: Any, reason: str) -> None:
        fs = getattr(result, "fail_safe", None)
        standby = getattr(fs, "standby", None) or self.world.site.standby
        message = getattr(fs, "message", "") or reason or f"no verified task for {h.violation.region}"
        history = [_attempt_text(a) for a in getattr(fs, "history", ())] or list(h.rejected)
        self.log.warning("fail-safe for %s: %s", h.violation.region, message)
        h.failsafe = m.FailSafe(
            violation_id=h.violation.id,
            region=h.violation.region,
            standby=standby,
            message=message,
            history=history,
        )
        self._changed()
        self.publish(self.keys.failsafe(h.violation.region), h.failsafe)

    # --- feedback ----------------------------------------------------------------------------
    def on_task_failed(self, f: m.TaskFailed, _key: str) -> None:
        h = self.tasks.pop(f.task_id, None)
        if h is None or self.handling.get(h.violation.region) is not h:
            return  # not ours, or a repeat
        self._tasks_open.pop(f.task_id, None)
        h.task_id = ""
        why = f.detail or f.reason
        if f.reason == "stuck":
            # The executor may still hold it: another task for the region could repair it twice.
            self._failsafe(h, None, f"task {f.task_id} is stuck: {why}")
            return
        h.retries += 1
        h.rejected.append(h.formula)
        h.feedback.append(f"the formula {h.formula} cannot be executed: {why}")
        if h.retries > self.max_retries:
            self._failsafe(h, None, f"allocation failed {h.retries} times: {why}")
            return
        self.log.info("task %s rejected by the allocator (%s); inferring again", f.task_id, why)
        self._changed()
        self._start(h)

    def on_plan(self, p: m.AllocationPlan, _key: str) -> None:
        h = self.tasks.get(p.task_id)
        if h is not None:
            h.planned = True

    def on_progress(self, p: m.ExecutionProgress, _key: str) -> None:
        h = self.tasks.get(p.task_id)
        if h is not None:
            h.planned = True  # executing: it was planned
        if p.status not in {"completed", "aborted"}:
            return
        for reading in p.readings:
            self.on_reading(reading, "")
        h = self.tasks.pop(p.task_id, None)
        self._tasks_open.pop(p.task_id, None)
        if h is not None and self.handling.get(h.violation.region) is h:
            del self.handling[h.violation.region]
        if h is not None:
            self._changed()

    def on_verification(self, s: m.VerificationState, _key: str) -> None:
        # A region the monitor no longer reports is resolved (a human fixed it, a sensor
        # corrected itself): forget a fail-safe for it. A task out ends with its progress.
        for region, h in list(self.handling.items()):
            if region not in s.violated and region not in s.pending and not h.task_id and not h.running:
                del self.handling[region]
                self._changed()

    # --- time ----------------------------------------------------------------------------------
    def on_tick(self, now: float) -> None:
        for h in list(self.handling.values()):
            if h.running and now >= h.deadline:
                # Abandon the run (its thread ends with the call; its answer will be ignored).
                h.running, h.launched, h.deadline = False, False, 0.0
                self._failsafe(h, None, f"no verified task within the {self.deadline:g} s inference deadline")
                self._next_waiting()
        for h in self.tasks.values():
            # Never silently stuck: a task the allocator never planned (lost on the way, the
            # allocator down or frozen) goes out again; the allocator takes each id once.
            if not h.planned and now - h.sent_at >= TASK_RESEND * 2 ** min(h.sends - 1, 3):
                task = self._tasks_open.get(h.task_id)
                if task is not None:
                    h.sent_at, h.sends = now, h.sends + 1
                    self.log.info("task %s published again (no plan heard; send %d)", h.task_id, h.sends)
                    self.bus.publish(self.keys.task(task.region), m.encode(task))
                    self.published += 1
        for region, (v, since) in list(self.deferred.items()):
            if now - since >= DEFER:
                del self.deferred[region]
                self.dropped_violations += 1
                self.limited.warning(
                    "unborne", "violation %s dropped: the readings say %s meets its thresholds", short(v.id), region
                )
        self.reconciler.on_tick(now)
        if self.journal.due(now):
            self.journal.save(self._journal_state(), force=True)

    def status(self) -> str:
        alarms = self.reconciler.alarms()
        if alarms:
            return "stuck: " + "; ".join(alarms)
        running = sum(1 for h in self.handling.values() if h.running)
        return f"handling {len(self.handling)} (inferring {running}), open tasks {len(self._tasks_open)}"

    def on_shutdown(self) -> None:
        # Model calls in flight are abandoned: their daemon threads die with the process.
        self.journal.save(self._journal_state(), force=True)


def _attempt_text(attempt: Any) -> str:
    reasons = "; ".join(getattr(attempt, "reasons", ()) or ())
    return f"{getattr(attempt, 'formula', None) or '(no formula)'}: {reasons or 'rejected'}"


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--backend", default="symbolic", help="LLM backend plugin (see `mrta plugins`)")
    parser.add_argument(
        "--backend-config",
        action="append",
        default=[],
        metavar="KEY=VALUE",
        help="backend option, e.g. model=llama3.1 or base_url=http://127.0.0.1:8000/v1 (repeatable; docs/llm.md)",
    )
    parser.add_argument(
        "--prompt-set",
        default="auto",
        help="prompt set plugin (default auto: few-shot for a model without a chat template, else default)",
    )
    parser.add_argument("--max-regenerations", type=int, default=3, help="N_m, regenerations before the fail-safe")
    parser.add_argument(
        "--deadline",
        type=float,
        default=DEFAULT_DEADLINE,
        help=f"seconds one region's inference may take, regenerations included, before the fail-safe "
        f"(default {DEFAULT_DEADLINE:g})",
    )
    parser.add_argument(
        "--workers", type=int, default=DEFAULT_WORKERS, help=f"regions inferred at once (default {DEFAULT_WORKERS})"
    )
    add_state_argument(parser)


def build(world: World, bus: Bus, args: argparse.Namespace) -> Process:
    from mrta.core.errors import InputError
    from mrta.runtime.cli.infer import backend_config

    deadline = float(getattr(args, "deadline", DEFAULT_DEADLINE))
    workers = int(getattr(args, "workers", DEFAULT_WORKERS))
    if not deadline > 0:
        raise InputError(f"--deadline {deadline:g}: must be a positive number of seconds")
    if workers < 1:
        raise InputError(f"--workers {workers}: must be 1 or more")
    if args.max_regenerations < 0:
        raise InputError(f"--max-regenerations {args.max_regenerations}: must be 0 or more")
    return InferProcess(
        world,
        bus,
        args.id,
        backend=args.backend,
        prompt_set=args.prompt_set,
        max_regenerations=args.max_regenerations,
        deadline=deadline,
        workers=workers,
        backend_config=backend_config(getattr(args, "backend_config", []) or []),
        state_dir=state_dir_from(getattr(args, "state_dir", None)),
    )
