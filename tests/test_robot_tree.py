"""Tree^A (Alg. 3): visits accepted, fleet reuse (one ILP per formula per branch), costs (10)–(11)."""

from __future__ import annotations

import itertools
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
    # At most one ILP per first task of a branch (p6, or a detour to p7 or p1 first, which
    # would pick another team; solved only if its lower bound can still win), reused for
    # every later node of the branch: never one per node.
    regions = [p.region for p in counting.problems]
    assert "p6" in regions and len(regions) == len(set(regions)) <= 3
    assert plan.ilp_calls == len(regions) and plan.visits == ("p6", "p7", "p1")
    again = tree.plan("F(p6 & F(p7 & F p1))", {"carry_water": 5.0})
    assert len(counting.problems) == len(regions) and again.ilp_calls == 0 and tree.stats.ilp_memo_hits >= 1
    # A declarative formula has two possible first tasks: at most one ILP per branch start.
    tree.plan("F p2 & F p4", {"carry_water": 2.0})
    later = [p.region for p in counting.problems[len(regions) :]]
    assert later and set(later) <= {"p2", "p4"} and len(later) == len(set(later))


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


# --- exactness against brute force ---------------------------------------------------------


def test_the_nearer_branch_of_a_disjunction_wins(chemlab) -> None:
    """The issue's case: one robot at (5, 2.5), speed 1; p6 is nearer, but p7 leaves it nearer p1."""
    import msgspec

    lone = msgspec.structs.replace(chemlab.robots[0], position=(5.0, 2.5), speed=1.0)
    world = msgspec.structs.replace(chemlab, robots=[lone])
    tree = RoboticPlanningTree(world, registry.create("allocator", "ortools"))
    plan = tree.plan("F(p7 & F p1) | F(p6 & F p1)", {"carry_water": 1.0})
    assert plan.visits == ("p7", "p1") and plan.cost == pytest.approx(7.74, abs=0.005)


def _brute_force(tree: RoboticPlanningTree, formula: str, need: dict[str, float], max_len: int) -> float:
    """The cheapest visit word (up to ``max_len`` visits) Spot accepts, costed by (8), (10)–(11) directly."""
    aut = ltl.translate(formula)
    props = aut.alphabet
    best = math.inf
    fleet = tree.fleet

    def cost(word: tuple[str, ...]) -> float:
        alloc = tree.allocate(word[0], need)  # the team: ILP (8) at the first task node
        team = list(alloc.chosen)
        total = float(max(tree.start_times(word[0])[team]))
        slowest = float(min(fleet.speeds[team]))
        for a, b in itertools.pairwise(word):
            total += math.dist(tree.world.region(a).center, tree.world.region(b).center) / slowest
        return total

    def alive(states: set[int], region: str) -> set[int]:
        letter = aut.letter_of(region)
        return {d for s in states for d in aut.successors[s][letter]}

    # Depth-first over words, pruning prefixes no run can read; Spot decides acceptance of each.
    stack: list[tuple[tuple[str, ...], set[int]]] = [((), {aut.initial})]
    while stack:
        word, states = stack.pop()
        if word and aut.accepts(word):
            best = min(best, cost(word))
        if len(word) < max_len:
            for region in props:
                nxt = alive(states, region)
                if nxt:
                    stack.append(((*word, region), nxt))
    return best


def _random_world(chemlab, rng):
    import msgspec

    robots = []
    for i in range(rng.randint(1, 3)):
        caps = {"carry_water": float(rng.randint(1, 4))}
        robots.append(
            msgspec.structs.replace(
                chemlab.robots[0],
                id=f"b{i}",
                position=(rng.uniform(0, 16), rng.uniform(0, 10)),
                speed=rng.choice([0.5, 1.0, 1.5]),
                capabilities=caps,
            )
        )
    return msgspec.structs.replace(chemlab, robots=robots)


TEMPLATES = (
    "F({a} & F {d}) | F({b} & F {d})",
    "(F({a} & F {d}) | F({b} & F {d})) & F({c} & F {d})",
    "F({a} & F({b} & F {d})) | F({c} & F {d})",
    "F {a} & F {b} & F {d}",
    "F({a} & F {d}) & (!{d} U {b})",
    "F({d} & F({a} | {b}))",
)


def test_plans_match_brute_force_on_random_disjunctive_instances(chemlab) -> None:
    import random

    rng = random.Random(12)
    regions = [r.id for r in chemlab.regions]
    checked = 0
    for trial in range(60):
        world = _random_world(chemlab, rng)
        a, b, c, d = rng.sample(regions, 4)
        formula = TEMPLATES[trial % len(TEMPLATES)].format(a=a, b=b, c=c, d=d)
        need = {"carry_water": float(rng.randint(1, 3))}
        tree = RoboticPlanningTree(world, registry.create("allocator", "ortools"))
        if sum(r.capabilities["carry_water"] for r in world.robots) < need["carry_water"]:
            continue
        plan = tree.plan(formula, need)
        expected = _brute_force(tree, formula, need, max_len=5)
        assert plan.feasible and plan.cost == pytest.approx(expected), (formula, plan.visits, need)
        assert ltl.translate(formula).accepts(plan.visits)
        checked += 1
    assert checked >= 40


def test_plans_with_site_rules_match_brute_force_on_the_rule_automaton() -> None:
    from mrta.core import logistics
    from mrta.core.issue import describe
    from mrta.core.loader import load_world

    from .conftest import EXAMPLES

    world = load_world(EXAMPLES / "greenhouse" / "world.toml")
    state = world.initial_state()
    tree = RoboticPlanningTree(world, registry.create("allocator", "ortools"))
    for region, formula in (
        ("bed", "F(tank & F bed)"),
        ("bench", "F(store & F bench) | F(bench & F(shed & F(store & F bench)))"),
    ):
        issue = describe(world, state, region)
        rules = logistics.site_rules(world, state, issue)
        need = issue.required(world)
        plan = tree.plan(formula, need, rules=rules)
        executed = f"({formula}) & {logistics.rules_formula(logistics.binding(rules, ltl.propositions(formula)))}"
        assert plan.cost == pytest.approx(_brute_force(tree, executed, need, max_len=5)), formula
