"""The allocation process (Robot Module): verified tasks → allocation plans.

Each task goes through the robotic planning tree over the robots that are free now,
standing where they last reported. A task the free robots cannot cover waits until
robots come free; a task the whole working fleet cannot cover goes back to inference
as ``TaskFailed`` with the exact shortfall.

Reallocation (paper Fig. 6(c)): when a robot of a running plan fails or goes silent,
the unfinished part of the task — the visits its team had not made yet — is planned
again over the surviving team plus the free robots, and published as the next
``revision`` of the same task's plan.

After a restart the process asks the simulator which plans are running and the
inference process which tasks are open, so no task is lost or served twice.
"""

from __future__ import annotations

import argparse
import time
from collections import deque
from dataclasses import dataclass, field

import numpy as np

from mrta.core import logistics, registry
from mrta.core.fleet import Fleet, fleet_of
from mrta.core.robot_tree import RoboticPlanningTree, RobotPlan
from mrta.core.world import World
from mrta.runtime import messages as m
from mrta.runtime.bus.base import Bus
from mrta.runtime.process import Process
from mrta.runtime.security.trust import refuse, task_refusal


@dataclass
class Job:
    task: m.VerifiedTask
    plan: m.AllocationPlan | None = None
    done: list[str] = field(default_factory=list)
    finished: bool = False
    waiting_since: float = 0.0


@dataclass
class RobotView:
    position: tuple[float, float]
    status: str = "idle"
    task_id: str = ""
    last_seen: float = 0.0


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
    ) -> None:
        super().__init__(world, bus, process_id)
        self.allocator = registry.create("allocator", allocator)
        self.fleet = fleet_of(world)
        self.silence_timeout = silence_timeout
        self.jobs: dict[str, Job] = {}
        self.queue: deque[str] = deque()
        now = time.monotonic()
        self.robots: dict[str, RobotView] = {
            rid: RobotView(position=(float(p[0]), float(p[1])), last_seen=now)
            for rid, p in zip(self.fleet.ids, self.fleet.positions, strict=True)
        }
        self.failed: set[str] = set()

    def on_setup(self) -> None:
        k = self.keys
        self.listen(k.task(), {m.VerifiedTask: self.on_task})
        self.listen(k.robot_state(), {m.RobotState: self.on_robot_state})
        self.listen(k.robot_failure(), {m.RobotFailure: self.on_robot_failure})
        self.listen(k.progress(), {m.ExecutionProgress: self.on_progress})
        self._recover()

    def _recover(self) -> None:
        """Pick up running plans and open tasks (after a restart; harmless on a fresh start).

        Plans first, then the simulator's robot states: the states are the truth about the
        fleet, and applied after the plans they reallocate a recovered plan whose robot the
        simulator reports failed (applied before, there was no job yet to reallocate).
        """
        for sample in self.bus.query(self.keys.plan(), timeout=1.0):
            plan = self.decoder.decode(sample.payload, sample.key)
            if isinstance(plan, m.AllocationPlan) and plan.task_id not in self.jobs:
                task = m.VerifiedTask(
                    id=plan.task_id,
                    violation_id="",
                    region=plan.region,
                    formula=plan.formula,
                    issue=plan.issue,
                    required=plan.issue.to_issue().required(self.world),
                )
                self.jobs[plan.task_id] = Job(task=task, plan=plan, done=list(plan.done))
        states = [
            (msg, sample.key)
            for sample in self.bus.query(self.keys.robot_state(), timeout=1.0)
            if isinstance(msg := self.decoder.decode(sample.payload, sample.key), m.RobotState)
        ]
        # Failed robots last, so a reallocation plans with every working robot where it stands.
        for msg, key in sorted(states, key=lambda item: item[0].status == "failed"):
            self.on_robot_state(msg, key)
        for sample in self.bus.query(self.keys.task(), timeout=1.0):
            task = self.decoder.decode(sample.payload, sample.key)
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
        if task.id in self.jobs:
            return  # a repeat (recovery query and live publication can both deliver it)
        # Defence in depth: verified again here, whoever published it.
        refusal = task_refusal(self.world, task)
        if refusal is not None:
            refuse(self.decoder, f"task {task.id}", key, refusal)
            return
        self.jobs[task.id] = Job(task=task, waiting_since=time.monotonic())
        self.queue.append(task.id)
        self._dispatch()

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
        index = [self.fleet.ids.index(r) for r in ids]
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
        tree = RoboticPlanningTree(self.world, self.allocator, fleet=self._subfleet(candidates))
        # A new task's plan respects the site's ordering rules (formula ∧ rules); a
        # reallocation replans the rest of a plan that already did.
        if task is None:
            return tree.plan(formula, required)
        rules = logistics.site_rules(self.world, task.state or self.world.initial_state(), task.issue.to_issue())
        return tree.plan(formula, required, rules=rules)

    def _dispatch(self) -> None:
        """Serve waiting tasks in arrival order with the robots free now."""
        for task_id in list(self.queue):
            job = self.jobs[task_id]
            working = [r for r in self.fleet.ids if r not in self.failed]
            free = [r for r in working if r not in self._busy()]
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
                self.publish(
                    self.keys.task_failed(task_id),
                    m.TaskFailed(
                        task_id=task_id,
                        violation_id=job.task.violation_id,
                        region=job.task.region,
                        reason="infeasible",
                        detail=detail,
                        formula=job.task.formula,
                    ),
                )
            # else: feasible once robots come free; stays queued.

    def _publish_plan(self, job: Job, plan: RobotPlan, revision: int, done: list[str], reason: str) -> None:
        task = job.task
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
        )
        job.plan, job.done = out, list(done)
        # Silence is counted from the assignment: a robot is lost when it says nothing for
        # the timeout *while it has this task*, not because it was quiet while idle.
        now = time.monotonic()
        for rid in out.robots:
            view = self.robots[rid]
            view.last_seen = max(view.last_seen, now)
        self.publish(self.keys.plan(task.id), out)
        self.log.info(
            "plan %s r%d: %s with %s (makespan %.1f)",
            task.id,
            revision,
            " → ".join(out.visits),
            ", ".join(out.robots),
            out.cost,
        )

    # --- execution feedback ------------------------------------------------------------
    def on_progress(self, p: m.ExecutionProgress, _key: str) -> None:
        job = self.jobs.get(p.task_id)
        if job is None:
            return
        if p.status == "visited":
            job.done = list(p.visited)
        elif p.status in {"completed", "aborted"}:
            job.finished = True
            self._dispatch()

    def on_robot_state(self, s: m.RobotState, _key: str) -> None:
        view = self.robots.get(s.robot)
        if view is None:
            return
        view.position, view.status, view.task_id, view.last_seen = s.position, s.status, s.task_id, time.monotonic()
        if s.status == "failed" and s.robot not in self.failed:
            self._robot_lost(s.robot, "reported failed")
        elif s.status != "failed" and s.robot in self.failed:
            # The simulator is the authority on a robot's status: any later working state
            # (repaired, or heard again after a silence) clears the failure. A robot still on
            # a task stays out of new plans through ``_busy`` until the simulator frees it.
            self.failed.discard(s.robot)
            self._dispatch()
        elif not s.task_id and s.status in {"idle", "standby"} and self.queue:
            self._dispatch()

    def on_robot_failure(self, f: m.RobotFailure, _key: str) -> None:
        if f.robot in self.robots and f.robot not in self.failed:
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
        remaining = full[len(done) :] if full[: len(done)] == done else [v for v in full if v not in done]
        if not remaining:
            return
        survivors = [r for r in job.plan.robots if r not in self.failed]
        free = [r for r in self.fleet.ids if r not in self.failed and r not in self._busy()]
        candidates = survivors + [r for r in free if r not in survivors]
        formula = sequence_formula(remaining)
        plan = self._plan(formula, job.task.required, candidates) if candidates else None
        self.log.warning("robot %s lost on %s (%s); reallocating %s", robot, job.task.id, why, " → ".join(remaining))
        if plan is None or not plan.feasible:
            # Not coverable now: hand the task back to inference and let the executor stop it.
            job.finished = True
            self.publish(
                self.keys.task_failed(job.task.id),
                m.TaskFailed(
                    task_id=job.task.id,
                    violation_id=job.task.violation_id,
                    region=job.task.region,
                    reason="infeasible",
                    detail=(plan.message if plan is not None else "no robot left"),
                    formula=job.task.formula,
                ),
            )
            return
        self._publish_plan(job, plan, revision=job.plan.revision + 1, done=done, reason=f"reallocation: {robot} {why}")

    def on_tick(self, now: float) -> None:
        # Robots of running plans that stopped reporting are treated as failed.
        active = {r for j in self.jobs.values() if j.plan is not None and not j.finished for r in j.plan.robots}
        for robot in active - self.failed:
            if now - self.robots[robot].last_seen > self.silence_timeout:
                self._robot_lost(robot, f"silent for {self.silence_timeout:g} s")

    def status(self) -> str:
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


def build(world: World, bus: Bus, args: argparse.Namespace) -> Process:
    return AllocateProcess(world, bus, args.id, allocator=args.allocator, silence_timeout=args.silence_timeout)
