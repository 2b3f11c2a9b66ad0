"""The ``mimic`` backend: a seeded generator that writes robot formulas the way language models do.

No model and no network: it reads the site's facts (``logistics.plan``) like the symbolic
planner, then answers in one of the styles models actually produce, right or wrong —
nested ``F`` without guards, disjunctions of orders, conjunctions, LTL2BA spelling,
forgotten rule regions (the key, the pump: fine, the planner adds them), ``X`` shortcuts;
and the flaws: a forgotten source or acceptor, the region before its source, visits at
the same time, misused ``G``. On regeneration it reads the failure like a model would:
with probability ``learn`` the next answer is a right one. ``mrta bench inference``
measures the loop with it (``mrta.runtime.bench.inference.model_like``).

Config (``--backend-config``): ``seed`` (default 0), ``wrong`` — the probability that a
first answer is flawed (default 0.4) — and ``learn`` (default 0.6). The answer for an
issue depends only on the seed, the issue's signature and the attempt number, so every
run and every process gives the same session.
"""

from __future__ import annotations

import itertools
import random
from collections.abc import Callable, Sequence

from mrta.core import logistics
from mrta.core.hookspecs import hookimpl
from mrta.core.inference import GenerationRequest, normalise
from mrta.plugins.backends._chat import number

RIGHT = ("nested", "ltl2ba", "disjunction", "conjunction", "no_rule_regions", "x_shortcut")
WRONG = ("forgot_source", "forgot_acceptor", "reversed", "simultaneous", "misused_g", "only_region")


def chain(visits: Sequence[str], op: str = "F") -> str:
    """``F(a & F(b & F c))``; with ``op = "X"`` the model's shortcut ``F(a & X(b & X c))``."""
    if len(visits) == 1:
        return f"F {visits[0]}"
    formula = f"{op} {visits[-1]}"
    for region in reversed(visits[1:-1]):
        formula = f"{op}({region} & {formula})"
    return f"F({visits[0]} & {formula})"


def ltl2ba(formula: str) -> str:
    return formula.replace("&", "&&").replace("|", "||").replace("F", "<>").replace("G", "[]")


class MimicBackend:
    """Model-like answers, seeded; ``last_style`` says which style the last answer took."""

    def __init__(self, seed: int | str = 0, wrong: float | str = 0.4, learn: float | str = 0.6) -> None:
        self.seed = int(number("mimic", "seed", seed, int))
        self.wrong = number("mimic", "wrong", wrong)
        self.learn = number("mimic", "learn", learn)
        self.identity = f"seed={self.seed},wrong={self.wrong:g},learn={self.learn:g}"
        self.last_style = ""

    def generate(self, request: GenerationRequest) -> str:
        issue = request.issue
        rng = random.Random(f"{self.seed}:{issue.signature()}:{len(request.attempts)}")
        failed = any(a.reasons for a in request.attempts)
        flawed = rng.random() < (1.0 - self.learn if failed else self.wrong)
        tried = {normalise(a.formula) for a in request.attempts if a.formula}
        plan = logistics.plan(request.world, request.state, issue)
        styles = list(WRONG if flawed else RIGHT)
        rng.shuffle(styles)
        fallback = ""
        for style in [*styles, *(RIGHT if flawed else WRONG)]:
            formula = self._write(style, plan, rng)
            if formula and normalise(formula) not in tried:
                self.last_style = style
                return f"```ltl\n{formula}\n```"
            fallback = fallback or formula or ""
        self.last_style = "repeat"
        return f"```ltl\n{fallback or chain([issue.region])}\n```"

    def _write(self, style: str, plan: logistics.Plan, rng: random.Random) -> str | None:
        dest = plan.issue.region
        keys = list(dict.fromkeys(first for first, _ in plan.prerequisites))
        sources = list(dict.fromkeys(s.region for s in plan.sources))
        sinks = list(dict.fromkeys(s.region for s in plan.sinks))
        rng.shuffle(sources)
        with_keys = [*keys, *sources, dest, *sinks]
        without = [*sources, dest, *sinks]
        if style == "nested":
            return chain(with_keys if rng.random() < 0.5 else without)
        if style == "ltl2ba":
            return ltl2ba(chain(with_keys if rng.random() < 0.5 else without))
        if style == "no_rule_regions":
            return chain(without) if keys else None
        if style == "x_shortcut":
            return chain(without, "X")
        if style == "conjunction":
            parts = [f"F({s} & F {dest})" for s in sources] + [f"F({dest} & F {a})" for a in sinks]
            return " & ".join(parts) if len(parts) > 1 else None
        if style == "disjunction":
            orders = [[*p, dest, *sinks] for p in itertools.permutations(sources)]
            orders += [[*keys, *o] for o in orders] if keys else []
            unique = list(dict.fromkeys(chain(o) for o in orders))
            return " | ".join(f"({f})" for f in rng.sample(unique, 2)) if len(unique) > 1 else None
        if style == "forgot_source":
            return chain([*keys, *sources[1:], dest, *sinks]) if sources else None
        if style == "forgot_acceptor":
            return chain([*keys, *sources, dest, *sinks[1:]]) if sinks else None
        if style == "reversed":
            return chain([dest, *sources, *sinks]) if sources else chain([*sinks, dest]) if sinks else None
        if style == "simultaneous":
            others = [*sources, *sinks]
            return f"F({others[0]} & {dest})" if others else None
        if style == "misused_g":
            return f"G {chain(without)}" if rng.random() < 0.5 else f"G({without[0]} -> F {dest})"
        if style == "only_region":
            return f"F {dest}" if sources or sinks else None
        return None


@hookimpl
def register_backends(register: Callable[..., None]) -> None:
    register("mimic", MimicBackend)
