"""Anytime planning for the allocation process: a plan within a deadline, the proof behind it.

An exact allocation ends in a branch and bound whose time varies from one instance to
the next by 10x or more. A live site cannot wait for it: every region's plan would queue
behind one region's proof. So the allocation process plans each task with a *budget*:

* ``Budgeted`` gives every ILP of one plan what is left of the plan's deadline
  (``time_limit_s`` of the allocator; a spent budget makes the cover solver answer with
  its first incumbent, the LP rounded up and improved, and its proven gap). When every
  ILP is proven optimal in time, the plan is the exact one; otherwise the plan carries
  the largest relative gap of its ILPs, in the plan message, the log and the run summary.
* ``Prover`` re-plans such a task exactly (no time limit, its own allocator) on one
  worker thread, from the same robots at the same positions, and hands the exact plan
  back to the process thread (``Process.post``). There the allocation process revises
  the plan when the exact team is better and the robots have not left yet.

OR-Tools' CP-SAT and HiGHS run their search without holding the GIL, so the process
thread keeps serving other regions while a proof runs.
"""

from __future__ import annotations

import logging
import queue
import threading
import time
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from typing import Any

from mrta.core.allocation import AllocationProblem, AllocationResult, Allocator
from mrta.core.fleet import Fleet
from mrta.core.logistics import SiteRule
from mrta.core.robot_tree import RoboticPlanningTree, RobotPlan
from mrta.core.world import World

DEFAULT_DEADLINE = 0.3  # seconds one plan may take before it is answered with its gap
log = logging.getLogger("mrta.allocate")


def parse_deadline(text: str) -> float | None:
    """``--plan-deadline``: seconds (>= 0), or ``off`` to wait for every proof (no deadline)."""
    if text.strip().lower() in {"off", "none"}:
        return None
    try:
        value = float(text)
    except ValueError:
        raise ValueError(f"--plan-deadline {text!r}: give seconds (e.g. 0.3) or 'off'") from None
    if not 0.0 <= value <= 3600.0:
        raise ValueError(f"--plan-deadline {text!r}: seconds between 0 and 3600, or 'off'")
    return value


class Budgeted:
    """An allocator whose solves share one plan's deadline; it remembers the worst gap among them.

    ``begin()`` starts a plan's budget. Allocators without ``time_limit_s`` (the greedy
    one answers at once anyway) are called as they are.
    """

    def __init__(self, inner: Allocator, seconds: float | None) -> None:
        self.inner = inner
        self.name = inner.name
        self.seconds = seconds
        self.until: float | None = None
        self.gap = 0.0

    def begin(self) -> None:
        self.until = None if self.seconds is None else time.monotonic() + self.seconds
        self.gap = 0.0

    def solve(self, problem: AllocationProblem) -> AllocationResult:
        if self.until is not None and hasattr(self.inner, "time_limit_s"):
            self.inner.time_limit_s = max(0.0, self.until - time.monotonic())
        result = self.inner.solve(problem)
        self.gap = max(self.gap, float(result.gap))
        return result

    def team_bounds(self, problem: AllocationProblem) -> Any:
        ask = getattr(self.inner, "team_bounds", None)
        return ask(problem) if ask is not None else None

    def warm_up(self) -> None:
        getattr(self.inner, "warm_up", lambda: None)()


@dataclass(frozen=True)
class Proof:
    """A plan published with a gap, to be planned again exactly from the same robots and positions."""

    task_id: str
    revision: int
    fleet: Fleet  # the candidate robots where they stood when the plan was made
    formula: str
    required: Mapping[str, float]
    rules: Sequence[SiteRule] | None
    cost: float  # of the published plan: makespan, then summed travel time
    objective: float
    gap: float
    started: float  # wall monotonic at the first plan


class Prover:
    """One worker thread that proves the plans published with a gap, one at a time, with its own allocator."""

    def __init__(
        self,
        world: World,
        make_allocator: Callable[[], Allocator],
        deliver: Callable[[Proof, RobotPlan, float], None],
        wanted: Callable[[Proof], bool],
    ) -> None:
        self.world = world
        self.allocator = make_allocator()  # never shared with the process thread
        self.deliver = deliver
        self.wanted = wanted
        self.proofs: queue.Queue[Proof | None] = queue.Queue()
        self.thread: threading.Thread | None = None
        self.done = 0

    def submit(self, proof: Proof) -> None:
        if self.thread is None:
            self.thread = threading.Thread(target=self._run, name="allocate-prover", daemon=True)
            self.thread.start()
        self.proofs.put(proof)

    def close(self) -> None:
        if self.thread is not None:
            self.proofs.put(None)

    def _run(self) -> None:
        while (proof := self.proofs.get()) is not None:
            if not self.wanted(proof):
                continue  # revised or ended meanwhile: nothing to prove any more
            t0 = time.monotonic()
            try:
                tree = RoboticPlanningTree(self.world, self.allocator, fleet=proof.fleet)
                plan = (
                    tree.plan(proof.formula, proof.required)
                    if proof.rules is None
                    else tree.plan(proof.formula, proof.required, rules=proof.rules)
                )
            except Exception:  # a bug here must not end the worker: the plan stands with its gap
                log.exception("proving the plan of %s failed", proof.task_id)
                continue
            self.done += 1
            self.deliver(proof, plan, time.monotonic() - t0)


def better(plan: RobotPlan, proof: Proof) -> bool:
    """Is the exact plan better than the one published: a shorter makespan, or as short and less travel?"""
    tol = 1e-9 * max(1.0, abs(proof.cost))
    if plan.cost < proof.cost - tol:
        return True
    return abs(plan.cost - proof.cost) <= tol and plan.objective < proof.objective - 1e-9 * max(1.0, proof.objective)
