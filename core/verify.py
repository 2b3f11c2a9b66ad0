"""The formal verifier of robot formulas (SPEC §4, "Inference", checks 1–3).

``verify(world, state, issue, formula)`` decides whether a generated robot LTL formula
can repair ``issue``, in this order:

1. it parses (Spot or LTL2BA syntax) and names only region ids of this site;
2. under the mutual exclusion ``G(at most one p_k)`` it is satisfiable, and it can be
   finished: it is satisfiable together with ``F G !(p_a | p_b | …)`` (the fleet
   eventually rests, the word shape ``visits; cycle{no proposition}``);
3. it cannot be bypassed: every run of ``formula ∧ site rules ∧ mutex ∧ rest`` satisfies
   each obligation the world implies for this issue (visit the region; a set of sources
   that can cover each deficit before it; acceptors that can take each surplus after it).
   The site's ordering rules are not obligations: the robotic planning tree enforces
   them on every plan, so the verifier assumes them (and first checks that the formula
   can finish while respecting them). Inclusion is checked with Spot: the product with
   the obligation's negation must be empty; otherwise its accepting word is the
   counterexample, told in words a person (or a model) can act on.

Everything is over the site's alphabet of region ids; automata, products and inclusion
results are cached by their normalised formula text, so re-verifying a cached task or the
same candidate twice costs a dictionary lookup.
"""

from __future__ import annotations

import functools
from collections import deque
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Literal

import msgspec
import spot

from mrta.core import logistics, ltl
from mrta.core.errors import LTLError
from mrta.core.issue import Issue, State
from mrta.core.world import World


class Verdict(msgspec.Struct, frozen=True, kw_only=True):
    """The verifier's answer: ``reasons`` say why not; ``counterexample`` is a bypassing run (region ids)."""

    ok: bool
    reasons: list[str] = []
    counterexample: list[str] = []
    # The site rules the plan will respect, in words: "visit p6 (…) before entering p5 (…): why
    # (added by the planner)" or "(stated by the formula)".
    rules: list[str] = []


@dataclass(frozen=True)
class Obligation:
    """One thing every run of an acceptable formula must do, as LTL and in words.

    ``failure`` is a sentence with ``{path}`` where the bypassing run goes, e.g.
    "the fleet can {path} and never visit the reagent supplier p2 (…) before p4".
    """

    kind: Literal["visit", "deficit", "surplus"]
    formula: str
    failure: str

    def explain(self, path: Sequence[str]) -> str:
        route = f"go {' → '.join(path)}" if path else "stay where it is"
        return self.failure.format(path=route)


def alphabet(world: World) -> tuple[str, ...]:
    """The robot propositions of a site: its region ids, in file order."""
    return tuple(r.id for r in world.regions)


# --- the obligations a repair implies ------------------------------------------------


def obligations(world: World, state: State, issue: Issue) -> list[Obligation]:
    """What every run must do to repair ``issue`` under ``state`` (the plan's facts as LTL)."""
    dest = issue.region
    here = _label(world, dest)
    out = [
        Obligation(
            "visit",
            f"F {dest}",
            f"the fleet can {{path}} and never visit {here}, the region to repair",
        )
    ]
    for need in logistics.needs(world, state, issue):
        out.append(_cover_obligation(world, need, dest))
    return out


def _cover_obligation(world: World, need: logistics.Need, dest: str) -> Obligation:
    """Before (deficit) or after (surplus) ``dest``, visit candidates that together cover the amount.

    With one candidate able to cover the amount alone this is the plain
    ``F((s1 | s2) & F o)``; when suppliers fall short it forces the converter (or a set
    of sources) too, which is what stops a formula fetching from an empty reservoir.
    """
    resource, before, covers, candidates = need.resource, need.before, need.covers, need.candidates
    qty = _quantity(world, resource, need.amount)
    formula = cover_formula(covers, dest, before)
    where = "before" if before else "after"
    direction = "source" if before else "acceptor"
    if all(len(cover) == 1 for cover in covers):
        choices = [cover[0] for cover in covers]
        if len(choices) == 1:
            c = choices[0]
            what = f"the {resource} {c.role} {_label(world, c.region)}"
        else:
            what = f"any {resource} {direction} (" + " or ".join(_role_label(world, c) for c in choices) + ")"
        failure = f"the fleet can {{path}} and never visit {what} {where} {dest}"
        # Say why a nearer candidate is not enough ("p7 can spare only 4 L of the 5 L").
        chosen = {c.region for cover in covers for c in cover}
        short = [c for c in candidates if c.region not in chosen]
        if short:
            verb = "spare" if before else "take"
            failure += (
                f" ({qty} of {resource} to move; "
                + ", ".join(f"{c.region} can {verb} only {_quantity(world, resource, c.amount)}" for c in short)
                + ")"
            )
    else:
        sets = "; or ".join(" together with ".join(_role_label(world, c) for c in cover) for cover in covers)
        failure = (
            f"the fleet can {{path}} without visiting, {where} {dest}, {resource} {direction}s that together "
            f"can {'spare' if before else 'take'} the {qty} to move: {sets}"
        )
    return Obligation("deficit" if before else "surplus", formula, failure)


def cover_formula(covers: Sequence[Sequence[logistics.Candidate]], dest: str, before: bool) -> str:
    """``F((s1 | s2) & F o)``: every region of one of ``covers`` visited before (or after) ``dest``.

    Covers of one region each are one disjunction inside one ``F`` (the planner picks the
    supplier); a cover of several regions is a conjunction of one ``F(s & F o)`` per region,
    in no order (the planner picks the order).
    """

    def step(regions: str) -> str:
        return f"F({regions} & F {dest})" if before else f"F({dest} & F {regions})"

    singles = [cover[0].region for cover in covers if len(cover) == 1]
    terms = []
    if singles:
        terms.append(step(singles[0] if len(singles) == 1 else "(" + " | ".join(singles) + ")"))
    terms += [" & ".join(step(c.region) for c in cover) for cover in covers if len(cover) > 1]
    return terms[0] if len(terms) == 1 else " | ".join(f"({t})" for t in terms)


def infeasibility(world: World, plan: logistics.Plan) -> list[str]:
    """Why no formula at all can repair the plan's issue (empty when the site has what it takes)."""
    dest = plan.issue.region
    out = [
        f"the site cannot supply {_quantity(world, r, a)} of {r} to {dest} from any supplier or converter: "
        "no formula can repair this; ask for human intervention"
        for r, a in sorted(plan.shortfall.items())
    ]
    out += [
        f"no acceptor can take {_quantity(world, r, a)} of {r} from {dest}: no formula can repair this; "
        "ask for human intervention"
        for r, a in sorted(plan.overflow.items())
    ]
    return out


def _quantity(world: World, resource: str, amount: float) -> str:
    unit = world.resource_by_name[resource].unit
    return f"{amount:g} {unit}" if unit else f"{amount:g}"


def _label(world: World, region_id: str) -> str:
    region = world.region_by_id.get(region_id)
    return f"{region_id} ({region.name})" if region is not None and region.name else region_id


def _role_label(world: World, c: logistics.Candidate) -> str:
    return f"{c.role} {_label(world, c.region)}"


# --- the checks ----------------------------------------------------------------------


def verify(world: World, state: State, issue: Issue, formula: str) -> Verdict:
    """Check 1 (syntax, propositions), 2 (satisfiable, finishable) and 3 (not bypassable).

    Checks 2 and 3 read the runs of formula ∧ site rules ∧ mutex: the site's ordering
    rules are enforced by the robotic planning tree on every plan, so a formula that
    forgets the key is executed with it, and only what the rules cannot add (a source,
    an acceptor, the region, the order of fetching and delivering) is the formula's job.
    """
    props = alphabet(world)
    try:
        parsed = ltl.parse(formula, known=set(props))
    except LTLError as exc:
        return Verdict(ok=False, reasons=[f"syntax: {exc}"])
    text = str(parsed)
    problem = _satisfiability_problem(text, formula.strip(), props)
    if problem:
        return Verdict(ok=False, reasons=[problem])
    rules = logistics.site_rules(world, state, issue)
    context = executed(text, rules)
    if context != text and not _nonempty(context, props, rest=True):
        listed = "; ".join(r.text(world) for r in rules)
        return Verdict(
            ok=False,
            reasons=[
                f"breaks the site rules: no finishing run of {formula.strip()} respects them ({listed}); "
                "let the rule regions be visited first"
            ],
        )

    reasons: list[str] = []
    counterexample: list[str] = []
    plan = logistics.plan(world, state, issue)
    reasons.extend(infeasibility(world, plan))
    for obligation in obligations(world, state, issue):
        word = bypass(context, obligation.formula, props)
        if word is None:
            continue
        reasons.append(obligation.explain(word))
        if not counterexample:
            counterexample = list(word)
        if obligation.kind == "visit":
            break  # everything else follows from never reaching the region
    return Verdict(
        ok=not reasons, reasons=reasons, counterexample=counterexample, rules=respected(world, text, rules, props)
    )


def executed(text: str, rules: Sequence[logistics.SiteRule]) -> str:
    """What the robots execute: ``text`` ∧ the site rules (normalised, so caches hit across spellings)."""
    conjunct = logistics.rules_formula(rules)
    return text if conjunct is None else str(spot.formula(f"({text}) & {conjunct}"))


def respected(world: World, text: str, rules: Sequence[logistics.SiteRule], props: tuple[str, ...]) -> list[str]:
    """The rules a plan of ``text`` will respect, each saying whether the formula states it or the planner adds it."""
    out = []
    for rule in logistics.binding(rules, ltl.propositions(text)):
        own = bypass(text, rule.formula, props) is None
        out.append(f"{rule.text(world)} ({'stated by the formula' if own else 'added by the planner'})")
    return out


def _satisfiability_problem(text: str, shown: str, props: tuple[str, ...]) -> str | None:
    """Why ``text`` fails check 2 (``shown`` as the user wrote it), or ``None`` when it has a finite run."""
    if not _nonempty(text, props, rest=True):
        if not _nonempty(text, (), rest=False):
            return f"unsatisfiable: {shown} is a contradiction, no run of the fleet satisfies it"
        if not _nonempty(text, props, rest=False):
            return (
                f"unsatisfiable under mutual exclusion: {shown} needs the fleet at two regions at once "
                "(one region is visited at a time); order the visits with F, e.g. F(p2 & F p4)"
            )
        return (
            f"never finishes: {shown} keeps the fleet visiting regions forever (G/GF); write a guarantee "
            "formula that ends, nesting F over the visits, e.g. F(p2 & F p4)"
        )
    return None


@functools.lru_cache(maxsize=64)
def _context_automaton(props: tuple[str, ...], rest: bool) -> spot.twa_graph:
    """The automaton of ``G(at most one p_k)`` (and ``F G`` no proposition with ``rest``)."""
    parts = [ltl.at_most_one(props)]
    if rest and props:
        parts.append(f"F G !({' | '.join(props)})")
    return spot.translate(spot.formula(" & ".join(parts)), "Buchi", "sbacc")


@functools.lru_cache(maxsize=1024)
def _restricted(text: str, props: tuple[str, ...], rest: bool) -> spot.twa_graph:
    """formula ∧ mutex (∧ rest) as a product automaton, cached per formula and alphabet."""
    own = ltl.translate(text, props if props else None).twa
    if not props:
        return own
    return spot.product(own, _context_automaton(props, rest))


@functools.lru_cache(maxsize=1024)
def _nonempty(text: str, props: tuple[str, ...], rest: bool) -> bool:
    return not _restricted(text, props, rest).is_empty()


@functools.lru_cache(maxsize=512)
def _negation(obligation: str) -> spot.twa_graph:
    return spot.translate(spot.formula.Not(spot.formula(obligation)), "Buchi", "sbacc")


@functools.lru_cache(maxsize=4096)
def bypass(text: str, obligation: str, props: tuple[str, ...]) -> tuple[str, ...] | None:
    """A finite run (visits, then rest) of ``text`` ∧ mutex that violates ``obligation``, or ``None``.

    ``None`` means L(text ∧ mutex ∧ rest) ⊆ L(obligation). Cached: the same candidate and
    obligation are checked again on every re-verification of a library task.
    """
    product = spot.product(_restricted(text, props, True), _negation(obligation))
    word = product.accepting_word()
    if word is None:
        return None
    prefix, cycle = ltl.word_regions(word, props)
    return _shorten(product, [p for p in [*prefix, *cycle] if p is not None], props)


def _shorten(product: spot.twa_graph, visits: list[str], props: tuple[str, ...]) -> tuple[str, ...]:
    """Drop visits from a bypassing run while it still bypasses, so the feedback names only what matters.

    Spot's accepting word is a witness, not the shortest one (``p7 → p4 → p2`` where
    ``p7 → p4`` already shows the flaw); each trial is one word-automaton intersection.
    """
    i = len(visits) - 1
    while i >= 0:
        trial = visits[:i] + visits[i + 1 :]
        if _word_accepted(product, trial, props):
            visits = trial
        i -= 1
    return tuple(visits)


def _word_accepted(aut: spot.twa_graph, visits: Sequence[str], props: Sequence[str]) -> bool:
    """Is ``visits; cycle{no proposition}`` accepted by ``aut``?"""

    def letter(region: str | None) -> str:
        return " & ".join(p if p == region else f"!{p}" for p in props)

    tail = f"cycle{{{letter(None)}}}"
    text = "; ".join([*(letter(v) for v in visits), tail])
    return bool(aut.intersects(spot.parse_word(text).as_automaton()))


# --- the shortest run ----------------------------------------------------------------


def shortest_visits(formula: str, props: Sequence[str]) -> list[str] | None:
    """The fewest region visits after which ``formula`` is satisfied with the fleet at rest.

    A 0-1 breadth-first search on the pre-evaluated automaton table: proposition letters
    cost one visit, the void letter nothing; a goal state can stay accepting on the void
    letter forever. ``None`` when no such finite run exists. This is the visit sequence
    the offline execution model (``logistics.apply``) walks.
    """
    aut = ltl.translate(formula, tuple(props))
    goal = resting_states(aut)
    start = aut.initial
    best: dict[int, int] = {start: 0}
    parent: dict[int, tuple[int, int]] = {}
    queue: deque[int] = deque([start])
    done: set[int] = set()
    while queue:
        s = queue.popleft()
        if s in done:
            continue
        done.add(s)
        if s in goal:
            return _backtrack(aut, parent, s)
        for letter, dsts in enumerate(aut.successors[s]):
            cost = best[s] + (0 if letter == ltl.VOID else 1)
            for d in dsts:
                if cost < best.get(d, 1 << 30):
                    best[d] = cost
                    parent[d] = (s, letter)
                    if letter == ltl.VOID:
                        queue.appendleft(d)
                    else:
                        queue.append(d)
    return None


def resting_states(aut: ltl.Automaton) -> frozenset[int]:
    """States from which the void letter alone leads round an accepting cycle forever."""
    void = [aut.successors[s][ltl.VOID] for s in range(aut.num_states)]

    def reach(s: int) -> set[int]:
        seen: set[int] = set()
        todo = list(void[s])
        while todo:
            t = todo.pop()
            if t not in seen:
                seen.add(t)
                todo.extend(void[t])
        return seen

    reachable = [reach(s) for s in range(aut.num_states)]
    looping = {t for t in aut.accepting if t in reachable[t]}
    return frozenset(s for s in range(aut.num_states) if s in looping or reachable[s] & looping)


def _backtrack(aut: ltl.Automaton, parent: dict[int, tuple[int, int]], s: int) -> list[str]:
    visits: list[str] = []
    while s in parent:
        s, letter = parent[s]
        prop = aut.proposition_of(letter)
        if prop is not None:
            visits.append(prop)
    visits.reverse()
    return visits
