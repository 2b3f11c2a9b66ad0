"""The LTL layer over Spot.

Formulas are parsed by Spot, which reads both its own syntax and LTL2BA's (``&&``,
``||``, ``[]``, ``<>``, ``V``). ``translate`` gives a state-based Büchi automaton
(Spot options ``'Buchi', 'sbacc'``) over an *alphabet* of propositions.

One region is inspected or visited at a time (SPEC §4), so a valuation has at most one
true proposition and an automaton over n propositions reads only n + 1 letters:
letter 0 is the void valuation ``{}`` (task state q_0) and letter i makes only
``alphabet[i-1]`` true. Every edge guard is evaluated on those letters once, when the
automaton is built, into ``Automaton.successors[state][letter]``; tree searches never
touch a BDD.
"""

from __future__ import annotations

import functools
import re
from collections.abc import Iterable, Sequence
from dataclasses import dataclass

import spot
from spot import buddy

from mrta.core.errors import LTLError

VOID = 0  # the letter in which no proposition holds (task state q_0)


def parse(text: str, known: set[str] | None = None) -> spot.formula:
    """Parse ``text`` (Spot or LTL2BA syntax); with ``known``, reject other propositions."""
    if not text or not text.strip():
        raise LTLError("the formula is empty; write one such as F(p7 & F p1)")
    try:
        formula = spot.formula(text)
    except SyntaxError as exc:
        raise LTLError(f"cannot parse {text!r}: {_first_error(str(exc))}") from None
    if not formula.is_ltl_formula():
        raise LTLError(f"{text!r} is PSL/SERE, not LTL; use only ! & | -> <-> X F G U R W M")
    if known is not None:
        unknown = sorted(set(propositions(formula)) - known)
        if unknown:
            raise LTLError(
                f"{text!r} names unknown proposition{'s' if len(unknown) > 1 else ''} "
                f"{', '.join(unknown)}; known: {', '.join(sorted(known)) or '(none)'}"
            )
    return formula


def _first_error(report: str) -> str:
    """Spot's report shows the formula, a caret line and a message per error; keep the messages."""
    lines = [ln.strip() for ln in report.splitlines() if ln.strip()]
    messages = [ln for ln in lines if not ln.startswith(">>>") and not set(ln) <= {"^"}]
    return "; ".join(dict.fromkeys(messages)) if messages else "syntax error"


def propositions(formula: spot.formula | str) -> list[str]:
    f = parse(formula) if isinstance(formula, str) else formula
    return sorted(str(ap) for ap in spot.atomic_prop_collect(f))


def at_most_one(props: Sequence[str]) -> str:
    """The mutual exclusion G(at most one p_k) as an LTL formula string."""
    pairs = [f"!({a} & {b})" for i, a in enumerate(props) for b in props[i + 1 :]]
    return f"G({' & '.join(pairs)})" if pairs else "1"


@dataclass(frozen=True)
class Automaton:
    """A state-based Büchi automaton with guards pre-evaluated on one-proposition letters."""

    formula: str
    alphabet: tuple[str, ...]
    num_states: int
    initial: int
    accepting: frozenset[int]
    # successors[state][letter] -> destination states (letter 0 = void, i = alphabet[i-1]).
    successors: tuple[tuple[tuple[int, ...], ...], ...]
    twa: spot.twa_graph

    def letter_of(self, proposition: str | None) -> int:
        return VOID if proposition is None else self.alphabet.index(proposition) + 1

    def proposition_of(self, letter: int) -> str | None:
        return None if letter == VOID else self.alphabet[letter - 1]

    def is_accepting(self, state: int) -> bool:
        return state in self.accepting

    def step(self, state: int, proposition: str | None) -> tuple[int, ...]:
        return self.successors[state][self.letter_of(proposition)]

    def accepts(self, visits: Iterable[str | None], rest: bool = True) -> bool:
        """Does the finite word ``visits`` followed by the void letter forever get accepted?"""
        word = "; ".join(_letter_text(v, self.alphabet) for v in visits)
        tail = f"cycle{{{_letter_text(None, self.alphabet)}}}"
        text = f"{word}; {tail}" if word else tail
        return bool(self.twa.intersects(spot.parse_word(text).as_automaton()))

    def hoa(self) -> str:
        return str(self.twa.to_str("hoa"))

    def dot(self) -> str:
        return str(self.twa.to_str("dot"))


def _letter_text(prop: str | None, alphabet: Sequence[str]) -> str:
    if not alphabet:
        return "1"
    return " & ".join(p if p == prop else f"!{p}" for p in alphabet)


def translate(formula: str | spot.formula, alphabet: Sequence[str] | None = None) -> Automaton:
    """Büchi automaton of ``formula`` over ``alphabet`` (default: its own propositions), cached."""
    text = str(parse(formula) if isinstance(formula, str) else formula)
    props = tuple(alphabet) if alphabet is not None else tuple(propositions(text))
    return _translate(text, props)


@functools.lru_cache(maxsize=512)
def _translate(text: str, alphabet: tuple[str, ...]) -> Automaton:
    formula = spot.formula(text)
    missing = set(propositions(formula)) - set(alphabet)
    if missing:
        raise LTLError(f"{text!r} uses {', '.join(sorted(missing))}, outside the alphabet {', '.join(alphabet)}")
    waits = _gf_conjuncts(formula)
    twa = _gf_automaton(waits) if waits else spot.translate(formula, "Buchi", "sbacc")
    return from_twa(text, alphabet, twa)


def from_twa(text: str, alphabet: tuple[str, ...], twa: spot.twa_graph) -> Automaton:
    """An ``Automaton`` over ``alphabet`` from a state-based Büchi ``twa`` (guards evaluated once)."""
    letters = [_letter_bdd(twa, alphabet, None)] + [_letter_bdd(twa, alphabet, p) for p in alphabet]
    table = []
    for s in range(twa.num_states()):
        row: list[list[int]] = [[] for _ in letters]
        for edge in twa.out(s):
            for k, letter in enumerate(letters):
                if guard_holds(edge.cond, letter):
                    row[k].append(int(edge.dst))
        table.append(tuple(tuple(sorted(set(dst))) for dst in row))
    return Automaton(
        formula=text,
        alphabet=alphabet,
        num_states=twa.num_states(),
        initial=int(twa.get_init_state_number()),
        accepting=frozenset(s for s in range(twa.num_states()) if twa.state_is_accepting(s)),
        successors=tuple(table),
        twa=twa,
    )


def _gf_conjuncts(formula: spot.formula) -> list[str] | None:
    """The propositions of ``GF a1 & … & GF aK``, in the order the automaton waits for them; else None.

    Spot's translation of such a conjunction goes through an intermediate automaton with
    2^K edges (56–67 s at K = 16, unfinished at K = 20), while its degeneralised Büchi
    automaton has only K + 1 states; ``_gf_automaton`` builds that directly.
    """
    parts = list(formula) if formula.kind() == spot.op_And else [formula]
    props: list[str] = []
    for part in parts:
        if part.kind() != spot.op_G or part[0].kind() != spot.op_F or part[0][0].kind() != spot.op_ap:
            return None
        props.append(str(part[0][0]))
    if len(set(props)) != len(props):
        return None
    return props[::-1]  # Spot waits for the last conjunct first; keep its state numbering


def _gf_automaton(waits: Sequence[str]) -> spot.twa_graph:
    """The degeneralised state-based Büchi automaton of ``GF waits[0] & … & GF waits[-1]``.

    States 0 … K, numbered as Spot numbers them: 0 is initial and accepting, 1 is its
    non-accepting twin, and state s ≥ 1 waits for ``waits[s - 1]``; seeing it moves on to
    s + 1, and from K back to the accepting 0 (a round that saw every proposition).
    Other valuations stay (0 goes to 1). Deterministic and complete; the language is the
    conjunction's over every valuation, not only the one-proposition letters.
    """
    k = len(waits)
    twa = spot.make_twa_graph(spot._bdd_dict)  # the dictionary spot.translate uses: products need one
    var = {p: buddy.bdd_ithvar(twa.register_ap(p)) for p in sorted(waits)}
    twa.set_buchi()
    twa.prop_state_acc(True)
    twa.new_states(k + 1)
    twa.set_init_state(0)
    for s in range(k + 1):
        wait = var[waits[max(s, 1) - 1]]
        done = 0 if max(s, 1) == k else max(s, 1) + 1
        stay = 1 if s == 0 else s
        mark = [0] if s == 0 else []
        twa.new_edge(s, done, wait, mark)
        twa.new_edge(s, stay, buddy.bdd_not(wait), mark)
    return twa


def _letter_bdd(twa: spot.twa_graph, alphabet: Sequence[str], true_prop: str | None) -> buddy.bdd:
    """The BDD of the valuation in which only ``true_prop`` holds (none when ``None``)."""
    letter = buddy.bddtrue
    for ap in twa.ap():
        var = buddy.bdd_ithvar(twa.register_ap(ap))
        letter = letter & (var if str(ap) == true_prop else buddy.bdd_not(var))
    return letter


def guard_holds(guard: buddy.bdd, letter: buddy.bdd) -> bool:
    """Does the full valuation ``letter`` satisfy the edge ``guard``?"""
    return bool((guard & letter) != buddy.bddfalse)


def evaluate_guard(guard: str | spot.formula, true_prop: str | None) -> bool:
    """Evaluate a Boolean guard (``"!pi1 & pi2"``) on the valuation where only ``true_prop`` holds."""
    f = parse(guard) if isinstance(guard, str) else guard
    if not f.is_boolean():
        raise LTLError(f"{str(f)!r} is not a Boolean guard")
    values = {p: p == true_prop for p in propositions(f)}
    return _eval(f, values)


def _eval(f: spot.formula, values: dict[str, bool]) -> bool:
    kind = f.kind()
    if kind == spot.op_tt:
        return True
    if kind == spot.op_ff:
        return False
    if kind == spot.op_ap:
        return values[str(f)]
    if kind == spot.op_Not:
        return not _eval(f[0], values)
    if kind == spot.op_And:
        return all(_eval(c, values) for c in f)
    if kind == spot.op_Or:
        return any(_eval(c, values) for c in f)
    if kind == spot.op_Implies:
        return (not _eval(f[0], values)) or _eval(f[1], values)
    if kind == spot.op_Equiv:
        return _eval(f[0], values) == _eval(f[1], values)
    if kind == spot.op_Xor:
        return _eval(f[0], values) != _eval(f[1], values)
    raise LTLError(f"unsupported Boolean operator in {str(f)!r}")


_WORD_PROP = re.compile(r"!?([A-Za-z_][A-Za-z0-9_]*)")


def word_regions(word: spot.twa_word, alphabet: Sequence[str]) -> tuple[list[str | None], list[str | None]]:
    """Turn an accepting word into (prefix, cycle) lists of the one true proposition per letter.

    Letters that leave propositions unconstrained are read as the void letter, the
    cheapest witness under the one-region-at-a-time valuation.
    """
    word.simplify()
    bdict = word.get_dict()

    def one(letter: buddy.bdd) -> str | None:
        text = str(spot.bdd_format_formula(bdict, letter))
        positive = [m.group(1) for m in _WORD_PROP.finditer(text) if not m.group(0).startswith("!")]
        positive = [p for p in positive if p in alphabet]
        return positive[0] if positive else None

    return [one(b) for b in word.prefix], [one(b) for b in word.cycle]
