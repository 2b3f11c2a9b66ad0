"""The offline loop: the whole of Alg. 1 without a bus (``mrta solve``).

The resource planning tree verifies the environment LTL; each region it finds broken on
a branch is repaired there and then: inference proposes a verified robot formula, the
robotic planning tree allocates a fleet and orders the visits, and the offline execution
model (``logistics.apply``) moves the resources on that branch's state. The robots move
too (Alg. 1 line 9 returns the updated robot system): each repair allocates from where
earlier repairs on its branch left the robots, and its allocated robots then stand at the
last region of its visit sequence. When the fleet cannot cover the amount, that
infeasibility goes back to inference as feedback with the rejected formula (section
III-D), a bounded number of times.
"""

from __future__ import annotations

import time
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any, Protocol, cast

from mrta.core import logistics, registry
from mrta.core.issue import Issue, State, describe
from mrta.core.resource_tree import HOME, Positions, Repair, ResourcePlan, ResourcePlanningTree, involved_key
from mrta.core.robot_tree import RoboticPlanningTree, RobotPlan
from mrta.core.verdict import EnvironmentVerdict, environment_verdict
from mrta.core.world import World

MODULES = ("environment", "inference", "allocation", "execution")


class InferenceOutcome(Protocol):
    """The part of ``mrta.core.inference.InferenceResult`` the loop reads."""

    @property
    def ok(self) -> bool: ...
    @property
    def formula(self) -> str | None: ...
    @property
    def regenerations(self) -> int: ...
    @property
    def from_library(self) -> bool: ...


class InferenceLike(Protocol):
    def infer(
        self, state: State, region: str, feedback: Sequence[str] = (), rejected: Sequence[str] = ()
    ) -> InferenceOutcome: ...


class CachedInference:
    """Memoises inference on (region, the resource values involved, feedback, rejected).

    Robot positions are not part of the key: inference reads only the resource state
    (allocation feedback depends on capability totals, not on where robots stand).

    Benchmarks share one across repeats so the timed region is the tree search, as in
    the paper, which reports inference time separately.
    """

    def __init__(self, world: World, inner: InferenceLike) -> None:
        self.world = world
        self.inner = inner
        self._memo: dict[tuple[Any, ...], InferenceOutcome] = {}
        self.calls = 0

    def infer(
        self, state: State, region: str, feedback: Sequence[str] = (), rejected: Sequence[str] = ()
    ) -> InferenceOutcome:
        key = (involved_key(self.world, state, region), tuple(feedback), tuple(rejected))
        hit = self._memo.get(key)
        if hit is None:
            self.calls += 1
            hit = self.inner.infer(state, region, feedback=feedback, rejected=rejected)
            self._memo[key] = hit
        return hit


@dataclass(frozen=True)
class RepairRecord:
    """One repair on the chosen path: issue, formula, robots, visits, what moved."""

    region: str
    issue: Issue
    required: dict[str, float]
    formula: str
    plan: RobotPlan
    moves: tuple[tuple[str, str, str, float], ...]
    attempts: int  # inference calls, including those after allocation feedback
    regenerations: int
    from_library: bool
    feedback: tuple[str, ...] = ()
    positions: Positions = ()  # where the fleet stood when the repair started (moved robots only)

    @property
    def cost(self) -> float:
        return float(self.plan.cost)


@dataclass
class SolveReport:
    world: World
    plan: ResourcePlan
    timings: dict[str, float]
    failures: list[str] = field(default_factory=list)

    @property
    def repairs(self) -> list[RepairRecord]:
        return [r.detail for r in self.plan.repairs if isinstance(r.detail, RepairRecord)]

    @property
    def verdict(self) -> EnvironmentVerdict:
        """The environment LTL's verdict on the chosen branch's final readings (``core/verdict.py``)."""
        return environment_verdict(self.world, self.plan, self.plan.final, self.failures)

    @property
    def satisfied(self) -> bool:
        """A lasso was verified and every region it inspects meets its thresholds at the end."""
        return self.verdict.verified


class Solver:
    """Builds the repair callback of Tree^M from an inference and a robotic planning tree."""

    def __init__(
        self, world: World, inference: InferenceLike, robot_tree: RoboticPlanningTree, allocation_retries: int = 2
    ) -> None:
        self.world = world
        self.inference = inference
        self.robot_tree = robot_tree
        self.allocation_retries = allocation_retries
        self.timings = dict.fromkeys(MODULES, 0.0)
        self.failures: list[str] = []

    def repair(self, state: State, region: str, positions: Positions = HOME) -> Repair | None:
        """Repair ``region`` on ``state`` with the robots standing at ``positions`` (default: home)."""
        issue = describe(self.world, state, region)
        if issue is None:
            return None
        required = issue.required(self.world)
        rules = logistics.site_rules(self.world, state, issue)
        feedback: tuple[str, ...] = ()
        rejected: tuple[str, ...] = ()
        attempts = regenerations = 0
        from_library = False
        for _ in range(self.allocation_retries + 1):
            t0 = time.perf_counter()
            result = self.inference.infer(state, region, feedback=feedback, rejected=rejected)
            t1 = time.perf_counter()
            self.timings["inference"] += t1 - t0
            attempts += 1
            regenerations += result.regenerations
            from_library = from_library or result.from_library
            if not result.ok or result.formula is None:
                self.failures.append(f"inference gave up on {region}: {_reason(result)}")
                return None
            # Robots execute formula ∧ the site's ordering rules (the planner adds the key, the pump).
            plan = self.robot_tree.plan(result.formula, required, positions, rules=rules)
            self.timings["allocation"] += time.perf_counter() - t1
            if plan.feasible:
                break
            # Section III-D: physical infeasibility is verification feedback, not the end.
            feedback += (f"allocation infeasible: {plan.message}",)
            rejected += (result.formula,)
        else:
            self.failures.append(f"no allocatable task for {region}: {feedback[-1]}")
            return None
        t2 = time.perf_counter()
        outcome = logistics.apply(self.world, state, issue, plan.visits)
        changes = _changes(state, outcome.state)
        self.timings["execution"] += time.perf_counter() - t2
        record = RepairRecord(
            region=region,
            issue=issue,
            required=required,
            formula=plan.formula,
            plan=plan,
            moves=tuple(outcome.moves),
            attempts=attempts,
            regenerations=regenerations,
            from_library=from_library,
            feedback=feedback,
            positions=tuple(positions),
        )
        return Repair(region=region, cost=plan.cost, changes=changes, issue=issue, detail=record, moved=plan.moved)


def _reason(result: InferenceOutcome) -> str:
    fail_safe = getattr(result, "fail_safe", None)
    return str(getattr(fail_safe, "message", "")) or "no verified formula"


def _changes(before: State, after: Mapping[str, Mapping[str, float]]) -> dict[str, dict[str, float]]:
    """The cells ``apply`` changed, as absolute amounts (so they replay on any branch state)."""
    out: dict[str, dict[str, float]] = {}
    for region, cells in after.items():
        old = before.get(region, {})
        diff = {r: float(v) for r, v in cells.items() if old.get(r) != v}
        if diff:
            out[region] = diff
    return out


def make_inference(
    world: World,
    backend: str = "symbolic",
    prompt_set: str = "default",
    max_regenerations: int = 3,
    library: Any = None,
) -> InferenceLike:
    from mrta.core.inference import Inference  # the Inference Module, imported when first needed

    made = Inference(
        world, backend=backend, prompt_set=prompt_set, max_regenerations=max_regenerations, library=library
    )
    return cast(InferenceLike, made)


def solve(
    world: World,
    backend: str = "symbolic",
    allocator: str = "ortools",
    max_regenerations: int = 3,
    prompt_set: str = "default",
    library: Any = None,
    state: State | None = None,
    suffix_cycles: int | None = None,
    inference: InferenceLike | None = None,
    allocation_retries: int = 2,
) -> SolveReport:
    """Verify ``world``'s environment LTL, repairing every broken region found on the way."""
    started = time.perf_counter()
    inf = inference or make_inference(world, backend, prompt_set, max_regenerations, library)
    robot_tree = RoboticPlanningTree(world, registry.create("allocator", allocator))
    solver = Solver(world, inf, robot_tree, allocation_retries=allocation_retries)
    tree = ResourcePlanningTree(world, repair=solver.repair, suffix_cycles=suffix_cycles)
    plan = tree.search(state)
    total = time.perf_counter() - started
    timings = dict(solver.timings)
    timings["environment"] = max(0.0, total - sum(timings.values()))
    timings["total"] = total
    failures = list(dict.fromkeys([*solver.failures, *plan.failures]))
    return SolveReport(world=world, plan=plan, timings=timings, failures=failures)


def _num(value: float) -> float | int:
    return int(value) if float(value).is_integer() else round(float(value), 9)


def report_json(report: SolveReport) -> dict[str, Any]:
    """The ``mrta solve --json`` document (checked by an independent tool; keep keys stable)."""
    world, plan = report.world, report.plan
    repairs = []
    for record in report.repairs:
        p = record.plan
        repairs.append(
            {
                "region": record.region,
                "broken": {r: _num(abs(a)) for r, a in record.issue.broken.items()},
                "deficits": {r: _num(a) for r, a in record.issue.deficits.items()},
                "surpluses": {r: _num(a) for r, a in record.issue.surpluses.items()},
                "required": {c: _num(a) for c, a in record.required.items()},
                "formula": record.formula,
                "allocation": [
                    {
                        "robot": rid,
                        "capabilities": {c: _num(v) for c, v in caps.items()},
                        "from": start,  # region it starts from (where an earlier repair left it), or "home"
                        "start": [_num(x), _num(y)],
                    }
                    for rid, caps, start, (x, y) in zip(
                        p.robot_ids, p.capabilities, p.starts, p.start_points, strict=True
                    )
                ],
                "visits": list(p.visits),
                "cost": round(p.cost, 6),
                "objective": round(p.objective, 6),
                "solver": p.solver,
                "attempts": record.attempts,
                "regenerations": record.regenerations,
                "from_library": record.from_library,
                "feedback": list(record.feedback),
                "moves": [{"from": a, "to": b, "resource": r, "amount": _num(x)} for a, b, r, x in record.moves],
            }
        )
    verdict = report.verdict
    # The requirements the verified run inspects (every watched region when there is none).
    required = verdict.inspected if verdict.verified else tuple(world.proposition_of_region)
    return {
        "site": world.site.name,
        "formula": world.environment.ltl,
        "suffix_cycles": plan.suffix_cycles,
        "satisfied": verdict.verified,
        "path": [{"state": n.state, "region": n.region, "stage": n.stage} for n in plan.path],
        "stages": plan.stages,
        "repairs": repairs,
        "cost": round(plan.cost, 6) if plan.satisfied else None,
        "final": {r: {k: _num(v) for k, v in cells.items()} for r, cells in plan.final.items()},
        "thresholds": {
            region: {r: _num(v) for r, v in world.region(region).thresholds.items() if v}
            for region in world.proposition_of_region
            if region in required
        },
        # Watched regions broken at the end that the verified run never inspects (not required).
        "unrequired": {r: {k: _num(v) for k, v in cells.items()} for r, cells in verdict.unrequired.items()},
        "timings": {k: round(v, 6) for k, v in report.timings.items()},
        "failures": list(dict.fromkeys([*report.failures, *verdict.reasons])),
        "stats": {
            "expanded": plan.stats.expanded,
            "generated": plan.stats.generated,
            "repair_calls": plan.stats.repair_calls,
        },
    }
