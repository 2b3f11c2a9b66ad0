"""Logistics: which sources and sinks a repair uses, and the offline execution model."""

from __future__ import annotations

from mrta.core import logistics
from mrta.core.issue import describe
from mrta.core.loader import apply_overrides


def test_plan_uses_the_reservoir_then_recycling_when_it_runs_short(chemlab):
    state = chemlab.initial_state()
    issue = describe(chemlab, state, "p1")  # 5 L short, the reservoir holds 4 L
    plan = logistics.plan(chemlab, state, issue)
    assert [(s.region, s.kind, s.amount) for s in plan.sources] == [("p7", "supplier", 4.0), ("p6", "converter", 1.0)]
    assert plan.visits() == ["p6", "p7", "p1"]
    assert plan.feasible


def test_apply_moves_amounts_between_regions_and_restores_the_region(chemlab):
    state = chemlab.initial_state()
    issue = describe(chemlab, state, "p1")
    out = logistics.apply(chemlab, state, issue, ["p6", "p7", "p1"])
    assert out.state["p1"]["water"] == 8.0
    assert out.state["p7"]["water"] == 0.0
    assert out.state["p6"]["wastewater"] == 40.0 - 1.0 / 0.8
    assert chemlab.region("p1").check_resource(out.state["p1"])
    assert state["p1"]["water"] == 3.0  # the input state is never touched


def test_sources_visited_only_after_the_destination_move_nothing(chemlab):
    state = chemlab.initial_state()
    issue = describe(chemlab, state, "p1")
    out = logistics.apply(chemlab, state, issue, ["p1", "p7", "p6"])
    assert out.state["p1"]["water"] == 3.0
    assert not out.delivered


def test_surplus_goes_to_an_acceptor_visited_after_the_region(chemlab):
    state = chemlab.initial_state()
    issue = describe(chemlab, state, "p2")  # 4 L too much water
    assert logistics.apply(chemlab, state, issue, ["p6", "p2"]).removed == {"water": 0.0}
    out = logistics.apply(chemlab, state, issue, ["p2", "p6"])
    assert out.removed == {"water": 4.0}
    assert out.state["p2"]["water"] == 10.0 and out.state["p6"]["water"] == 4.0


def test_paper_table_iii_s3_visits_the_region_twice(chemlab):
    # Water excessive and instruments short at p4: discharge at p6, fetch instruments at p1, come back.
    world = apply_overrides(chemlab, ["p4.instruments=2"])
    state = world.initial_state()
    issue = describe(world, state, "p4")
    assert set(issue.broken) == {"water", "instruments"}
    out = logistics.apply(world, state, issue, ["p4", "p6", "p1", "p4"])
    assert world.region("p4").check_resource(out.state["p4"])
    assert out.state["p6"]["water"] == 3.0 and out.state["p1"]["instruments"] == 18


def test_ordering_rules_become_prerequisites(tmp_path):
    from mrta.core.loader import load_world

    from .conftest import WAREHOUSE

    world = load_world(WAREHOUSE)
    state = world.initial_state()
    plan = logistics.plan(world, state, describe(world, state, "p2"))
    assert ("p6", ["p5"]) in plan.prerequisites
    visits = plan.visits()
    assert visits.index("p6") < visits.index("p5") < visits.index("p2")
