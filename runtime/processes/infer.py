"""The inference process: violations → verified robot tasks.

Each violation is inferred once: a violation already being handled (inference running, a
task out, or the fail-safe engaged) is not inferred again, however often the monitor
repeats it. The region is free again when its task completes or aborts, the monitor
stops reporting it, or the monitor reports a violation with a new id there. Model calls run on a worker thread so the
process thread keeps taking messages; the result comes back through ``post``.

An allocator that cannot serve a task (``TaskFailed``) sends it back here: the formula
is rejected with the allocator's reason as feedback and inference runs again, until
``max_regenerations`` is reached; then the fail-safe is published.

Open tasks are answered on the ``task/*`` queryable, so a restarted allocator finds them.
"""

from __future__ import annotations

import argparse
import concurrent.futures
import threading
import time
import uuid
from dataclasses import dataclass, field
from typing import Any

from mrta.core.world import World
from mrta.runtime import messages as m
from mrta.runtime.bus.base import Bus
from mrta.runtime.process import Process


@dataclass
class Handling:
    violation: m.Violation
    task_id: str = ""
    formula: str = ""
    feedback: list[str] = field(default_factory=list)
    rejected: list[str] = field(default_factory=list)
    retries: int = 0
    failsafe: bool = False
    running: bool = False


class InferProcess(Process):
    kind = "infer"

    def __init__(
        self,
        world: World,
        bus: Bus,
        process_id: str | None = None,
        *,
        backend: str = "symbolic",
        prompt_set: str = "default",
        max_regenerations: int = 3,
        max_retries: int = 3,
        backend_config: dict[str, str] | None = None,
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
            backend_config=backend_config,
        )
        self.max_retries = max_retries
        self.handling: dict[str, Handling] = {}
        self.tasks: dict[str, Handling] = {}
        self._open: dict[str, bytes] = {}  # task id -> encoded VerifiedTask, read by the queryable
        self._open_lock = threading.Lock()
        self._worker = concurrent.futures.ThreadPoolExecutor(max_workers=1, thread_name_prefix="infer-model")

    def on_setup(self) -> None:
        k = self.keys
        self.listen(k.violation(), {m.Violation: self.on_violation})
        self.listen(k.progress(), {m.ExecutionProgress: self.on_progress})
        self.listen(k.task_failed(), {m.TaskFailed: self.on_task_failed})
        self.listen(k.verification(), {m.VerificationState: self.on_verification})
        self.declare(self.bus.queryable(k.task(), self._answer_open_tasks))

    def _answer_open_tasks(self, _selector: str) -> list[tuple[str, bytes]]:
        # On the bus thread: only a copy under a lock.
        with self._open_lock:
            return [(self.keys.task(tid), payload) for tid, payload in self._open.items()]

    # --- violations ----------------------------------------------------------------
    def on_violation(self, v: m.Violation, _key: str) -> None:
        if v.region not in self.world.region_by_id:
            self.log.warning("violation for unknown region %r dropped", v.region)
            return
        current = self.handling.get(v.region)
        if current is not None:
            if current.violation.id == v.id or current.running:
                return  # already being handled: the monitor repeats itself until the task is done
            # A new violation id for the region: the monitor issues one only after the old
            # one was resolved, so our old task is done even if its completion is late
            # (Zenoh orders messages within one subscription, not across keys).
            self.tasks.pop(current.task_id, None)
            self._close(current.task_id)
        self.handling[v.region] = Handling(violation=v)
        self._start(self.handling[v.region])

    def _start(self, h: Handling) -> None:
        h.running = True
        v = h.violation
        state = {r: dict(a) for r, a in v.state.items()} or self.world.initial_state()
        feedback, rejected = tuple(h.feedback), tuple(h.rejected)
        started = time.monotonic()

        def work() -> None:
            try:
                result = self.inference.infer(state, v.region, feedback=feedback, rejected=rejected)
                error = None
            except Exception as exc:  # a backend crash is reported like a fail-safe, not fatal
                result, error = None, exc
            self.post(lambda: self._inferred(h, result, error, time.monotonic() - started))

        self._worker.submit(work)

    def _inferred(self, h: Handling, result: Any, error: Exception | None, seconds: float) -> None:
        h.running = False
        v = h.violation
        if self.handling.get(v.region) is not h:
            return  # the region was resolved while the model was thinking
        if error is not None or not result.ok:
            reason = f"inference failed: {error}" if error is not None else ""
            self._failsafe(h, result, reason)
            return
        h.task_id = f"{v.region}-{uuid.uuid4().hex[:8]}"
        h.formula = result.formula
        issue = result.issue if result.issue is not None else v.issue.to_issue()
        model = float(result.timings.get("model", 0.0))
        task = m.VerifiedTask(
            id=h.task_id,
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
        self.tasks[h.task_id] = h
        stamped = m.stamp(task, self.id)
        with self._open_lock:
            self._open[h.task_id] = m.encode(stamped)
        self.bus.publish(self.keys.task(h.task_id), m.encode(stamped))
        self.published += 1
        self.log.info("task %s for %s: %s (%.3f s)", h.task_id, v.region, result.formula, seconds)

    def _failsafe(self, h: Handling, result: Any, reason: str) -> None:
        h.failsafe = True
        fs = getattr(result, "fail_safe", None)
        standby = getattr(fs, "standby", None) or self.world.site.standby
        message = getattr(fs, "message", "") or reason or f"no verified task for {h.violation.region}"
        history = [_attempt_text(a) for a in getattr(fs, "history", ())] or list(h.rejected)
        self.log.warning("fail-safe for %s: %s", h.violation.region, message)
        self.publish(
            self.keys.failsafe(h.violation.region),
            m.FailSafe(
                violation_id=h.violation.id,
                region=h.violation.region,
                standby=standby,
                message=message,
                history=history,
            ),
        )

    # --- feedback ------------------------------------------------------------------
    def on_task_failed(self, f: m.TaskFailed, _key: str) -> None:
        h = self.tasks.pop(f.task_id, None)
        if h is None or self.handling.get(h.violation.region) is not h:
            return
        self._close(f.task_id)
        h.retries += 1
        h.rejected.append(h.formula)
        h.feedback.append(f"the formula {h.formula} cannot be executed: {f.detail or f.reason}")
        if h.retries > self.max_retries:
            self._failsafe(h, None, f"allocation failed {h.retries} times: {f.detail or f.reason}")
            return
        self.log.info("task %s rejected by the allocator (%s); inferring again", f.task_id, f.detail or f.reason)
        self._start(h)

    def on_progress(self, p: m.ExecutionProgress, _key: str) -> None:
        if p.status not in {"completed", "aborted"}:
            return
        h = self.tasks.pop(p.task_id, None)
        self._close(p.task_id)
        if h is not None and self.handling.get(h.violation.region) is h:
            del self.handling[h.violation.region]

    def on_verification(self, s: m.VerificationState, _key: str) -> None:
        # A region the monitor no longer reports is resolved (a human fixed it, a sensor
        # corrected itself): forget a fail-safe or a stuck inference for it.
        for region, h in list(self.handling.items()):
            if region not in s.violated and region not in s.pending and not h.task_id and not h.running:
                del self.handling[region]

    def _close(self, task_id: str) -> None:
        with self._open_lock:
            self._open.pop(task_id, None)

    def status(self) -> str:
        return f"handling {len(self.handling)}, open tasks {len(self._open)}"

    def on_shutdown(self) -> None:
        self._worker.shutdown(wait=False, cancel_futures=True)


def _attempt_text(attempt: Any) -> str:
    reasons = "; ".join(getattr(attempt, "reasons", ()) or ())
    return f"{getattr(attempt, 'formula', None) or '(no formula)'}: {reasons or 'rejected'}"


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--backend", default="symbolic", help="LLM backend plugin (see `mrta plugins`)")
    parser.add_argument("--prompt-set", default="default", help="prompt set plugin")
    parser.add_argument("--max-regenerations", type=int, default=3, help="N_m, regenerations before the fail-safe")
    parser.add_argument(
        "--backend-config",
        action="append",
        default=[],
        metavar="KEY=VALUE",
        help="backend option, e.g. model=llama3.1 or base_url=http://127.0.0.1:8000/v1 (repeatable; docs/llm.md)",
    )


def build(world: World, bus: Bus, args: argparse.Namespace) -> Process:
    from mrta.runtime.cli.infer import backend_config

    return InferProcess(
        world,
        bus,
        args.id,
        backend=args.backend,
        prompt_set=args.prompt_set,
        max_regenerations=args.max_regenerations,
        backend_config=backend_config(args.backend_config),
    )
