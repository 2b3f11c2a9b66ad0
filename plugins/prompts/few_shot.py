"""The ``few-shot`` prompt set: completion prompts for base (not instruction-tuned) models.

A base model continues text; it does not follow "answer with the formula only". This
set writes worked examples in one fixed form — the issue in a line, what the site can
spare, then ``Task: <formula>`` — and ends with the current issue and ``Task:``, so the
most likely continuation is one formula on one line (``stop`` ends the answer there).
The examples use made-up regions (``q1`` …) so that a model copying one names no real
region; the current issue uses the site's. A regeneration lists the failed formulas
with the verifier's reasons, never the model's own text. ``Inference`` picks this set
by itself for a backend whose model has no chat template (``prompt_set="auto"``).
"""

from __future__ import annotations

from collections.abc import Callable, Sequence

from mrta.core.errors import InferenceError
from mrta.core.hookspecs import hookimpl
from mrta.core.inference import Attempt, PromptKind
from mrta.core.issue import Issue, State
from mrta.core.world import World

HEADER = (
    "Robot tasks written in linear temporal logic. F x: the robots eventually visit x. "
    "F(a & F b): they visit a, and later b. The robots first visit every source, then the "
    "region, then every sink.\n"
)

# (the issue's line, the task): the sources, the region, then the sinks — in the order of the line.
EXAMPLES = (
    ("q3 needs water. Sources: q5. Sinks: none. Region: q3.", "F(q5 & F q3)"),
    ("q1 needs water. Sources: q6, q7. Sinks: none. Region: q1.", "F(q6 & F(q7 & F q1))"),
    ("q4 has too much water. Sources: none. Sinks: q8. Region: q4.", "F(q4 & F q8)"),
    ("q9 needs tools and reagent. Sources: q2, q6, q5. Sinks: none. Region: q9.", "F(q2 & F(q6 & F(q5 & F q9)))"),
    ("q2 needs reagent and has too much water. Sources: q5. Sinks: q8. Region: q2.", "F(q5 & F(q2 & F q8))"),
    ("q7 has too much water. Sources: none. Sinks: q6. Region: q7.", "F(q7 & F q6)"),
    ("q5 needs tools and has too much water. Sources: q1, q3. Sinks: q6. Region: q5.", "F(q1 & F(q3 & F(q5 & F q6)))"),
)


def sources(world: World, state: State, issue: Issue) -> list[str]:
    """Every other region that can supply (with something to spare) or make a missing resource."""
    out: list[str] = []
    for resource in sorted(issue.deficits):
        out += [s.region for s in world.suppliers_of(resource) if world.spare(s, state) > 0]
        out += [c.region for c in world.converters_to(resource)]
    return [r for r in dict.fromkeys(out) if r != issue.region]


def sinks(world: World, issue: Issue) -> list[str]:
    """Every other region that accepts an excess resource."""
    out = [a.region for resource in sorted(issue.surpluses) for a in world.acceptors_of(resource)]
    return [r for r in dict.fromkeys(out) if r != issue.region]


def issue_line(world: World, state: State, issue: Issue) -> str:
    """The issue in the examples' form: what it needs or has too much of, its sources and sinks."""
    wants = []
    if issue.deficits:
        wants.append("needs " + " and ".join(sorted(issue.deficits)))
    if issue.surpluses:
        wants.append("has too much " + " and ".join(sorted(issue.surpluses)))
    found, dropped = sources(world, state, issue), sinks(world, issue)
    return (
        f"{issue.region} {' and '.join(wants)}. Sources: {', '.join(found) or 'none'}. "
        f"Sinks: {', '.join(dropped) or 'none'}. Region: {issue.region}."
    )


class FewShotPromptSet:
    """Completion prompts: worked examples, then the current issue and ``Task:``."""

    # The answer is the rest of the line.
    stop = ("\n",)
    # A base model cannot judge a formula: no P2 (``Inference`` refuses --model-review with this set).
    reviews = False

    def render(
        self,
        kind: PromptKind,
        world: World,
        state: State,
        issue: Issue,
        attempts: Sequence[Attempt],
        formula: str | None = None,
    ) -> str:
        if kind == "review":
            # A base model cannot judge; the formal verifier already has (--model-review needs a chat model).
            raise InferenceError("the few-shot prompt set has no review prompt: use a chat model for --model-review")
        if kind not in ("generation", "regeneration"):
            raise InferenceError(f"unknown prompt kind {kind!r}; expected generation or regeneration")
        lines = [HEADER]
        for text, task in EXAMPLES:
            lines += [text, f"Task: {task}", ""]
        lines.append(issue_line(world, state, issue))
        failed = [a for a in attempts if a.reasons and a.formula]
        for a in failed:
            lines.append(f"Wrong: {a.formula} ({'; '.join(a.reasons)})")
        lines.append("Task:")
        return "\n".join(lines)


@hookimpl
def register_prompt_sets(register: Callable[..., None]) -> None:
    register("few-shot", FewShotPromptSet())
