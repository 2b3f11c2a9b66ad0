"""The LTL layer over Spot: parsing both syntaxes, automata, one-proposition guard evaluation."""

from __future__ import annotations

import pytest
import spot

from mrta.core import ltl
from mrta.core.errors import LTLError


@pytest.mark.parametrize(
    ("ltl2ba", "spot_syntax"),
    [
        ("[]<> pi1 && []<> pi2", "GF pi1 & GF pi2"),
        ("<>(p7 && <> p1)", "F(p7 & F p1)"),
        ("!p1 || X p2", "!p1 | X p2"),
        ("p1 V p2", "p1 R p2"),
    ],
)
def test_ltl2ba_syntax_parses_to_the_same_formula(ltl2ba, spot_syntax):
    assert ltl.parse(ltl2ba) == ltl.parse(spot_syntax)


def test_parse_errors_and_unknown_propositions_are_clear():
    with pytest.raises(LTLError, match="cannot parse 'F \\(p2 & ': .*missing closing parenthesis"):
        ltl.parse("F (p2 & ")
    with pytest.raises(LTLError, match="names unknown proposition p9; known: p1, p2"):
        ltl.parse("F p9", known={"p1", "p2"})
    with pytest.raises(LTLError, match="empty"):
        ltl.parse("  ")


def test_gf_pi1_gf_pi2_automaton_structure():
    aut = ltl.translate("GF pi1 & GF pi2", ["pi1", "pi2"])
    # Spot: 3 states, the initial one accepting (SPEC §4), unlike LTL2BA's numbering.
    assert aut.num_states == 3
    assert aut.is_accepting(aut.initial)
    assert len(aut.accepting) == 1
    # Under one-proposition letters the only way back to acceptance inspects both regions.
    s0 = aut.initial
    after_pi1 = aut.step(s0, "pi1")
    assert all(not aut.is_accepting(s) for s in after_pi1)
    back = {t for s in after_pi1 for u in aut.step(s, "pi2") for t in aut.step(u, "pi1")}
    assert back & aut.accepting
    # Staying in the void letter never accepts again.
    assert not set(aut.step(s0, None)) & aut.accepting
    assert not aut.accepts([])
    assert aut.accepts(["pi1", "pi2", "pi1", "pi2"]) is False  # finite visits then rest: GF fails


def test_eventually_sequence_automaton_accepts_only_the_right_order():
    aut = ltl.translate("F(p7 & F p1)", ["p1", "p7"])
    assert aut.accepts(["p7", "p1"])
    assert not aut.accepts(["p1", "p7"])
    assert not aut.accepts(["p7"])
    init = aut.initial
    assert aut.step(init, "p1") == (init,)  # visiting p1 first makes no progress
    assert aut.step(init, None) == (init,)
    moved = aut.step(init, "p7")
    assert moved and moved != (init,)
    assert any(aut.is_accepting(s) for m in moved for s in aut.step(m, "p1"))


def test_guard_evaluation_under_one_true_proposition():
    assert ltl.evaluate_guard("!pi1 & pi2", "pi2")
    assert not ltl.evaluate_guard("!pi1 & pi2", "pi1")
    assert not ltl.evaluate_guard("!pi1 & pi2", None)
    assert ltl.evaluate_guard("!pi1 & !pi2", None)
    # Two propositions can never hold together, so a conjunction of both is never true.
    assert not any(ltl.evaluate_guard("pi1 & pi2", p) for p in (None, "pi1", "pi2"))
    assert ltl.evaluate_guard("pi1 -> pi2", None)
    with pytest.raises(LTLError, match="not a Boolean guard"):
        ltl.evaluate_guard("F pi1", "pi1")


def test_pre_evaluated_table_matches_guards_on_the_automaton_edges():
    aut = ltl.translate("GF pi1 & GF pi2", ["pi1", "pi2"])
    import spot

    bdict = aut.twa.get_dict()
    for s in range(aut.num_states):
        for letter, prop in enumerate([None, "pi1", "pi2"]):
            expected = sorted(
                int(e.dst) for e in aut.twa.out(s) if ltl.evaluate_guard(str(spot.bdd_to_formula(e.cond, bdict)), prop)
            )
            assert list(aut.successors[s][letter]) == expected


def test_translations_are_cached():
    a = ltl.translate("F(p7 & F p1)", ["p1", "p7"])
    b = ltl.translate("<>(p7 && <> p1)", ["p1", "p7"])
    assert a is b


def test_alphabet_must_cover_the_formula():
    with pytest.raises(LTLError, match="outside the alphabet"):
        ltl.translate("F p3", ["p1"])


def test_hoa_and_dot_export(cli):
    aut = ltl.translate("GF pi1 & GF pi2")
    assert aut.hoa().startswith("HOA: v1")
    assert "digraph" in aut.dot()
    shown = cli("ltl", "show", "GF pi1 && GF pi2")
    assert shown.code == 0
    assert "states    3" in shown.out
    assert cli("ltl", "show", "GF pi1", "--format", "hoa").out.startswith("HOA: v1")
    bad = cli("ltl", "show", "F (")
    assert bad.code == 2 and "cannot parse" in bad.err


def test_mutex_formula():
    assert ltl.at_most_one(["p1"]) == "1"
    mutex = ltl.parse(ltl.at_most_one(["p1", "p2", "p3"]))
    aut = ltl.translate(mutex, ["p1", "p2", "p3"])
    assert aut.accepts(["p1", "p2", "p3"])
    # The one-proposition letters satisfy it by construction, so check it on full valuations
    # (Spot words), where two regions can hold at once.
    one_at_a_time = spot.parse_word("p1 & !p2 & !p3; !p1 & p2 & !p3; cycle{!p1 & !p2 & !p3}")
    two_at_once = spot.parse_word("p1 & !p2 & !p3; p1 & !p2 & p3; cycle{!p1 & !p2 & !p3}")
    later_pair = spot.parse_word("!p1 & !p2 & !p3; cycle{!p1 & p2 & p3}")
    twa = spot.translate(mutex)
    assert twa.intersects(one_at_a_time.as_automaton())
    assert not twa.intersects(two_at_once.as_automaton())
    assert not twa.intersects(later_pair.as_automaton())
