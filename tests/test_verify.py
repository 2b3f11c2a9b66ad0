"""The formal verifier against the paper's Table III and the site's facts.

Table III puts the Analytical Chemistry Laboratory (p4: water at most 6 L, reagent at
least 5 g, instruments at least 4) into four states with ``--set``/``--threshold``
overrides; the failed formulas of the paper must be rejected for the paper's reasons and
the regenerated ones accepted.
"""

from __future__ import annotations

import pytest
import spot

from mrta.core import ltl
from mrta.core.issue import describe
from mrta.core.loader import apply_overrides, load_world
from mrta.core.verify import alphabet, obligations, shortest_visits, verify

from .conftest import WAREHOUSE

# State name -> (--set, --threshold); water needs 3 L where it is short, which the
# reservoir p7 (4 L) covers alone.
TABLE_III = {
    "S1": (["p4.reagent=2", "p4.water=5"], []),
    "S2": (["p4.reagent=2", "p4.water=5"], ["p4.water=8"]),
    "S3": (["p4.instruments=2"], []),
    "S4": (["p4.reagent=2", "p4.water=5", "p4.instruments=2"], ["p4.water=8"]),
}


def setup(chemlab, case, extra=()):
    sets, thresholds = TABLE_III[case]
    world = apply_overrides(chemlab, [*sets, *extra], thresholds)
    state = world.initial_state()
    issue = describe(world, state, "p4")
    assert issue is not None
    return world, state, issue


def check(chemlab, case, formula, extra=()):
    world, state, issue = setup(chemlab, case, extra)
    return verify(world, state, issue, formula)


def test_s1_states_the_paper_issue(chemlab):
    _, _, issue = setup(chemlab, "S1")
    assert issue.deficits == {"reagent": 3.0} and not issue.surpluses


def test_s1_always_at_two_regions_is_rejected(chemlab):
    v = check(chemlab, "S1", "G p2 & G p4")
    assert not v.ok
    assert "mutual exclusion" in v.reasons[0]


def test_s1_regenerated_formula_is_accepted(chemlab):
    v = check(chemlab, "S1", "F (p2 & F p4)")
    assert v.ok and v.reasons == [] and v.counterexample == []


def test_s2_missing_reagent_supplier_is_named(chemlab):
    v = check(chemlab, "S2", "F (p7 & F p4)")
    assert not v.ok
    assert any("p2" in r and "reagent" in r for r in v.reasons)
    # The bypassing run is the shortest that shows the flaw: water fetched, no reagent.
    assert v.counterexample == ["p7", "p4"]


def test_s2_regenerated_formula_is_accepted(chemlab):
    assert check(chemlab, "S2", "F (p7 & F (p2 & F (p4)))").ok


def test_s3_missing_discharge_at_the_wastewater_area(chemlab):
    v = check(chemlab, "S3", "F (p7 & F p4 & F p1)")
    assert not v.ok
    assert any("p6" in r and "after p4" in r for r in v.reasons)


def test_s3_paper_regeneration_is_accepted(chemlab):
    # The obligations are "a source visit before some visit to p4" and "p4 before an
    # acceptor visit": the paper's answer (discharge, fetch instruments, come back) meets
    # both, and so does the shorter one the symbolic backend derives.
    assert check(chemlab, "S3", "F (p4 & F (p6 & F (p1 & F p4)))").ok
    assert check(chemlab, "S3", "F(p1 & F(p4 & F p6))").ok


def test_s3_dropping_water_before_taking_it_is_rejected(chemlab):
    v = check(chemlab, "S3", "F(p6 & F(p1 & F p4))")
    assert not v.ok and any("acceptor p6" in r for r in v.reasons)


def test_s4_simultaneous_visits_are_rejected(chemlab):
    v = check(chemlab, "S4", "F (p2 & (p7 & p1 & p4))")
    assert not v.ok and "mutual exclusion" in v.reasons[0]


def test_s4_regenerated_formula_is_accepted(chemlab):
    assert check(chemlab, "S4", "F (p1 & F (p2 & F (p7 & F (p4))))").ok


def test_s4_partial_sequence_is_rejected_for_each_missing_source(chemlab):
    v = check(chemlab, "S4", "F(p7 & F p4)")
    assert not v.ok
    text = " ".join(v.reasons)
    assert "p1" in text and "p2" in text


def test_ltl2ba_syntax_is_accepted(chemlab):
    assert check(chemlab, "S1", "<>(p2 && <> p4)").ok


@pytest.mark.parametrize(
    ("formula", "expected"),
    [
        ("F(p2 & F p4", "syntax"),
        ("F(pi4)", "unknown proposition pi4"),
        ("", "syntax"),
        ("GF p4", "never finishes"),
        ("F p2 & G !p2", "contradiction"),
    ],
)
def test_first_two_checks(chemlab, formula, expected):
    v = check(chemlab, "S1", formula)
    assert not v.ok and expected in v.reasons[0]


def test_a_formula_that_never_visits_the_region_is_rejected(chemlab):
    v = check(chemlab, "S1", "F p2")
    assert not v.ok
    assert "never visit p4" in v.reasons[0] and "region to repair" in v.reasons[0]
    assert len(v.reasons) == 1


def test_counterexample_is_a_real_bypassing_run(chemlab):
    world, state, issue = setup(chemlab, "S4")
    formula = "F(p1 & F p4) & F(p2 & F p4)"
    v = verify(world, state, issue, formula)
    assert not v.ok
    props = alphabet(world)
    # The word satisfies the formula, yet violates the water obligation.
    assert ltl.translate(formula, props).accepts(v.counterexample)
    water = next(o for o in obligations(world, state, issue) if "p7" in o.formula)
    assert not ltl.translate(water.formula, props).accepts(v.counterexample)


def test_converter_needed_when_suppliers_fall_short(chemlab):
    # 6 L of water missing; the reservoir spares only 4 L: the recycling area p6 must be visited.
    extra = ["p4.water=2"]
    assert not check(chemlab, "S2", "F (p7 & F (p2 & F (p4)))", extra).ok
    v = check(chemlab, "S2", "F (p7 & F (p2 & F (p4)))", extra)
    assert any("converter p6" in r for r in v.reasons)
    assert check(chemlab, "S2", "F (p6 & F (p2 & F (p4)))", extra).ok


def test_what_the_site_cannot_supply_is_reported(chemlab):
    world, state, issue = setup(chemlab, "S2", ["p7.water=0", "p6.wastewater=0"])
    v = verify(world, state, issue, "F (p7 & F (p2 & F (p4)))")
    assert not v.ok and any("cannot supply" in r and "water" in r for r in v.reasons)


def test_site_rules_are_assumed_not_demanded():
    world = load_world(WAREHOUSE)
    state = world.initial_state()
    issue = describe(world, state, "p2")  # boxes (from the locked storeroom p5) and parcels short
    assert issue is not None and set(issue.deficits) == {"boxes", "parcels"}
    # The key is the planner's job: forgetting it (or leaving eventually loose) is fine.
    for formula in ("F(p1 & F(p5 & F p2))", "F(p6 & F(p1 & F(p5 & F p2)))", "F(p5 & F p2) & F(p1 & F p2)"):
        v = verify(world, state, issue, formula)
        assert v.ok, (formula, v.reasons)
        assert any("p6" in r and "storeroom is locked" in r and "added by the planner" in r for r in v.rules)
    stated = verify(world, state, issue, "F(p6 & F(p1 & F(p5 & F p2))) & (!p5 W p6)")
    assert stated.ok and "stated by the formula" in stated.rules[0]
    # What the rules cannot add is still the formula's job: the boxes' source.
    bad = verify(world, state, issue, "F(p6 & F(p1 & F p2))")
    assert not bad.ok and any("p5" in r and "boxes" in r for r in bad.reasons)


def test_a_rule_binds_only_the_runs_it_speaks_about():
    world = load_world(WAREHOUSE)
    state = world.initial_state()
    issue = describe(world, state, "p3")  # surplus parcels to the returns bay: the storeroom plays no part
    v = verify(world, state, issue, "F(p3 & F p8)")
    assert v.ok and v.rules == []


def test_a_formula_that_cannot_respect_the_rules_is_rejected():
    world = load_world(WAREHOUSE)
    state = world.initial_state()
    issue = describe(world, state, "p2")
    v = verify(world, state, issue, "F(p1 & F(p5 & F p2)) & G !p6")
    assert not v.ok and "breaks the site rules" in v.reasons[0]


def test_shortest_visits():
    props = ("p1", "p2", "p4", "p6", "p7")
    assert shortest_visits("F(p6 & F(p7 & F p1))", props) == ["p6", "p7", "p1"]
    assert shortest_visits("F(p7 & F p4) & F(p2 & F p4)", props) in (["p7", "p2", "p4"], ["p2", "p7", "p4"])
    assert shortest_visits("F p1 | F(p2 & F p4)", props) == ["p1"]
    assert shortest_visits("GF p1", props) is None


def test_verification_is_cached(chemlab):
    from mrta.core import verify as module

    world, state, issue = setup(chemlab, "S2")
    verify(world, state, issue, "F(p7 & F(p2 & F p4))")
    before = module.bypass.cache_info().hits
    verify(world, state, issue, "<>(p7 && <>(p2 && <> p4))")  # same formula, LTL2BA spelling
    assert module.bypass.cache_info().hits > before


def test_spot_agrees_with_the_obligation_by_direct_translation(chemlab):
    # Independent cross-check of one inclusion with a single Spot translation.
    world, state, issue = setup(chemlab, "S2")
    mutex = ltl.at_most_one(alphabet(world))
    rest = "F G !(" + " | ".join(alphabet(world)) + ")"
    for formula, expect in (("F(p7 & F p4)", False), ("F(p7 & F(p2 & F p4))", True)):
        bypassing = spot.translate(f"({formula}) & {mutex} & {rest} & !F(p2 & F p4)")
        assert bypassing.is_empty() is expect
        assert verify(world, state, issue, formula).ok is expect
