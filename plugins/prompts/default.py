"""The ``default`` prompt set: P1/P2/P3 as packaged text templates.

Each template (``generation.txt``, ``review.txt``, ``regeneration.txt``) has the paper's
parts: task background (regions, resources, what the site can do with them), the LTL
syntax with an example (``ltl_syntax.txt``), the current issue (``Issue.text``), output
rules and the failed attempts so far. ``$name`` fields are filled here; a third-party
prompt set can reuse ``TemplatePromptSet`` with its own folder of templates.
"""

from __future__ import annotations

import string
from collections.abc import Callable, Sequence
from importlib import resources
from pathlib import Path

from mrta.core.errors import InferenceError
from mrta.core.hookspecs import hookimpl
from mrta.core.inference import Attempt, PromptKind
from mrta.core.issue import Issue, State
from mrta.core.world import World

TEMPLATES = ("generation", "review", "regeneration")


class TemplatePromptSet:
    """Renders prompts from ``<kind>.txt`` templates in ``folder`` (default: this package)."""

    def __init__(self, folder: str | Path | None = None) -> None:
        self.folder = folder
        self._cache: dict[str, string.Template] = {}

    def _template(self, name: str) -> string.Template:
        if name not in self._cache:
            try:
                if self.folder is None:
                    text = (
                        resources.files(__package__ or "mrta.plugins.prompts")
                        .joinpath(f"{name}.txt")
                        .read_text("utf-8")
                    )
                else:
                    text = (Path(self.folder) / f"{name}.txt").read_text("utf-8")
            except OSError as exc:
                raise InferenceError(f"prompt template {name}.txt cannot be read: {exc}") from None
            self._cache[name] = string.Template(text)
        return self._cache[name]

    def render(
        self,
        kind: PromptKind,
        world: World,
        state: State,
        issue: Issue,
        attempts: Sequence[Attempt],
        formula: str | None = None,
    ) -> str:
        if kind not in TEMPLATES:
            raise InferenceError(f"unknown prompt kind {kind!r}; expected one of {', '.join(TEMPLATES)}")
        fields = {
            "background": background(world, state),
            "syntax": self._template("ltl_syntax").safe_substitute().strip(),
            "issue": issue.text(world),
            "failed": failed_attempts(attempts, heading=kind != "regeneration"),
            "formula": formula or "",
            "site": world.site.title or world.site.name,
        }
        return self._template(kind).safe_substitute(fields).strip() + "\n"


def _amount(value: float, unit: str) -> str:
    return f"{value:g} {unit}".strip()


def background(world: World, state: State) -> str:
    """The site as the model needs it: regions with readings and requirements, and the site's facts."""
    unit = {r.name: r.unit for r in world.resources}
    lines = [f"Site: {world.site.title or world.site.name}.", "Regions (the robot propositions):"]
    for region in world.regions:
        held = state.get(region.id, region.resources)
        parts = []
        for res in sorted(set(held) | set(region.thresholds)):
            text = f"{res} {_amount(held.get(res, 0.0), unit.get(res, ''))}"
            threshold = region.thresholds.get(res, 0.0)
            if threshold > 0:
                text += f" (needs at least {_amount(threshold, unit.get(res, ''))})"
            elif threshold < 0:
                text += f" (allows at most {_amount(-threshold, unit.get(res, ''))})"
            parts.append(text)
        lines.append(f"- {region.id} {region.name}: {', '.join(parts) if parts else 'no resources'}")
    lines.append("Resources: " + ", ".join(f"{r.name} ({r.unit or 'units'})" for r in world.resources) + ".")
    facts = []
    for s in world.suppliers:
        spare = world.spare(s, state)
        facts.append(f"- {s.region} supplies {s.resource} (can spare {_amount(spare, unit.get(s.resource, ''))} now)")
    for c in world.converters:
        facts.append(f"- {c.region} converts {c.input} into {c.output}")
    for a in world.acceptors:
        facts.append(f"- {a.region} accepts excess {a.resource}")
    for rule in world.rules:
        what = f"fetching {rule.before_fetching}" if rule.before_fetching else f"visiting {rule.before_visiting}"
        why = f" ({rule.reason})" if rule.reason else ""
        facts.append(f"- {rule.visit} must be visited before {what}{why}; the planner adds this visit itself")
    if facts:
        lines.append("What the site can do:")
        lines.extend(facts)
    if world.site.standby:
        lines.append(f"The robots wait at {world.site.standby} when idle.")
    return "\n".join(lines)


def failed_attempts(attempts: Sequence[Attempt], heading: bool) -> str:
    """Every failed formula with its reasons and bypassing run: the negative examples."""
    failed = [a for a in attempts if a.reasons]
    if not failed:
        return "" if heading else "(none)"
    lines = ["", "## Failed attempts (do not repeat them)"] if heading else []
    for a in failed:
        # The verifier's reasons only: the model's own text (garbage, an echo of the prompt) is
        # never fed back, or a small model copies it into every later answer.
        shown = f"`{a.formula}`" if a.formula else "an answer without a formula"
        lines.append(f"- {shown} failed: {'; '.join(a.reasons)}")
        if a.counterexample:
            lines.append(f"  bypassing run: {' → '.join(a.counterexample)}")
    return "\n".join(lines)


@hookimpl
def register_prompt_sets(register: Callable[..., None]) -> None:
    register("default", TemplatePromptSet())
