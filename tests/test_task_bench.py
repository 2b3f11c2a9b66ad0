"""Task quality: the inferred task leaves order and supplier to the planner, whose plan is as short as any accepted one."""

from __future__ import annotations

import json

import pytest

from mrta.core import logistics, registry
from mrta.core.inference import Inference
from mrta.core.issue import describe
from mrta.core.loader import world_from_dict
from mrta.core.robot_tree import RoboticPlanningTree
from mrta.core.verify import verify


def camp(robot_at: list[float]) -> dict:
    """The well is nearer the camp, but only through the pump house; the tanker is straight ahead."""
    return {
        "site": {"name": "camp", "standby": "depot"},
        "environment": {"ltl": "GF pi1", "propositions": {"pi1": "camp"}},
        "resources": [{"name": "water", "unit": "L"}],
        "regions": [
            {"id": "depot", "center": [0.0, 0.0]},
            {"id": "camp", "center": [20.0, 0.0], "resources": {"water": 2.0}, "thresholds": {"water": 8.0}},
            {"id": "well", "center": [20.0, 5.0], "resources": {"water": 30.0}},
            {"id": "tanker", "center": [10.0, 0.0], "resources": {"water": 30.0}},
            {"id": "pumphouse", "center": [20.0, 30.0]},
        ],
        "suppliers": [{"region": "well", "resource": "water"}, {"region": "tanker", "resource": "water"}],
        "rules": [{"visit": "pumphouse", "before_visiting": "well", "reason": "the well's pump starts there"}],
        "robots": [
            {"id": "b1", "class": "bowser", "position": robot_at, "speed": 1.0, "capabilities": {"carry_water": 6.0}}
        ],
    }


def _cost(world, formula: str) -> float:
    state = world.initial_state()
    issue = describe(world, state, "camp")
    assert verify(world, state, issue, formula).ok, formula
    tree = RoboticPlanningTree(world, registry.create("allocator", "ortools"))
    plan = tree.plan(formula, issue.required(world), rules=logistics.site_rules(world, state, issue))
    assert plan.feasible, plan.message
    return plan.cost


@pytest.mark.parametrize("robot_at", [[0.0, 0.0], [20.0, 28.0]])
def test_the_planner_picks_the_supplier_behind_no_detour_or_the_one_beside_the_fleet(robot_at):
    # From the depot the tanker wins (10 + 10 against a 30 m detour through the pump house);
    # a robot standing at the pump house takes the well. A single named supplier gets one of them wrong.
    world = world_from_dict(camp(robot_at), source="<camp>")
    state = world.initial_state()
    formula = Inference(world).infer(state, "camp").formula
    best = min(_cost(world, "F(tanker & F camp)"), _cost(world, "F(well & F camp)"))
    assert _cost(world, formula) <= best + 1e-9, formula


def test_the_planner_orders_the_sources(chemlab):
    # Chemlab's main laboratory needs water and reagent: the strict chain of the plan took
    # 24.7 (p6 -> p2 -> p7 -> p3); the planner's own order through p6 and p2 takes 17.0.
    state = chemlab.initial_state()
    issue = describe(chemlab, state, "p3")
    formula = Inference(chemlab).infer(state, "p3").formula
    tree = RoboticPlanningTree(chemlab, registry.create("allocator", "ortools"))
    cost = tree.plan(formula, issue.required(chemlab)).cost
    for order in (["p2", "p6"], ["p6", "p2"], ["p2", "p7", "p6"], ["p6", "p2", "p7"], ["p6", "p7", "p2"]):
        chain = "F(" + " & F(".join(order) + " & F p3" + ")" * len(order)
        if verify(chemlab, state, issue, chain).ok:
            assert cost <= tree.plan(chain, issue.required(chemlab)).cost + 1e-9, chain


def test_bench_tasks_meets_its_target(cli):
    result = cli("bench", "tasks", "--sites", "3", "--json")
    assert result.code == 0, result.err
    summary = json.loads(result.out)["tasks"]["summary"]
    assert summary["cases"] >= 15 and summary["max_ratio"] <= 1.05
    # The old strict chains did not: the measure can fail.
    assert summary["chain_max_ratio"] > 1.05


def test_a_task_of_many_sources_falls_back_to_the_strict_chain():
    # Seven resources from seven suppliers: the open task's automaton would have 2^7 + 1 states.
    from mrta.plugins.backends.symbolic import MAX_CONJUNCTS, open_formula

    names = [f"r{i}" for i in range(MAX_CONJUNCTS + 1)]
    world = world_from_dict(
        {
            "site": {"name": "many"},
            "environment": {"ltl": "GF pi1", "propositions": {"pi1": "o"}},
            "resources": [{"name": n} for n in names],
            "regions": [
                {
                    "id": "o",
                    "center": [0.0, 0.0],
                    "resources": dict.fromkeys(names, 0.0),
                    "thresholds": dict.fromkeys(names, 1.0),
                },
                *({"id": f"s{i}", "center": [float(i), 5.0], "resources": {n: 9.0}} for i, n in enumerate(names)),
            ],
            "suppliers": [{"region": f"s{i}", "resource": n} for i, n in enumerate(names)],
            "robots": [{"id": "a", "position": [0.0, 0.0], "capabilities": {f"carry_{n}": 1.0 for n in names}}],
        }
    )
    state = world.initial_state()
    issue = describe(world, state, "o")
    formula = open_formula(world, state, issue)
    assert " & F(" in formula and formula.count("F(") == len(names) and ") & F(" not in formula  # one nested chain
    assert verify(world, state, issue, formula).ok
