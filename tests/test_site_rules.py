"""Site rules are the system's job (SPEC §4, check 3): verified on formula ∧ rules ∧ mutex, enforced by Tree^A.

At the greenhouse the tank may be used only after the pump station, and the fertiliser
store only after the tool shed (where its key is); at the warehouse the storeroom only
after the key cabinet. Formulas as people and models write them — nested ``F`` without
``W`` guards — are accepted, and the plans actually executed visit the rule regions
first; formulas that miss a source, an acceptor, the region or the order are rejected.
"""

from __future__ import annotations

import json

import pytest

from mrta.core import logistics, ltl, registry
from mrta.core.issue import describe
from mrta.core.loader import load_world
from mrta.core.robot_tree import RoboticPlanningTree
from mrta.core.verify import verify

from .conftest import EXAMPLES, WAREHOUSE

GREENHOUSE = EXAMPLES / "greenhouse" / "world.toml"

# region -> (correct formulas without guards, wrong formulas)
GREENHOUSE_CASES = {
    "bed": (
        [
            "F(pump & F(tank & F bed))",
            "F(tank & F bed)",
            "<>(tank && <> bed)",
            "F(tank & F(pump & F bed))",
            "F(tank & X bed)",
        ],
        ["F(bed & F tank)", "F(pump & F bed)", "F bed", "F(pump & X bed)", "G F(tank & F bed)"],
    ),
    "bench": (
        ["F(shed & F(store & F bench))", "F(store & F bench)", "F(store & F bench) | F(shed & F(store & F bench))"],
        ["F(shed & F bench)", "F(bench & F store)", "F(store & F bench) & G !shed"],
    ),
    "trays": (["F(trays & F sump)"], ["F(sump & F trays)", "F(trays & F tank)"]),
}


@pytest.fixture(scope="module")
def greenhouse():
    return load_world(GREENHOUSE)


def _before(visits: tuple[str, ...], first: str, then: str) -> bool:
    """Every visit to ``then`` comes after some visit to ``first``."""
    return then not in visits or (first in visits and visits.index(first) < visits.index(then))


def _obeys(visits: tuple[str, ...], rules: list[logistics.SiteRule]) -> bool:
    return all(_before(visits, r.visit, t) for r in rules for t in r.targets)


@pytest.mark.parametrize("region", sorted(GREENHOUSE_CASES))
def test_greenhouse_correct_formulas_are_accepted_and_executed_within_the_rules(greenhouse, region):
    state = greenhouse.initial_state()
    issue = describe(greenhouse, state, region)
    assert issue is not None
    tree = RoboticPlanningTree(greenhouse, registry.create("allocator", "ortools"))
    rules = logistics.site_rules(greenhouse, state, issue)
    for formula in GREENHOUSE_CASES[region][0]:
        verdict = verify(greenhouse, state, issue, formula)
        assert verdict.ok, (formula, verdict.reasons)
        plan = tree.plan(formula, issue.required(greenhouse), rules=rules)
        assert plan.feasible, plan.message
        assert ltl.translate(formula).accepts(plan.visits)  # the formula holds on the executed visits ...
        assert _obeys(plan.visits, rules), (formula, plan.visits)  # ... and so do the rules
        outcome = logistics.apply(greenhouse, state, issue, plan.visits)
        assert not logistics.remaining_problems(greenhouse, outcome.state, region), (formula, plan.visits)


def test_the_planner_adds_what_the_formula_forgot(greenhouse):
    state = greenhouse.initial_state()
    tree = RoboticPlanningTree(greenhouse, registry.create("allocator", "ortools"))
    bed = describe(greenhouse, state, "bed")
    plan = tree.plan("F(tank & F bed)", bed.required(greenhouse), rules=logistics.site_rules(greenhouse, state, bed))
    assert plan.visits == ("pump", "tank", "bed") and plan.rules == ("!tank W pump",)
    bench = describe(greenhouse, state, "bench")
    rules = logistics.site_rules(greenhouse, state, bench)
    plan = tree.plan("F(store & F bench)", bench.required(greenhouse), rules=rules)
    assert plan.visits == ("shed", "store", "bench")
    # A rule binds only the runs it speaks about: the trays' repair never goes near the tank or the store.
    trays = describe(greenhouse, state, "trays")
    plan = tree.plan(
        "F(trays & F sump)", trays.required(greenhouse), rules=logistics.site_rules(greenhouse, state, trays)
    )
    assert plan.visits == ("trays", "sump") and plan.rules == ()


@pytest.mark.parametrize("region", sorted(GREENHOUSE_CASES))
def test_greenhouse_wrong_formulas_are_rejected_with_a_run_that_respects_the_rules(greenhouse, region):
    state = greenhouse.initial_state()
    issue = describe(greenhouse, state, region)
    rules = logistics.site_rules(greenhouse, state, issue)
    for formula in GREENHOUSE_CASES[region][1]:
        verdict = verify(greenhouse, state, issue, formula)
        assert not verdict.ok and verdict.reasons, formula
        # The bypassing run is one the planner could execute: it obeys the rules that bind this repair.
        assert _obeys(tuple(verdict.counterexample), rules), (formula, verdict.counterexample)


def test_rule_regions_are_not_obligations_at_the_warehouse(cli):
    ok = cli("verify", str(WAREHOUSE), "--region", "p3", "--ltl", "F(p3 & F p8)")
    assert ok.code == 0, ok.out
    key = cli("verify", str(WAREHOUSE), "--region", "p2", "--ltl", "F(p1 & F(p5 & F p2))", "--json")
    doc = json.loads(key.out)
    assert key.code == 0 and doc["ok"] and "added by the planner" in doc["rules"][0]


@pytest.mark.parametrize("site", ["greenhouse", "warehouse"])
def test_solve_at_rule_sites_visits_rule_regions_first(cli, site):
    result = cli("solve", str(EXAMPLES / site), "--json")
    assert result.code == 0, result.err
    doc = json.loads(result.out)
    assert doc["satisfied"] and not doc["failures"]
    world = load_world(EXAMPLES / site / "world.toml")
    order = {"greenhouse": [("pump", "tank"), ("shed", "store")], "warehouse": [("p6", "p5")]}[site]
    for repair in doc["repairs"]:
        visits = tuple(repair["visits"])
        for first, then in order:
            assert _before(visits, first, then), (repair["region"], visits)
        assert ltl.translate(repair["formula"]).accepts(visits)
    assert world.rules and {r["region"] for r in doc["repairs"]}  # a rule site, and it did repair


def test_table_iii_formulas_are_unaffected_by_rules(chemlab):
    # Chemlab has no ordering rules: verification and plans are what they were.
    assert chemlab.rules == []
    state = chemlab.initial_state()
    issue = describe(chemlab, state, "p1")
    assert verify(chemlab, state, issue, "F(p6 & F(p7 & F p1))").ok


def test_the_live_allocator_plans_within_the_site_rules(greenhouse):
    from mrta.runtime import messages as m
    from mrta.runtime.bus import MemoryHub

    from .test_processes import Tap, _task, build, running

    hub = MemoryHub()
    tap = Tap(hub, "greenhouse")
    with running(build("allocate", greenhouse, hub, allocator="ortools")):
        tap.publish(tap.keys.task("t1"), _task(greenhouse, "bed", "F(tank & F bed)"))
        plan = tap.wait(lambda x: isinstance(x, m.AllocationPlan))
        assert plan.visits == ["pump", "tank", "bed"] and plan.formula == "F(tank & F bed)"


def test_the_independent_check_passes_at_the_rule_sites(cli):
    for site in ("greenhouse", "warehouse"):
        r = cli("solve", str(EXAMPLES / site), "--check")
        assert r.code == 0 and "0 failures" in r.out, r.out
