"""Tree^A (Alg. 3): visits accepted, fleet reuse (one ILP per formula per branch), costs (10)–(11)."""

from __future__ import annotations

import math

import pytest

from mrta.core import ltl, registry
from mrta.core.allocation import AllocationProblem, AllocationResult
from mrta.core.robot_tree import RoboticPlanningTree


class CountingAllocator:
    """The real OR-Tools allocator, counting how often problem (8) is solved."""

    name = "counting"

    def __init__(self) -> None:
        self.inner = registry.create("allocator", "ortools")
        self.problems: list[AllocationProblem] = []

    def solve(self, problem: AllocationProblem) -> AllocationResult:
        self.problems.append(problem)
        return self.inner.solve(problem)


def test_visits_are_accepted_and_stages_partitioned(chemlab) -> None:
    tree = RoboticPlanningTree(chemlab, registry.create("allocator", "ortools"))
    plan = tree.plan("F(p7 & F p1)", {"carry_water": 5.0})
    assert plan.feasible and plan.visits == ("p7", "p1")
    assert ltl.translate(plan.formula).accepts(plan.visits)
    assert [s.stage for s in plan.path] == ["pre", "pre", "suf", "end"]
    assert plan.stages == {"pre": [0, 1, 2], "suf": [3]}
    assert plan.robot_ids == ("r7",) and plan.capabilities == ({"carry_water": 5.0},)


def test_strict_next_formula(chemlab) -> None:
    tree = RoboticPlanningTree(chemlab, registry.create("allocator", "ortools"))
    plan = tree.plan("F(p5 & X(p4 & X p2))", {"carry_water": 3.0})
    assert plan.visits == ("p5", "p4", "p2")


def test_fleet_reuse_one_ilp_per_formula_branch_and_memo(chemlab) -> None:
    counting = CountingAllocator()
    tree = RoboticPlanningTree(chemlab, counting)
    plan = tree.plan("F(p6 & F(p7 & F p1))", {"carry_water": 5.0})
    # Every branch starts at p6 (the only first task of this formula): one ILP, reused at p7 and p1.
    assert len(counting.problems) == 1 and counting.problems[0].region == "p6"
    assert plan.ilp_calls == 1
    again = tree.plan("F(p6 & F(p7 & F p1))", {"carry_water": 5.0})
    assert len(counting.problems) == 1 and again.ilp_calls == 0 and tree.stats.ilp_memo_hits >= 1
    # A declarative formula has two possible first tasks: one ILP per branch start.
    tree.plan("F p2 & F p4", {"carry_water": 2.0})
    assert sorted(p.region for p in counting.problems[1:]) == ["p2", "p4"]


def test_cost_is_makespan_along_the_branch(chemlab) -> None:
    tree = RoboticPlanningTree(chemlab, registry.create("allocator", "ortools"))
    plan = tree.plan("F(p6 & F(p7 & F p1))", {"carry_water": 9.0})
    fleet = tree.fleet
    idx = list(plan.robots)
    centres = {r: chemlab.region(r).center for r in ("p6", "p7", "p1")}
    first = max(fleet.travel_times(centres["p6"])[idx])
    hop = lambda a, b: math.dist(centres[a], centres[b]) / min(fleet.speeds[idx])  # noqa: E731
    expected = first + hop("p6", "p7") + hop("p7", "p1")
    assert plan.cost == pytest.approx(expected)
    assert [s.cost for s in plan.path][-1] == pytest.approx(expected)
    assert sum(fleet.capabilities_of(i).get("carry_water", 0) for i in idx) >= 9.0


def test_cheapest_leaf_is_chosen(chemlab) -> None:
    # Either order is allowed; the cheaper makespan must win (12).
    tree = RoboticPlanningTree(chemlab, registry.create("allocator", "ortools"))
    both = tree.plan("F(p3 & F p1) | F(p1 & F p3)", {"carry_water": 3.0})
    one = tree.plan("F(p3 & F p1)", {"carry_water": 3.0})
    other = tree.plan("F(p1 & F p3)", {"carry_water": 3.0})
    assert both.cost == pytest.approx(min(one.cost, other.cost))


def test_infeasible_allocation_is_explained(chemlab) -> None:
    tree = RoboticPlanningTree(chemlab, registry.create("allocator", "ortools"))
    plan = tree.plan("F(p7 & F p1)", {"carry_water": 40.0})
    assert not plan.feasible and plan.visits == ()
    assert "needs carry_water 40, the fleet has 15" in plan.message
    assert plan.shortfalls[0].needed == 40.0 and plan.shortfalls[0].available == 15.0
