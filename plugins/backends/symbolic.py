"""The ``symbolic`` backend: no model, no network — the formula follows from the site's facts.

``logistics.plan`` says which rule regions, converters, suppliers and acceptors a
repair needs; the formula visits them in that order, nested eventually:
``F(p6 & F(p7 & F p1))``, the regions the site's ordering rules ask for first
(``F(p6 & F(p5 & F p2))``: the key cabinet, then the storeroom). It states no ``W``
guards: the robotic planning tree enforces the site rules on every plan, so
"eventually" leaving room for the storeroom before the key is not a flaw of the formula.
On regeneration (say the Robot Module could not allocate the first one) it offers the
next ordering of the same visits that has not been tried yet.
"""

from __future__ import annotations

import itertools
from collections.abc import Callable, Iterator, Sequence

from mrta.core import logistics
from mrta.core.hookspecs import hookimpl
from mrta.core.inference import GenerationRequest, normalise

# Orderings offered on regeneration; beyond this the loop has long hit its fail-safe.
MAX_CANDIDATES = 48


def nested_eventually(visits: Sequence[str]) -> str:
    """``F(a & F(b & F c))`` for visits a, b, c in that order."""
    if not visits:
        raise ValueError("a formula needs at least one visit")
    formula = f"F {visits[-1]}"
    for region in reversed(visits[:-1]):
        formula = f"F({region} & {formula})"
    return formula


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


class SymbolicBackend:
    """Derives the shortest valid formula from ``logistics.plan``; solves Table III first time."""

    def __init__(self) -> None:
        pass

    def generate(self, request: GenerationRequest) -> str:
        plan = logistics.plan(request.world, request.state, request.issue)
        tried = {normalise(a.formula) for a in request.attempts if a.formula}
        first = None
        for order in itertools.islice(visit_orders(plan), MAX_CANDIDATES):
            formula = nested_eventually(order)
            first = first or formula
            if normalise(formula) not in tried:
                return formula
        # Every ordering was tried: say so with the natural one; the loop will end in the fail-safe.
        return first or nested_eventually([request.issue.region])


@hookimpl
def register_backends(register: Callable[..., None]) -> None:
    register("symbolic", SymbolicBackend)
