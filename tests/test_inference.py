"""The Inference Module loop (Alg. 2): generation, verification, regeneration, fail-safe."""

from __future__ import annotations

from collections.abc import Sequence

import pytest

from mrta.core.errors import InputError
from mrta.core.inference import (
    Backend,
    GenerationRequest,
    Inference,
    extract_formula,
    review_verdict,
)
from mrta.core.issue import describe
from mrta.core.loader import apply_overrides
from mrta.core.verify import verify
from mrta.runtime.bench import inference as inference_bench

from .test_verify import TABLE_III


class Scripted:
    """A backend answering from a script and keeping every request it saw."""

    def __init__(self, answers: Sequence[str], reviews: Sequence[str] = ()) -> None:
        self.answers = list(answers)
        self.reviews = list(reviews)
        self.requests: list[GenerationRequest] = []

    def generate(self, request: GenerationRequest) -> str:
        self.requests.append(request)
        answer = self.answers.pop(0)
        if answer == "!raise":
            raise ConnectionError("the model server went away")
        return answer

    def review(self, request: GenerationRequest) -> str:
        self.requests.append(request)
        return self.reviews.pop(0)


def world_of(chemlab, case):
    sets, thresholds = TABLE_III[case]
    return apply_overrides(chemlab, sets, thresholds)


@pytest.mark.parametrize("case", sorted(TABLE_III))
def test_symbolic_solves_table_iii_first_time(chemlab, case):
    world = world_of(chemlab, case)
    state = world.initial_state()
    result = Inference(world).infer(state, "p4")
    assert result.ok and result.fail_safe is None
    assert result.regenerations == 0 and len(result.attempts) == 1
    assert verify(world, state, result.issue, result.formula).ok
    assert result.required == result.issue.required(world)
    assert {"generation", "verification", "regeneration", "total"} <= set(result.timings)
    assert result.table_row()["NR"] == 0


def test_symbolic_formulas_leave_order_and_supplier_to_the_planner(chemlab):
    # One F(source & F region) per need, in no order; a need two suppliers can each meet is their disjunction.
    world = world_of(chemlab, "S4")
    formula = Inference(world).infer(world.initial_state(), "p4").formula
    assert formula == "F(p1 & F p4) & F(p2 & F p4) & F((p7 | p6) & F p4)"
    # The paper's Fig. 6(b): the reservoir spares 4 L of the 5 L, recycling at p6 covers it all.
    state = chemlab.initial_state()
    assert Inference(chemlab).infer(state, "p1").formula == "F(p6 & F p1)"


def test_regeneration_gets_the_failures_as_negative_examples(chemlab):
    world = world_of(chemlab, "S2")
    backend = Scripted(["F (p7 & F p4)", "The formula is: `F (p7 & F (p2 & F (p4)))`."])
    result = Inference(world, backend=backend).infer(world.initial_state(), "p4")
    assert result.ok and result.formula == "F (p7 & F (p2 & F (p4)))"
    assert result.regenerations == 1
    first, second = result.attempts
    assert first.phase == "generation" and not first.ok and any("p2" in r for r in first.reasons)
    assert second.phase == "regeneration" and second.ok
    p3 = backend.requests[1]
    assert p3.kind == "regeneration"
    assert "F (p7 & F p4)" in p3.prompt and first.reasons[0] in p3.prompt
    assert backend.requests[0].kind == "generation" and "Failed attempts" not in backend.requests[0].prompt


def test_fail_safe_after_max_regenerations(chemlab):
    world = world_of(chemlab, "S1")
    backend = Scripted(["G p2 & G p4", "no idea", "!raise", "F p4", "F(p2 & F p4)"])
    result = Inference(world, backend=backend, max_regenerations=3).infer(world.initial_state(), "p4")
    assert not result.ok and result.formula is None
    assert len(backend.requests) == 4 and result.regenerations == 3
    fs = result.fail_safe
    assert fs is not None and fs.standby == "p0"
    assert fs.history == result.attempts and len(fs.history) == 4
    assert "human intervention" in fs.message and "Standby Area" in fs.message
    reasons = [a.reasons[0] for a in result.attempts]
    assert "mutual exclusion" in reasons[0]
    assert "no LTL formula" in reasons[1]
    assert "ConnectionError" in reasons[2]


def test_rejected_formulas_are_negative_examples_and_never_returned(chemlab):
    world = world_of(chemlab, "S1")
    why = "allocation infeasible: carry_reagent needed 3, the fleet has 0"
    backend = Scripted(["F(p2 && <> p4)", "F(p2 & F(p4 & F p0))"])
    result = Inference(world, backend=backend).infer(
        world.initial_state(), "p4", feedback=[why], rejected=["F(p2 & F p4)"]
    )
    assert result.ok and result.formula == "F(p2 & F(p4 & F p0))"
    prior, repeated, fresh = result.attempts
    assert prior.phase == "feedback" and prior.reasons == (why,)
    assert repeated.reasons[0].startswith("already rejected") and why in repeated.reasons[0]
    assert backend.requests[0].kind == "regeneration" and why in backend.requests[0].prompt
    assert fresh.ok


def test_symbolic_offers_another_order_after_feedback(chemlab):
    world = world_of(chemlab, "S2")
    first = Inference(world).infer(world.initial_state(), "p4").formula
    again = Inference(world).infer(world.initial_state(), "p4", feedback=["no robots"], rejected=[first])
    assert again.ok and again.formula != first


def test_model_review_can_veto(chemlab):
    world = world_of(chemlab, "S1")
    backend = Scripted(["F(p2 & F p4)", "F(p2 & F p4) & F p0"], ["INVALID: it never rests at p0", "VALID"])
    result = Inference(world, backend=backend, model_review=True).infer(world.initial_state(), "p4")
    assert result.ok and result.formula == "F(p2 & F p4) & F p0"
    assert result.attempts[0].reasons == ("the model's review: it never rests at p0",)
    assert [r.kind for r in backend.requests] == ["generation", "review", "regeneration", "review"]
    assert "can be bypassed" in backend.requests[1].prompt and "F(p2 & F p4)" in backend.requests[1].prompt


def test_infeasible_issue_fails_safe_without_model_calls(chemlab):
    world = apply_overrides(chemlab, ["p7.water=0", "p6.wastewater=0"])
    backend = Scripted([])
    result = Inference(world, backend=backend).infer(world.initial_state(), "p1")
    assert not result.ok and backend.requests == []
    assert result.fail_safe is not None and "cannot supply" in result.fail_safe.message


def test_bad_regions(chemlab):
    inference = Inference(chemlab)
    with pytest.raises(InputError, match="known: p0, p1"):
        inference.infer(chemlab.initial_state(), "p9")
    with pytest.raises(InputError, match="nothing to repair"):
        inference.infer(chemlab.initial_state(), "p0")


def test_backend_protocol_and_unknown_backend(chemlab):
    from mrta.core import registry

    backends = registry.registry("backend")
    assert {"symbolic", "openai", "ollama", "transformers", "replay"} <= set(backends)
    for name, (factory, _plugin) in backends.items():
        # Every installed backend, built-in or not, is a class that speaks the protocol.
        assert isinstance(factory, type) and issubclass(factory, Backend), name
    assert not issubclass(int, Backend)  # the protocol check can fail
    # Instances too, for those that need no server or model to construct.
    assert isinstance(registry.create("backend", "symbolic"), Backend)
    assert isinstance(registry.create("backend", "replay", answers=["F p1"]), Backend)
    with pytest.raises(InputError, match="unknown backend 'nope'"):
        Inference(chemlab, backend="nope")
    with pytest.raises(InputError, match="bad backend config"):
        Inference(chemlab, backend="symbolic", backend_config={"temperature": "1"})


@pytest.mark.parametrize(
    ("raw", "formula"),
    [
        ("F(p7 & F p1)", "F(p7 & F p1)"),
        ("The formula is: `F(p7 & F p1)`.", "F(p7 & F p1)"),
        ("Sure!\n```ltl\nF (p7 && <> p1)\n```\nThis visits p7 first.", "F (p7 && <> p1)"),
        ("LTL: <>(p7 && <>p1)", "<>(p7 && <>p1)"),
        ("Answer: $F(p_7 \\wedge F p1)$", "F(p_7 & F p1)"),
        ("Here it is: F(p7 ∧ F p1).", "F(p7 & F p1)"),
        ("VALID", None),
        ("I cannot help with that.", None),
    ],
)
def test_extract_formula(raw, formula):
    found = extract_formula(raw, ["p1", "p7"])
    if formula is None:
        assert found is None
    else:
        assert found is not None and " ".join(found.split()) == " ".join(formula.split())


def test_marked_formula_with_unknown_names_is_kept_for_feedback():
    assert extract_formula("```\nF(pi1 & F p1)\n```", ["p1"]) == "F(pi1 & F p1)"


def test_review_verdicts():
    assert review_verdict("VALID") == (True, "")
    assert review_verdict("INVALID: p2 is never visited")[0] is False
    assert review_verdict("The formula can be bypassed: the robots skip p6.")[0] is False
    assert review_verdict("hmm")[0] is True


def test_bench_symbolic_beats_the_rule_based_baseline(chemlab):
    report = inference_bench.run(repeat=3, seed=7, world=chemlab)
    sym, rule = report["methods"]["symbolic"], report["methods"]["rule_based"]
    assert sym["success_rate"] == 1.0
    assert rule["success_rate"] < 1.0
    assert {f"SR-{k}" for k in inference_bench.KINDS} <= set(sym)
    assert len(report["scenarios"]) == 12


def test_bench_scenarios_break_what_they_say(chemlab):
    import random

    sc = inference_bench.scenario(chemlab, "MM", random.Random(3))
    world = inference_bench.materialise(chemlab, sc)
    assert len(sc.regions) >= 2
    for region in sc.regions:
        issue = describe(world, world.initial_state(), region)
        assert issue is not None
        assert set(issue.broken) == {b.resource for b in sc.breakages if b.region == region}
