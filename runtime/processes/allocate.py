"""The allocation process (Robot Module): verified tasks → allocation plans.

Each task goes through the robotic planning tree over the robots that are free now,
standing where they last reported. A task the free robots cannot cover waits until
robots come free; a task the whole working fleet cannot cover goes back to inference
as ``TaskFailed`` with the exact shortfall.

Reallocation (paper Fig. 6(c)): when a robot of a running plan fails or goes silent,
the unfinished part of the task — the visits its team had not made yet — is planned
again over the surviving team plus the free robots, and published as the next
``revision`` of the same task's plan.

After a restart the process resumes its journal (``--state-dir``), then asks the
simulator which plans are running and the inference process which tasks are open, so no
task is lost or served twice. It answers ``plan/*``, ``task/*`` and ``robot/*/state``
with what it holds, so a restarted simulator or inference process without a journal
gets them back.

Never silently stuck:

* every plan must be acknowledged by the executor (``PlanAck``) within ``--ack-timeout``
  seconds, or it is sent again (with backoff); one unacknowledged after ``STUCK_RESENDS``
  sends is reported stuck;
* a running plan whose robots the executor reports free (idle, no task) for
  ``RECONCILE_AFTER`` seconds is sent again: the executor resumes it, or answers that it
  is over and repeats its final progress;
* a task with no progress for ``STUCK_FACTOR`` × its makespan + ``STUCK_SLACK`` simulated
  seconds is reported stuck and sent back as ``TaskFailed(reason="stuck")`` (inference
  then engages the fail-safe); its robots stay reserved, since the executor may hold them;
* when no robot at all has been heard for the silence timeout, the executor is down,
  not the robots: nobody is declared failed until it is back.

Stuck things show in the heartbeat's status (``stuck: …``), hence in health, in
``mrta run``'s progress line and as the supervisor's alarm.

Every plan is answered within ``--plan-deadline`` seconds (``[site] plan_deadline``,
default 0.3; ``mrta.runtime.processes.anytime``): the exact plan when its ILPs are
proven optimal in time, otherwise the best plan found with its gap (``gap`` in the plan,
the log line and the run summary). Such a plan is then proven on a worker thread; when
the exact team is better and the robots have not left yet, it is sent as the next
revision (``reason="optimum proven"``). Other regions are planned meanwhile.
"""

from __future__ import annotations

import argparse
import threading
import time
from collections import deque
from collections.abc import Sequence
from dataclasses import dataclass, field

import msgspec
import numpy as np

from mrta.core import logistics, registry
from mrta.core.fleet import Fleet, fleet_of
from mrta.core.robot_tree import RoboticPlanningTree, RobotPlan
from mrta.core.world import EPSILON, World
from mrta.runtime import messages as m
from mrta.runtime.bus.base import Bus
from mrta.runtime.process import Process
from mrta.runtime.processes import anytime
from mrta.runtime.processes.journal import Journal, add_state_argument, state_dir_from
from mrta.runtime.processes.reconcile import Ended, TaskStates
from mrta.runtime.security.trust import refuse, task_refusal

ACK_TIMEOUT = 1.5  # wall seconds to wait for the executor's ack before a plan is sent again
MAX_RESEND_INTERVAL = 8.0
STUCK_RESENDS = 5
RECONCILE_AFTER = 2.0  # wall seconds a plan's robots may be reported free before it is sent again
STUCK_FACTOR = 3.0  # a task is stuck after this many makespans without progress ...
STUCK_SLACK = 120.0  # ... plus this many simulated seconds
FINISHED_KEPT = 1000
LEFT_AFTER = 1e-3  # metres from its planned start: a robot further away has left (no revision of its team)
SETTLE = 0.5  # seconds after a start before recovered tasks are planned (their history comes in first)  # finished jobs remembered, so a redelivered task is not served again


@dataclass
class Job:
    task: m.VerifiedTask
    plan: m.AllocationPlan | None = None
    done: list[str] = field(default_factory=list)
    finished: bool = False
    waiting_since: float = 0.0
    # Resource -> amount the executor reports delivered to / removed from the region so far,
    # so a reallocation plans only for what is still needed (issue 14).
    moved: dict[str, float] = field(default_factory=dict)
    acked: int = -1  # the highest revision the executor acknowledged
    sent_at: float = 0.0  # wall monotonic of the last send of the plan
    resends: int = 0
    progress_sim: float | None = None  # executor clock at the last progress (or the assignment)
    free_since: float = 0.0  # the executor reports every robot of the plan free since then
    stuck: str = ""
    # (robot, why) of a lost robot whose share the fleet can cover only once busy robots come
    # free: the reallocation waits for them instead of failing the task (issue 14).
    awaiting: tuple[str, str] | None = None


class JobEntry(msgspec.Struct, kw_only=True):
    task: m.VerifiedTask
    plan: m.AllocationPlan | None = None
    done: list[str] = []
    finished: bool = False
    acked: int = -1
    queued: bool = False


class AllocateJournal(msgspec.Struct, kw_only=True):
    jobs: list[JobEntry] = []  # running or waiting
    finished: list[str] = []  # ids of the latest finished tasks (a redelivered one is not served again)
    failed: list[str] = []
    robots: list[m.RobotState] = []
    ends: list[Ended] = []  # how the latest tasks of each region ended (answered on ``holding/*``)


@dataclass
class RobotView:
    position: tuple[float, float]
    status: str = "idle"
    task_id: str = ""
    last_seen: float = 0.0
    last: m.RobotState | None = None  # the state applied last (orders redelivered ones out)


def sequence_formula(visits: list[str]) -> str:
    """``F(a & F(b & F c))``: visit the regions in this order."""
    formula = ""
    for region in reversed(visits):
        formula = region if not formula else f"{region} & F({formula})"
        formula = f"({formula})"
    return f"F{formula}" if formula else "true"


class AllocateProcess(Process):
    kind = "allocate"

    def __init__(
        self,
        world: World,
        bus: Bus,
        process_id: str | None = None,
        *,
        allocator: str = "ortools",
        silence_timeout: float = 3.0,
        ack_timeout: float = ACK_TIMEOUT,
        state_dir: object = None,
        plan_deadline: float | str | None = "site",
    ) -> None:
        super().__init__(world, bus, process_id)
        self.allocator = registry.create("allocator", allocator)
        getattr(self.allocator, "warm_up", lambda: None)()  # off the first plan's path
        # "site": the site's [site] plan_deadline, else the default; None: no deadline (wait for every proof).
        if plan_deadline == "site":
            site = world.site.plan_deadline
            plan_deadline = anytime.DEFAULT_DEADLINE if site is None else site
        assert not isinstance(plan_deadline, str)
        self.plan_deadline = plan_deadline
        self.quick = anytime.Budgeted(self.allocator, plan_deadline)
        self.prover = (
            None
            if plan_deadline is None
            else anytime.Prover(
                world, lambda: registry.create("allocator", allocator), self._deliver_proof, self._proof_wanted
            )
        )
        self._planned: tuple[RobotPlan, float, Fleet, str, dict[str, float], Sequence[logistics.SiteRule] | None] | None
        self._planned = None  # the last plan made, its gap and inputs (for its proof)
        self.fleet = fleet_of(world)
        self.silence_timeout = silence_timeout
        self.ack_timeout = ack_timeout
        self.journal = Journal(state_dir, self.keys.site, self.id)  # type: ignore[arg-type]
        self.sim_clock = 0.0  # the executor's clock: the latest sim_time it reported
        self.last_heard = 0.0  # wall monotonic of the executor's latest robot state
        self.resent = 0
        self._last_tick_at = time.monotonic()
        self._regrace_until = 0.0
        self._settling_until = 0.0
        self._answers: dict[str, list[tuple[str, bytes]]] = {"plan": [], "task": [], "robot": []}
        self._answers_lock = threading.Lock()
        self.jobs: dict[str, Job] = {}
        self.queue: deque[str] = deque()
        now = time.monotonic()
        self.robots: dict[str, RobotView] = {
            rid: RobotView(position=(float(p[0]), float(p[1])), last_seen=now)
            for rid, p in zip(self.fleet.ids, self.fleet.positions, strict=True)
        }
        self.failed: set[str] = set()
        # Failed robots reported by someone else than the executor (a RobotFailure), until the
        # executor says so too: its states until then (on their way, or sent before it got the
        # report) say nothing about the failure, so they do not clear it.
        self.unconfirmed: set[str] = set()
        self.ended_ids: dict[str, None] = {}  # finished in an earlier life (from the journal), in order
        self.states = TaskStates(self.keys)  # answers ``holding/*``: tasks held, and how they ended

    def on_setup(self) -> None:
        k = self.keys
        self.listen(k.task(), {m.VerifiedTask: self.on_task})
        self.listen(k.robot_state(), {m.RobotState: self.on_robot_state})
        self.listen(k.robot_failure(), {m.RobotFailure: self.on_robot_failure})
        self.listen(k.progress(), {m.ExecutionProgress: self.on_progress})
        self.listen(k.plan_ack(), {m.PlanAck: self.on_ack})
        self._resume()
        # Tasks recovered now are planned only once the history of progress has come in,
        # so a task that ended while we were down is not planned again.
        self._settling_until = time.monotonic() + SETTLE
        self._recover()
        self._changed()
        self.declare(self.bus.queryable(k.plan(), lambda _s: self._answer("plan")))
        self.declare(self.bus.queryable(k.task(), lambda _s: self._answer("task")))
        self.declare(self.bus.queryable(k.robot_state(), lambda _s: self._answer("robot")))
        self.declare(self.bus.queryable(k.holding(), self.states.answer))

    def on_shutdown(self) -> None:
        if self.prover is not None:
            self.prover.close()
        self.journal.save(self._journal_state(), force=True)

    # --- what others may ask, and the journal ---------------------------------------------
    def _answer(self, what: str) -> list[tuple[str, bytes]]:
        with self._answers_lock:
            return list(self._answers[what])

    def _changed(self) -> None:
        """Jobs changed: refresh the queryables' answers and journal soon."""
        k = self.keys
        running = [j for j in self.jobs.values() if not j.finished]
        plans = [
            (k.plan(j.task.region), m.encode(msgspec.structs.replace(j.plan, done=list(j.done))))
            for j in running
            if j.plan is not None
        ]
        tasks = [(k.task(j.task.region), m.encode(j.task)) for j in running if j.task.violation_id]
        with self._answers_lock:
            self._answers["plan"], self._answers["task"] = plans, tasks
        self.states.hold(j.plan or j.task for j in running)
        self.journal.touch()

    def _refresh_robots(self) -> None:
        states = [(self.keys.robot_state(r), m.encode(self._robot_state(r))) for r in self.robots]
        with self._answers_lock:
            self._answers["robot"] = states

    def _robot_state(self, rid: str) -> m.RobotState:
        v = self.robots[rid]
        status = v.status if v.status in {"idle", "moving", "working", "failed", "standby"} else "idle"
        return m.RobotState(robot=rid, status=status, position=v.position, task_id=v.task_id, sim_time=self.sim_clock)  # type: ignore[arg-type]

    def _journal_state(self) -> AllocateJournal:
        kept = [j for j in self.jobs.values() if not j.finished]
        finished = [t for t, j in self.jobs.items() if j.finished][-FINISHED_KEPT:]
        return AllocateJournal(
            finished=list(dict.fromkeys([*self.ended_ids, *finished]))[-FINISHED_KEPT:],
            jobs=[
                JobEntry(
                    task=j.task,
                    plan=j.plan,
                    done=list(j.done),
                    finished=j.finished,
                    acked=j.acked,
                    queued=j.task.id in self.queue,
                )
                for j in kept
            ],
            failed=sorted(self.failed),
            robots=[self._robot_state(r) for r in self.robots],
            ends=self.states.journal(),
        )

    def _resume(self) -> None:
        saved = self.journal.load(AllocateJournal)
        if saved is None:
            return
        now = time.monotonic()
        for e in saved.jobs:
            self.jobs[e.task.id] = Job(
                task=e.task,
                plan=e.plan,
                done=list(e.done),
                finished=e.finished,
                waiting_since=now,
                acked=e.acked,
                sent_at=now,
            )
            if e.queued:
                self.queue.append(e.task.id)
        self.ended_ids = dict.fromkeys(saved.finished)
        self.states.restore(saved.ends)
        self.failed = {r for r in saved.failed if r in self.robots}
        for s in saved.robots:
            view = self.robots.get(s.robot)
            if view is not None:
                view.position, view.status, view.task_id = s.position, s.status, s.task_id
                self.sim_clock = max(self.sim_clock, s.sim_time)
        running = sorted(t for t, j in self.jobs.items() if not j.finished)
        self.log.info("resumed from the journal: %d job(s) running or waiting: %s", len(running), ", ".join(running))

    def _recover(self) -> None:
        """Pick up running plans and open tasks (after a restart; harmless on a fresh start).

        Plans first, then the simulator's robot states: the states are the truth about the
        fleet, and applied after the plans they reallocate a recovered plan whose robot the
        simulator reports failed (applied before, there was no job yet to reallocate).
        """
        for sample in self.bus.query(self.keys.plan(), timeout=1.0):
            plan = self.decoder.decode(sample.payload, sample.key)
            known = self.jobs.get(plan.task_id) if isinstance(plan, m.AllocationPlan) else None
            if isinstance(plan, m.AllocationPlan) and known is not None and known.plan is not None:
                # The executor's account of the visits made is the truth.
                if plan.revision >= known.plan.revision and len(plan.done) > len(known.done):
                    known.done = list(plan.done)
                known.acked = max(known.acked, plan.revision)
            elif isinstance(plan, m.AllocationPlan) and plan.task_id not in self.jobs:
                task = m.VerifiedTask(
                    id=plan.task_id,
                    violation_id="",
                    region=plan.region,
                    formula=plan.formula,
                    issue=plan.issue,
                    required=plan.issue.to_issue().required(self.world),
                )
                self.jobs[plan.task_id] = Job(
                    task=task, plan=plan, done=list(plan.done), acked=plan.revision, sent_at=time.monotonic()
                )
        states = [
            (msg, sample.key)
            for sample in self.bus.query(self.keys.robot_state(), timeout=1.0)
            if isinstance(msg := self.decoder.decode(sample.payload, sample.key), m.RobotState)
        ]
        # Failed robots last, so a reallocation plans with every working robot where it stands.
        for msg, key in sorted(states, key=lambda item: item[0].status == "failed"):
            self.on_robot_state(msg, key)
        for sample in self.bus.query(self.keys.task(), timeout=1.0):
            task = self.decoder.decode(sample.payload, sample.key)  # type: ignore[assignment]
            if isinstance(task, m.VerifiedTask):
                if task.id in self.jobs:
                    self.jobs[task.id].task = task
                else:
                    self.on_task(task, sample.key)
        # Silence is counted from when this allocator took the plans over, as from an
        # assignment: the recovery (queries, planning the open tasks) can outlast the
        # timeout while the robots' states wait unread in the inbox.
        now = time.monotonic()
        for job in self.jobs.values():
            for view in (self.robots[r] for r in (job.plan.robots if job.plan else []) if r in self.robots):
                view.last_seen = max(view.last_seen, now)
        if self.jobs:
            self.log.info("recovered %d task(s): %s", len(self.jobs), ", ".join(sorted(self.jobs)))

    # --- tasks ------------------------------------------------------------------------
    def on_task(self, task: m.VerifiedTask, key: str) -> None:
        if task.id in self.ended_ids:
            return  # finished in an earlier life: a copy from history or a late answer
        if task.id in self.jobs:
            if not self.jobs[task.id].task.violation_id:
                self.jobs[task.id].task = task  # recovered from a plan: now with its violation
            return  # a repeat (recovery query, live publication, redelivery)
        # Defence in depth: verified again here, whoever published it.
        refusal = task_refusal(self.world, task)
        if refusal is not None:
            refuse(self.decoder, f"task {task.id}", key, refusal)
            return
        self.jobs[task.id] = Job(task=task, waiting_since=time.monotonic())
        self.queue.append(task.id)
        self._dispatch()
        self._changed()

    def _busy(self) -> set[str]:
        busy = {r for j in self.jobs.values() if j.plan is not None and not j.finished for r in j.plan.robots}
        busy |= {
            r
            for r, v in self.robots.items()
            if v.task_id and v.task_id in self.jobs and not self.jobs[v.task_id].finished
        }
        return busy

    def _subfleet(self, ids: list[str]) -> Fleet:
        """The given robots as a fleet standing where they last reported."""
        position = self.__dict__.setdefault("_index_of", {r: i for i, r in enumerate(self.fleet.ids)})
        index = [position[r] for r in ids]  # a dict: ``ids.index`` per robot is quadratic at 10^3 robots
        return Fleet(
            ids=tuple(ids),
            classes=tuple(self.fleet.classes[i] for i in index),
            positions=np.array([self.robots[r].position for r in ids], dtype=float).reshape(-1, 2),
            speeds=self.fleet.speeds[index] if index else np.zeros(0),
            capability_names=self.fleet.capability_names,
            capabilities=self.fleet.capabilities[index] if index else np.zeros((0, len(self.fleet.capability_names))),
        )

    def _plan(
        self, formula: str, required: dict[str, float], candidates: list[str], task: m.VerifiedTask | None = None
    ) -> RobotPlan:
        fleet = self._subfleet(candidates)
        tree = RoboticPlanningTree(self.world, self.quick, fleet=fleet)
        self.quick.begin()  # the plan's deadline starts now
        # A new task's plan respects the site's ordering rules (formula ∧ rules); a
        # reallocation replans the rest of a plan that already did.
        rules = None
        if task is None:
            plan = tree.plan(formula, required)
        else:
            rules = logistics.site_rules(self.world, task.state or self.world.initial_state(), task.issue.to_issue())
            plan = tree.plan(formula, required, rules=rules)
        self._planned = (plan, self.quick.gap if plan.feasible else 0.0, fleet, formula, dict(required), rules)
        return plan

    def _dispatch(self) -> None:
        """Serve waiting tasks in arrival order with the robots free now."""
        if time.monotonic() < self._settling_until:
            return  # just restarted: first hear what ended meanwhile (history), then plan
        for job in list(self.jobs.values()):  # reallocations waiting for robots go first
            if job.awaiting is not None and not job.finished and job.plan is not None:
                self._reallocate(job, *job.awaiting)
        for task_id in list(self.queue):
            job = self.jobs[task_id]
            if job.finished:  # it ended before we planned it (we heard of it late)
                self.queue.remove(task_id)
                continue
            working = [r for r in self.fleet.ids if r not in self.failed]
            busy = self._busy()  # once per task, not once per robot
            free = [r for r in working if r not in busy]
            plan = self._plan(job.task.formula, job.task.required, free, job.task) if free else None
            if plan is not None and plan.feasible:
                self.queue.remove(task_id)
                self._publish_plan(job, plan, revision=0, done=[], reason="initial")
                continue
            whole = self._plan(job.task.formula, job.task.required, working, job.task)
            if not whole.feasible:
                self.queue.remove(task_id)
                job.finished = True
                detail = whole.message or "the working fleet cannot cover the task"
                self.log.warning("task %s infeasible: %s", task_id, detail)
                self._fail(job.task, "infeasible", detail)
            # else: feasible once robots come free; stays queued.
        self._changed()

    def _fail(self, task: m.VerifiedTask, reason: str, detail: str) -> None:
        """Hand ``task`` back to inference (``TaskFailed``): infeasible or stuck, with why."""
        failed = m.TaskFailed(
            task_id=task.id,
            violation_id=task.violation_id,
            region=task.region,
            reason=reason,
            detail=detail,
            formula=task.formula,
        )
        self.states.end(failed)  # answered on ``holding/*``: a restarted inference learns it
        self.publish(self.keys.task_failed(task.region), failed)

    def _publish_plan(self, job: Job, plan: RobotPlan, revision: int, done: list[str], reason: str) -> None:
        task = job.task
        made = self._planned if self._planned is not None and self._planned[0] is plan else None
        gap = made[1] if made is not None else 0.0
        full = list(job.plan.task_visits) if job.plan is not None else list(plan.visits)
        out = m.AllocationPlan(
            task_id=task.id,
            revision=revision,
            region=task.region,
            formula=task.formula,
            visits=list(plan.visits),
            robots=list(plan.robot_ids),
            capabilities={r: dict(c) for r, c in zip(plan.robot_ids, plan.capabilities, strict=True)},
            cost=float(plan.cost),
            issue=task.issue,
            done=done,
            task_visits=full,
            reason=reason,
            detected=task.detected,
            gap=gap,
        )
        job.plan, job.done = out, list(done)
        # Silence is counted from the assignment: a robot is lost when it says nothing for
        # the timeout *while it has this task*, not because it was quiet while idle.
        now = time.monotonic()
        for rid in out.robots:
            view = self.robots[rid]
            view.last_seen = max(view.last_seen, now)
        job.sent_at, job.resends, job.progress_sim, job.free_since = now, 0, self.sim_clock, 0.0
        self._changed()
        self.publish(self.keys.plan(task.region), out)
        self.log.info(
            "plan %s r%d: %s with %s (makespan %.1f)%s",
            task.id,
            revision,
            " → ".join(out.visits),
            ", ".join(out.robots),
            out.cost,
            f"; not proven optimal within {self.plan_deadline:g} s: gap {gap:.2%}, proving" if gap > 0 else "",
        )
        if gap > 0 and made is not None and self.prover is not None:
            _, _, fleet, formula, required, rules = made
            self.prover.submit(
                anytime.Proof(
                    task_id=task.id,
                    revision=revision,
                    fleet=fleet,
                    formula=formula,
                    required=required,
                    rules=rules,
                    cost=float(plan.cost),
                    objective=float(plan.objective),
                    gap=gap,
                    started=time.monotonic(),
                )
            )

    # --- proofs of plans published with a gap (worker thread -> process thread) ---------
    def _proof_wanted(self, proof: anytime.Proof) -> bool:
        """Still worth proving (read on the worker thread: a stale answer only wastes the proof)."""
        job = self.jobs.get(proof.task_id)
        return job is not None and not job.finished and job.plan is not None and job.plan.revision == proof.revision

    def _deliver_proof(self, proof: anytime.Proof, plan: RobotPlan, seconds: float) -> None:
        self.post(lambda: self._proved(proof, plan, seconds))

    def _proved(self, proof: anytime.Proof, plan: RobotPlan, seconds: float) -> None:
        """The exact plan of a task published with a gap: a revision if it is better and nobody has left."""
        job = self.jobs.get(proof.task_id)
        if job is None or job.finished or job.plan is None or job.plan.revision != proof.revision:
            return  # revised (a robot lost) or over meanwhile: the proof is of a plan nobody follows
        if not plan.feasible or not anytime.better(plan, proof):
            self.log.info(
                "plan %s r%d proven optimal in %.2f s (its gap was %.2f%%)",
                proof.task_id,
                proof.revision,
                seconds,
                100 * proof.gap,
            )
            return
        left = [
            r
            for r, start in zip(proof.fleet.ids, proof.fleet.positions, strict=True)
            if r in job.plan.robots and r in self.robots and _moved(self.robots[r].position, start)
        ]
        if left or job.done or job.moved:
            self.log.info(
                "plan %s r%d: the proof found a better team (makespan %.1f, not %.1f) in %.2f s, "
                "but the robots have left; keeping it",
                proof.task_id,
                proof.revision,
                plan.cost,
                proof.cost,
                seconds,
            )
            return
        self.log.info(
            "plan %s r%d: the proof found a better team in %.2f s (makespan %.1f, not %.1f): revising",
            proof.task_id,
            proof.revision,
            seconds,
            plan.cost,
            proof.cost,
        )
        self._planned = (plan, 0.0, proof.fleet, proof.formula, dict(proof.required), proof.rules)
        self._publish_plan(job, plan, revision=proof.revision + 1, done=list(job.done), reason="optimum proven")

    # --- execution feedback ------------------------------------------------------------
    def on_progress(self, p: m.ExecutionProgress, _key: str) -> None:
        if p.status in {"completed", "aborted"} and self.states.end(p):
            self.journal.touch()
        job = self.jobs.get(p.task_id)
        if job is None or job.finished:
            return  # not ours, or a repeat of the end
        self.sim_clock = max(self.sim_clock, p.sim_time)
        job.progress_sim, job.free_since, job.stuck = max(self.sim_clock, p.sim_time), 0.0, ""
        if job.plan is not None and p.revision >= 0:
            job.acked = max(job.acked, p.revision)  # progress of a revision acknowledges it too
        if p.status in {"started", "visited"}:  # what the executor moved so far (issue 14); never less
            for r in {*p.delivered, *p.removed}:
                job.moved[r] = max(job.moved.get(r, 0.0), p.delivered.get(r, 0.0) + p.removed.get(r, 0.0))
        if p.status == "visited" and len(p.visited) >= len(job.done):  # never back to an older account
            job.done = list(p.visited)
            self._changed()
        elif p.status in {"completed", "aborted"}:
            job.finished = True
            self._changed()
            self._dispatch()

    def on_ack(self, a: m.PlanAck, _key: str) -> None:
        job = self.jobs.get(a.task_id)
        if job is None or job.plan is None:
            return
        if a.status == "rejected":
            self.limited.warning("rejected", "the executor rejected plan %s r%d", a.task_id, a.revision)
            return
        if a.revision > job.acked:
            job.acked = a.revision
            self.journal.touch()

    def on_robot_state(self, s: m.RobotState, _key: str) -> None:
        view = self.robots.get(s.robot)
        if view is None or not m.newer(s, view.last):
            return  # unknown, or older than what we have (a copy from a publisher's history)
        now = time.monotonic()
        view.last = s
        view.position, view.status, view.task_id, view.last_seen = s.position, s.status, s.task_id, now
        self.last_heard, self.sim_clock = now, max(self.sim_clock, s.sim_time)
        self._reconcile(s, now)
        if s.status == "failed":
            self.unconfirmed.discard(s.robot)
        if s.status == "failed" and s.robot not in self.failed:
            self._robot_lost(s.robot, "reported failed")
        elif s.status != "failed" and s.robot in self.failed and s.robot not in self.unconfirmed:
            # The simulator is the authority on a robot's status: any later working state
            # (repaired, or heard again after a silence) clears the failure, once it has
            # applied a failure reported by someone else (``unconfirmed``). A robot still on
            # a task stays out of new plans through ``_busy`` until the simulator frees it.
            self.failed.discard(s.robot)
            self._dispatch()
        elif not s.task_id and s.status in {"idle", "standby"} and self.queue:
            self._dispatch()

    def on_robot_failure(self, f: m.RobotFailure, _key: str) -> None:
        view = self.robots.get(f.robot)
        if view is not None and view.last is not None and f.sent and view.last.sent and f.sent <= view.last.sent:
            return  # the executor has reported on the robot since: its state says what holds
        if f.robot in self.robots and f.robot not in self.failed:
            self.unconfirmed.add(f.robot)
            self._robot_lost(f.robot, f.reason or "failure reported")

    def _robot_lost(self, robot: str, why: str) -> None:
        self.failed.add(robot)
        for job in self.jobs.values():
            if job.plan is None or job.finished or robot not in job.plan.robots:
                continue
            self._reallocate(job, robot, why)

    def _reallocate(self, job: Job, robot: str, why: str) -> None:
        assert job.plan is not None
        full = list(job.plan.task_visits or job.plan.visits)
        done = list(job.done)
        needed = self._still_needed(job)
        if not needed:
            job.awaiting = None
            return  # what the task needs is at the region already: the survivors finish it
        remaining = full[len(done) :] if full[: len(done)] == done else [v for v in full if v not in done]
        if not remaining:
            # Every visit made, yet the region still lacks the lost robot's share: the executor
            # holds the task for a revision, which goes round the whole sequence again.
            remaining, done = full, []
        survivors = [r for r in job.plan.robots if r not in self.failed]
        free = [r for r in self.fleet.ids if r not in self.failed and r not in self._busy()]
        candidates = survivors + [r for r in free if r not in survivors]
        formula = sequence_formula(remaining)
        plan = self._plan(formula, needed, candidates) if candidates else None
        if job.awaiting is None:  # a retry while waiting for robots says nothing new
            self.log.warning(
                "robot %s lost on %s (%s); reallocating %s", robot, job.task.id, why, " → ".join(remaining)
            )
        if plan is None or not plan.feasible:
            working = [r for r in self.fleet.ids if r not in self.failed]
            if self._plan(formula, needed, survivors + [r for r in working if r not in survivors]).feasible:
                # Robots busy on other tasks can cover it once they come free: wait for them
                # (the executor holds the task meanwhile) rather than fail it and have a second
                # task repair the same region while the survivors finish this one.
                if job.awaiting is None:
                    self.log.info("task %s waits for busy robots to cover what %s carried", job.task.id, robot)
                job.awaiting = (robot, why)
                return
            # Not coverable by the whole working fleet: hand the task back to inference.
            job.awaiting = None
            job.finished = True
            self._changed()
            self._fail(job.task, "infeasible", (plan.message if plan is not None else "no robot left"))
            return
        job.awaiting = None
        self._publish_plan(job, plan, revision=job.plan.revision + 1, done=done, reason=f"reallocation: {robot} {why}")

    def _still_needed(self, job: Job) -> dict[str, float]:
        """Capability -> amount the task still needs: its requirement less what was moved (issue 14)."""
        need = dict(job.task.required)
        for resource, amount in job.moved.items():
            capability = self.world.capability_for(resource)
            if capability in need:
                need[capability] -= amount
        return {c: a for c, a in need.items() if a > EPSILON}

    def _reconcile(self, s: m.RobotState, now: float) -> None:
        """Robots we hold busy against what the executor says they do."""
        for job in self.jobs.values():
            if job.finished or job.plan is None or s.robot not in job.plan.robots:
                continue
            if s.task_id == job.task.id:
                job.free_since = 0.0
                continue
            team = [r for r in job.plan.robots if r not in self.failed]
            free = all(not self.robots[r].task_id and self.robots[r].status in {"idle", "standby"} for r in team)
            if free and team and job.acked >= job.plan.revision and not job.free_since:
                job.free_since = now
            elif not free:
                job.free_since = 0.0

    def on_tick(self, now: float) -> None:
        # Robots of running plans that stopped reporting are treated as failed, unless no
        # robot at all is heard: then the executor is down (restarting), not the robots.
        if self._settling_until and now >= self._settling_until:
            self._settling_until = 0.0
            self._dispatch()
        elif any(j.awaiting is not None and not j.finished for j in self.jobs.values()):
            self._dispatch()  # a reallocation waiting for robots: try again with who is free now
        if now - self._last_tick_at > 2.0:
            # We were frozen (SIGSTOP, a stalled machine): what piled up meanwhile is no stall of the task.
            self._regrace_until = now + 5.0
        self._last_tick_at = now
        if now < self._regrace_until:
            for job in self.jobs.values():
                job.progress_sim = self.sim_clock
        executor_up = now - self.last_heard <= self.silence_timeout
        active = {r for j in self.jobs.values() if j.plan is not None and not j.finished for r in j.plan.robots}
        for robot in active - self.failed:
            # Silent while the executor went on talking about others: robots are published at
            # different rates (a moving one more often), so a stall of the whole executor
            # shorter than the timeout must not make the quieter ones look lost.
            if executor_up and self.last_heard - self.robots[robot].last_seen > self.silence_timeout:
                self._robot_lost(robot, f"silent for {self.silence_timeout:g} s")
        if not executor_up:
            # Back from the silence, count it from when the executor is heard again.
            for robot in active:
                self.robots[robot].last_seen = max(self.robots[robot].last_seen, now - self.silence_timeout / 2)
        for job in list(self.jobs.values()):
            if not job.finished and job.plan is not None:
                self._watch(job, now)
        if self.journal.due(now):
            self.journal.save(self._journal_state(), force=True)
        self._refresh_robots()

    def _watch(self, job: Job, now: float) -> None:
        """Never silently stuck: resend what was not acknowledged or was forgotten; report a task that stalls."""
        assert job.plan is not None
        interval = min(MAX_RESEND_INTERVAL, self.ack_timeout * (2 ** min(job.resends, 4)))
        unacked = job.acked < job.plan.revision and now - job.sent_at >= interval
        forgotten = job.free_since and now - job.free_since >= RECONCILE_AFTER
        if unacked or forgotten:
            why = "no acknowledgement" if unacked else "the executor reports its robots free"
            job.resends += 1
            job.sent_at, job.free_since = now, 0.0
            self.resent += 1
            self.log.warning(
                "plan %s r%d sent again (%s; send %d)", job.task.id, job.plan.revision, why, job.resends + 1
            )
            again = msgspec.structs.replace(job.plan, done=list(job.done), sends=job.resends + 1)
            self.publish(self.keys.plan(job.task.region), again)
            if unacked and job.resends >= STUCK_RESENDS:
                job.stuck = f"plan {job.task.id} not acknowledged after {job.resends + 1} sends"
        if job.progress_sim is None:
            job.progress_sim = self.sim_clock
        bound = STUCK_FACTOR * job.plan.cost + STUCK_SLACK
        if not job.stuck.startswith("task") and self.sim_clock - job.progress_sim > bound:
            job.stuck = f"task {job.task.id} made no progress for {self.sim_clock - job.progress_sim:.0f} sim s"
            self.log.error("%s (bound %.0f); sending it to the fail-safe", job.stuck, bound)
            self._fail(job.task, "stuck", job.stuck)

    def stuck(self) -> list[str]:
        return [j.stuck for j in self.jobs.values() if j.stuck and not j.finished]

    def status(self) -> str:
        stuck = self.stuck()
        if stuck:
            return "stuck: " + "; ".join(stuck)
        running = sum(1 for j in self.jobs.values() if j.plan is not None and not j.finished)
        return f"running {running}, waiting {len(self.queue)}, failed robots {len(self.failed)}"


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--allocator", default="ortools", help="allocator plugin (see `mrta plugins`)")
    parser.add_argument(
        "--silence-timeout",
        type=float,
        default=3.0,
        help="seconds without a robot state before a working robot counts as failed",
    )
    parser.add_argument(
        "--ack-timeout",
        type=float,
        default=ACK_TIMEOUT,
        help=f"seconds to wait for the executor's acknowledgement before a plan is sent again (default {ACK_TIMEOUT:g})",
    )
    parser.add_argument(
        "--plan-deadline",
        type=_deadline,
        default=None,
        metavar="SECONDS|off",
        help=(
            "seconds a plan may take: later, the best plan found is sent with its gap and proven in the background "
            f"(default: the site's [site] plan_deadline, else {anytime.DEFAULT_DEADLINE:g}; off: wait for the proof)"
        ),
    )
    add_state_argument(parser)


def _deadline(text: str) -> float | str:
    """Seconds, or "off" (no deadline); not given (None) means the site's setting."""
    try:
        value = anytime.parse_deadline(text)
    except ValueError as exc:
        raise argparse.ArgumentTypeError(str(exc)) from None
    return "off" if value is None else value


def _moved(position: tuple[float, float], start: np.ndarray) -> bool:
    return bool(np.hypot(position[0] - float(start[0]), position[1] - float(start[1])) > LEFT_AFTER)


def build(world: World, bus: Bus, args: argparse.Namespace) -> Process:
    return AllocateProcess(
        world,
        bus,
        args.id,
        allocator=args.allocator,
        silence_timeout=args.silence_timeout,
        ack_timeout=getattr(args, "ack_timeout", ACK_TIMEOUT),
        state_dir=state_dir_from(getattr(args, "state_dir", None)),
        plan_deadline=_deadline_of(args),
    )


def _deadline_of(args: argparse.Namespace) -> float | str | None:
    """The flag's value for ``AllocateProcess``: not given -> "site", "off" -> None (no deadline)."""
    given = getattr(args, "plan_deadline", None)
    if given is None:
        return "site"
    return None if given == "off" else given
