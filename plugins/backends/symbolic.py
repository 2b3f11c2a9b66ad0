"""The ``symbolic`` backend: no model, no network — the formula follows from the site's facts.

The task leaves every choice to the robotic planning tree, which knows where the robots
stand and the site's ordering rules: one ``F(source & F region)`` conjunct per needed
source, in no order, and where several regions can each meet a need, their disjunction
(``F((tanker | well) & F camp)``); surpluses alike (``F(region & F acceptor)``). These
are exactly the verifier's obligations (``logistics.needs``), so the task is the weakest
formula the verifier accepts: every plan of any accepted formula is a plan of it too, and
the planner, searching all of them, finds one at least as short. It states no ``W``
guards and no rule regions: the robotic planning tree enforces the site rules on every
plan (the pump before the tank).

Where enumerating the covering sets would blow up (many candidates, or more than
``MAX_CHOICES`` sets for one need) the need names the plan's cover instead: the nearest
suppliers, then converters (``logistics.plan``); a task of more than ``MAX_CONJUNCTS``
``F(…)`` terms is the plan's strict chain (the automaton of a conjunction doubles with each).

On regeneration (say the Robot Module could not allocate the first one) it offers the
strict nested chains of the plan's visits, ``F(p6 & F(p7 & F p1))``, one ordering after
the other, that have not been tried yet.
"""

from __future__ import annotations

import itertools
from collections.abc import Callable, Iterator, Sequence

from mrta.core import logistics
from mrta.core.hookspecs import hookimpl
from mrta.core.inference import GenerationRequest, normalise
from mrta.core.issue import Issue, State
from mrta.core.verify import cover_formula
from mrta.core.world import World

# Orderings offered on regeneration; beyond this the loop has long hit its fail-safe.
MAX_CANDIDATES = 48
# Conjuncts of the open task: its automaton has 2^K + 1 states (K = 6: 65 states, 0.1 s
# to translate; K = 8: 257, 0.7 s), so beyond this the task is the plan's strict chain.
MAX_CONJUNCTS = 6
# Covering sets offered for one need; beyond this the need names the plan's cover (the
# automaton of a disjunction of conjunctions grows with every set).
MAX_CHOICES = 6


def nested_eventually(visits: Sequence[str]) -> str:
    """``F(a & F(b & F c))`` for visits a, b, c in that order."""
    if not visits:
        raise ValueError("a formula needs at least one visit")
    formula = f"F {visits[-1]}"
    for region in reversed(visits[:-1]):
        formula = f"F({region} & {formula})"
    return formula


def open_formula(world: World, state: State, issue: Issue) -> str:
    """The task that leaves order and supplier to the planner: the conjunction of what every repair must do."""
    dest = issue.region
    plan = logistics.plan(world, state, issue)
    chosen = {(r, True): {s.region for s in plan.sources if s.resource == r} for r in issue.deficits}
    chosen |= {(r, False): {s.region for s in plan.sinks if s.resource == r} for r in issue.surpluses}
    kept: list[tuple[logistics.Need, tuple[tuple[logistics.Candidate, ...], ...]]] = []
    for need in logistics.needs(world, state, issue):
        covers = need.covers
        if not need.exact or len(covers) > MAX_CHOICES:
            mine = chosen.get((need.resource, need.before), set())
            covers = (tuple(c for c in need.candidates if c.region in mine),) if mine else covers[:1]
        kept.append((need, covers))
    # A need whose cover the single-choice needs already visit on the same side adds nothing.
    required = {(c.region, need.before) for need, covers in kept if len(covers) == 1 for c in covers[0]}
    terms: list[str] = []
    for need, covers in kept:
        implied = len(covers) > 1 and any(all((c.region, need.before) in required for c in cv) for cv in covers)
        term = cover_formula(covers, dest, need.before)
        if not implied and term not in terms:
            terms.append(term)
    if not terms:
        return f"F {dest}"
    if sum(t.count("F(") for t in terms) > MAX_CONJUNCTS:
        return nested_eventually(next(visit_orders(plan)))
    # A term of several covering sets is a disjunction "(…) | (…)": parenthesised in the conjunction.
    return " & ".join(f"({t})" if t.startswith("(") and len(terms) > 1 else t for t in terms)


def visit_orders(plan: logistics.Plan) -> Iterator[list[str]]:
    """The plan's visit order first, then other orders that keep sources before the region.

    Rule regions stay first (in the site's rule order, so the result does not depend on
    set iteration), sources stay before the destination and acceptors after it.
    """
    dest = plan.issue.region
    firsts = list(dict.fromkeys(first for first, _ in plan.prerequisites))
    natural = [v for v in plan.visits() if v not in firsts]
    cut = natural.index(dest)
    before, after = natural[:cut], natural[cut + 1 :]
    for pre in itertools.permutations(before):
        for post in itertools.permutations(after):
            yield [*firsts, *pre, dest, *post]


def candidates(world: World, state: State, issue: Issue) -> Iterator[str]:
    """What the backend offers, in order: the open task, then the plan's strict chains."""
    yield open_formula(world, state, issue)
    plan = logistics.plan(world, state, issue)
    for order in itertools.islice(visit_orders(plan), MAX_CANDIDATES):
        yield nested_eventually(order)


class SymbolicBackend:
    """Derives the weakest accepted formula from the site's facts; solves Table III first time."""

    def __init__(self) -> None:
        pass

    def generate(self, request: GenerationRequest) -> str:
        tried = {normalise(a.formula) for a in request.attempts if a.formula}
        first = None
        for formula in candidates(request.world, request.state, request.issue):
            first = first or formula
            if normalise(formula) not in tried:
                return formula
        # Every candidate was tried: say so with the first; the loop will end in the fail-safe.
        return first or nested_eventually([request.issue.region])


@hookimpl
def register_backends(register: Callable[..., None]) -> None:
    register("symbolic", SymbolicBackend)
