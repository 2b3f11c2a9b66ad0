"""Issues: amounts (equation (7)), the abstract signature and the plain-words template."""

from __future__ import annotations

from mrta.core.issue import Issue, describe, is_plural
from mrta.core.loader import apply_overrides


def test_deficit_and_surplus_amounts(chemlab):
    world = apply_overrides(chemlab, ["p4.instruments=2"])
    issue = describe(world, world.initial_state(), "p4")
    assert issue is not None
    assert issue.deficits == {"instruments": 2.0}
    assert issue.surpluses == {"water": 3.0}
    assert issue.broken == {"instruments": 2.0, "water": 3.0}
    assert issue.required(world) == {"carry_instruments": 2.0, "carry_water": 3.0}


def test_signature_ignores_amounts_but_not_direction(chemlab):
    a = describe(
        apply_overrides(chemlab, ["p4.reagent=1"]), apply_overrides(chemlab, ["p4.reagent=1"]).initial_state(), "p4"
    )
    w2 = apply_overrides(chemlab, ["p4.reagent=4"])
    b = describe(w2, w2.initial_state(), "p4")
    assert a is not None and b is not None
    assert a.deficits != b.deficits
    assert a.signature() == b.signature() == "p4:+reagent,-water"
    assert Issue(region="p4", surpluses={"reagent": 1.0}).signature() == "p4:-reagent"


def test_text_singular_and_plural(chemlab):
    world = apply_overrides(chemlab, ["p4.instruments=2"])
    issue = describe(world, world.initial_state(), "p4")
    assert issue is not None
    text = issue.text(world)
    assert (
        "The instruments in the Analytical Chemistry Laboratory (p4) are insufficient: 2 pcs of at least 4 pcs." in text
    )
    assert (
        "The water in the Analytical Chemistry Laboratory (p4) is excessive: 9 L where at most 6 L is allowed." in text
    )


def test_text_of_the_paper_example(chemlab):
    issue = describe(chemlab, chemlab.initial_state(), "p1")
    assert issue is not None
    assert issue.text(chemlab) == "The water in the Instrument Room (p1) is insufficient: 3 L of at least 8 L."


def test_plural_rule():
    assert is_plural("instruments") and is_plural("parcels") and is_plural("boxes")
    assert not any(is_plural(w) for w in ("water", "reagent", "glass", "gas", "wastewater", "humus"))


def test_region_meeting_thresholds_has_no_issue(chemlab):
    assert describe(chemlab, chemlab.initial_state(), "p0") is None
