"""The Inference Module (section III-B, Alg. 2): generation → verification → regeneration.

``Inference(world).infer(state, region)`` describes the issue at ``region``, asks a
backend for a robot LTL formula (prompt P1), verifies it formally (``mrta.core.verify``)
and, with ``model_review=True``, by the model itself (prompt P2 and its adversarial
rule); a failure is fed back with every failed formula and its reason as negative
examples (prompt P3), at most ``max_regenerations`` times. Then it gives up with a
``FailSafe``: the fleet returns to the site's standby region and a person is asked to
step in, with the whole history attached.

A verified formula is stored in a task library keyed by the issue's abstract signature
(section III-D); the next issue of the same kind re-verifies the cached formula (cheap,
formal only) and costs no model call.

Allocation infeasibility found later by the Robot Module comes back through
``infer(..., feedback=[why], rejected=[formula])``: those formulas are negative examples
from the start and are never returned again.

Backends and prompt sets are plugins (``register_backends``, ``register_prompt_sets``);
this module only defines the protocols they implement.
"""

from __future__ import annotations

import re
import time
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Literal, Protocol, runtime_checkable

import msgspec
import spot

from mrta.core import logistics, ltl, registry
from mrta.core.errors import InferenceError, InputError, LTLError
from mrta.core.issue import Issue, State, describe
from mrta.core.verify import alphabet, infeasibility, verify
from mrta.core.world import World

PromptKind = Literal["generation", "review", "regeneration"]
# The prompt set chosen by the backend: ``few-shot`` for a model without a chat template
# (its ``chat`` attribute is False), else ``default``.
AUTO = "auto"
# Where an attempt came from: the first model call, a later one, the task library, or
# the Robot Module's feedback on an earlier formula.
Phase = Literal["generation", "regeneration", "library", "feedback"]


class Attempt(msgspec.Struct, frozen=True, kw_only=True):
    """One candidate formula and what became of it (empty ``reasons``: accepted)."""

    formula: str | None
    raw: str
    reasons: tuple[str, ...] = ()
    counterexample: tuple[str, ...] = ()
    phase: Phase = "generation"
    # The model's own review (prompt P2), when ``model_review`` is on.
    review: str = ""

    @property
    def ok(self) -> bool:
        return self.formula is not None and not self.reasons


class FailSafe(msgspec.Struct, frozen=True, kw_only=True):
    """Inference gave up: send the fleet to ``standby`` and ask a person, with the history."""

    standby: str | None
    message: str
    history: tuple[Attempt, ...] = ()


class InferenceResult(msgspec.Struct, frozen=True, kw_only=True):
    issue: Issue
    ok: bool
    formula: str | None
    attempts: tuple[Attempt, ...]
    fail_safe: FailSafe | None
    from_library: bool
    regenerations: int
    # Seconds per phase: generation (GT), verification (VT, formal + review),
    # regeneration (RGT), review (the model's part of VT), library, total.
    timings: dict[str, float]
    # Capability -> amount the allocated robots must cover (equation (7), Issue.required).
    required: dict[str, float]

    def table_row(self) -> dict[str, float | int]:
        """The columns of the paper's Table I: GT, VT, RGT (seconds) and NR."""
        return {
            "GT": self.timings.get("generation", 0.0),
            "VT": self.timings.get("verification", 0.0),
            "RGT": self.timings.get("regeneration", 0.0),
            "NR": self.regenerations,
        }


@dataclass(frozen=True)
class GenerationRequest:
    """Everything a backend may use: the rendered prompt and, for non-LLM backends, the facts."""

    world: World
    state: State
    issue: Issue
    prompt: str
    attempts: tuple[Attempt, ...] = ()
    kind: PromptKind = "generation"
    # The candidate under review (``kind == "review"``).
    formula: str | None = None
    # When the region's inference must be over (``time.monotonic()``): no call may outlast it.
    deadline: float | None = None
    # Where the prompt's answer ends (a completion prompt: its line); a backend may add its own.
    stop: tuple[str, ...] = ()


@runtime_checkable
class Backend(Protocol):
    """Generates robot LTL; may also implement ``review(request) -> str`` (prompt P2)."""

    def generate(self, request: GenerationRequest) -> str: ...


class Progress(Protocol):
    """Hears the loop's model calls: ``("asking", n, None)`` before call n, ``("done", n, attempt)`` after."""

    def __call__(self, event: str, number: int, attempt: Attempt | None) -> None: ...


class PromptSet(Protocol):
    """Renders the prompts P1 (generation), P2 (review) and P3 (regeneration)."""

    def render(
        self,
        kind: PromptKind,
        world: World,
        state: State,
        issue: Issue,
        attempts: Sequence[Attempt],
        formula: str | None = None,
    ) -> str: ...


class TaskLibrary(Protocol):
    """Verified formulas by (site, issue signature, source): the paper's task set T^A (section III-D).

    ``source`` names who wrote the formula — backend, model, prompt set
    (``openai:gpt-4o:default``) — so a library never answers for another backend or model.
    """

    def lookup(self, site: str, signature: str, source: str = "") -> str | None: ...

    def store(self, site: str, signature: str, formula: str, source: str = "") -> None: ...


class MemoryTaskLibrary:
    """A task library that lives as long as the process (``runtime.task_library`` persists one)."""

    def __init__(self) -> None:
        self._tasks: dict[tuple[str, str, str], str] = {}

    def lookup(self, site: str, signature: str, source: str = "") -> str | None:
        return self._tasks.get((site, signature, source))

    def store(self, site: str, signature: str, formula: str, source: str = "") -> None:
        self._tasks[(site, signature, source)] = formula

    def __len__(self) -> int:
        return len(self._tasks)


def backend_identity(backend: object) -> str:
    """What makes a backend's answers its own: the model (or model directory, recording), if any."""
    for attribute in ("identity", "model", "path"):
        value = getattr(backend, attribute, None)
        if isinstance(value, (str, Path)) and str(value):
            return str(value)
    return ""


def check_backend(name: str, config: Mapping[str, Any] | None = None) -> Backend:
    """Create backend ``name`` and run its preflight (``check()``: key, model, server), or raise ``InputError``.

    Run before any process starts, so a misconfiguration is one clear error (exit 2) and
    not a restart loop or a fail-safe per region.
    """
    try:
        backend: Backend = registry.create("backend", name, **dict(config or {}))
    except TypeError as exc:
        raise InputError(f"backend {name!r}: bad backend config ({exc}); check --backend-config keys") from None
    check = getattr(backend, "check", None)
    if check is not None:
        check()
    return backend


# --- reading a model's answer --------------------------------------------------------

_FENCE = re.compile(r"```[^\n`]*\n(.*?)```", re.S)
_INLINE = re.compile(r"`([^`\n]+)`")
_LABELLED = re.compile(r"(?:formula|ltl|answer|task|output)\b[^:\n]{0,40}:\s*(.+)", re.I)
_MATH = re.compile(r"\$+([^$\n]+)\$+")
_SYMBOLS = {
    "∧": " & ",
    "∨": " | ",
    "¬": "!",
    "→": " -> ",
    "⇒": " -> ",
    "↔": " <-> ",
    "□": "G ",
    "◇": "F ",
    "◊": "F ",
    "\\wedge": " & ",
    "\\land": " & ",
    "\\vee": " | ",
    "\\lor": " | ",
    "\\neg": "!",
    "\\lnot": "!",
    "\\rightarrow": " -> ",
    "\\Box": "G ",
    "\\Diamond": "F ",
}


def _clean(candidate: str) -> str:
    text = candidate.strip().strip("`").strip()
    for symbol, ascii_op in _SYMBOLS.items():
        text = text.replace(symbol, ascii_op)
    # Drop a leading label the model repeated inside the code ("LTL: F p1") and closing punctuation.
    text = re.sub(r"^(?:ltl|formula|answer)\s*[:=]\s*", "", text, flags=re.I)
    return text.strip().strip("\"'").rstrip(".,;:").strip()


def _candidates(raw: str) -> tuple[list[str], list[str]]:
    """(marked candidates: code, labelled, maths; plain lines), in the order they are trusted."""
    marked: list[str] = []
    for body in _FENCE.findall(raw):
        lines = [ln for ln in body.splitlines() if ln.strip()]
        marked.extend(lines)
        marked.append(" ".join(lines))
    marked += _LABELLED.findall(raw)
    marked += _INLINE.findall(raw)
    marked += _MATH.findall(raw)
    lines = [ln for ln in raw.splitlines() if ln.strip()]
    # "Here it is: F(p7 & F p1)." — the formula after a colon, then whole lines.
    plain = [ln.rsplit(":", 1)[1] for ln in lines if ":" in ln] + lines + [raw]
    return [_clean(c) for c in marked], [_clean(c) for c in plain]


def extract_formula(raw: str, known: Sequence[str] | None = None) -> str | None:
    """The LTL formula in a model's answer, tolerant of code fences, prose and LTL2BA syntax.

    "The formula is: `F(p7 & F p1)`." gives ``F(p7 & F p1)``. A candidate that parses and
    names only ``known`` propositions wins; failing that, a marked candidate (code,
    "formula: …") that parses is returned so that the verifier can say what is wrong
    with it. Prose that happens to parse as one proposition ("VALID") is never taken.
    """
    marked, plain = _candidates(raw)
    names = set(known) if known is not None else None
    fallback: str | None = None
    for i, text in enumerate([*marked, *plain]):
        props = _parses(text)
        if not props:
            continue
        if names is None or set(props) <= names:
            return text
        if fallback is None and i < len(marked):
            fallback = text
    return fallback


def _parses(text: str) -> list[str]:
    """The propositions of ``text`` when it is an LTL formula naming at least one, else []."""
    if not text or len(text) > 2000:
        return []
    try:
        return list(ltl.propositions(ltl.parse(text)))
    except LTLError:
        return []


_INVALID = re.compile(r"\b(?:INVALID|not\s+valid|can\s+be\s+bypassed|REJECT(?:ED)?)\b[\s:.-]*(.*)", re.I | re.S)
_VALID = re.compile(r"\b(?:VALID|ACCEPT(?:ED)?)\b", re.I)


def review_verdict(raw: str) -> tuple[bool, str]:
    """Read a P2 answer: (accepted, reason). An answer without a verdict does not reject.

    The formal check has already passed when the model reviews; a reviewer that does not
    follow the output rules should not veto a proven formula, only one that says why not.
    """
    found = _INVALID.search(raw)
    if found:
        reason = " ".join(found.group(1).split())[:400]
        return False, reason or "the model judged the formula invalid without saying why"
    return True, "" if _VALID.search(raw) else "the review gave no verdict"


def normalise(formula: str) -> str:
    """One spelling per formula (Spot's), so LTL2BA and Spot syntax compare equal."""
    try:
        return str(spot.formula(formula))
    except SyntaxError:
        return " ".join(formula.split())


# --- the loop -------------------------------------------------------------------------


class Inference:
    """Alg. 2 with a formal verifier, a task library and a fail-safe.

    ``backend`` and ``prompt_set`` are plugin names (or objects implementing ``Backend``
    and ``PromptSet``); ``backend_config`` goes to the backend's factory.
    """

    def __init__(
        self,
        world: World,
        backend: str | Backend = "symbolic",
        prompt_set: str | PromptSet = AUTO,
        max_regenerations: int = 3,
        library: TaskLibrary | None = None,
        model_review: bool = False,
        backend_config: Mapping[str, Any] | None = None,
        backend_name: str | None = None,
    ) -> None:
        if max_regenerations < 0:
            raise InputError(f"max_regenerations must be 0 or more, not {max_regenerations}")
        self.world = world
        self.max_regenerations = max_regenerations
        self.library = library
        self.model_review = model_review
        if isinstance(backend, str):
            self.backend_name = backend
            try:
                self.backend: Backend = registry.create("backend", backend, **dict(backend_config or {}))
            except TypeError as exc:
                raise InputError(
                    f"backend {backend!r}: bad backend config ({exc}); check --backend-config keys"
                ) from None
        else:
            if backend_config:
                raise InputError("backend_config applies only to a backend given by name")
            self.backend_name = backend_name or type(backend).__name__
            self.backend = backend
        if prompt_set == AUTO:
            # A model without a chat template (a base model) continues text: it gets worked
            # examples to continue, not instructions it was never tuned to follow.
            prompt_set = "few-shot" if getattr(self.backend, "chat", True) is False else "default"
        self.prompts: PromptSet = (
            registry.lookup("prompt_set", prompt_set) if isinstance(prompt_set, str) else prompt_set
        )
        prompts_name = prompt_set if isinstance(prompt_set, str) else type(prompt_set).__name__
        self.prompts_name = prompts_name
        if model_review and getattr(self.prompts, "reviews", True) is False:
            raise InputError(
                f"--model-review needs a chat model: the {prompts_name!r} prompt set has no review prompt (P2)"
            )
        # The task library's key beside the issue: who wrote the formula, with what prompts.
        self.source = f"{self.backend_name}:{backend_identity(self.backend)}:{prompts_name}"
        self.alphabet = alphabet(world)

    # -- public ---------------------------------------------------------------------
    def infer(
        self,
        state: State,
        region: str,
        feedback: Sequence[str] = (),
        rejected: Sequence[str] = (),
        deadline: float | None = None,
        progress: Progress | None = None,
    ) -> InferenceResult:
        """Find a verified robot formula repairing ``region`` under ``state``, or a fail-safe.

        ``deadline`` (``time.monotonic()``) ends the loop: no model call starts past it and
        every call is handed it, so none outlasts it. ``progress(event, attempt_number,
        attempt)`` hears each call start (``"asking"``, no attempt yet) and end (``"done"``).
        """
        started = time.perf_counter()
        issue = self._issue(state, region)
        timings = dict.fromkeys(("generation", "verification", "regeneration", "review", "library"), 0.0)
        history = self._prior(rejected, feedback)
        banned = {normalise(f): a for f, a in zip(rejected, history, strict=False)}

        def finish(
            formula: str | None, from_library: bool = False, fail_safe: FailSafe | None = None
        ) -> InferenceResult:
            calls = sum(1 for a in history if a.phase in ("generation", "regeneration"))
            timings["total"] = time.perf_counter() - started
            # Time spent waiting for the model, whatever the phase (the bus process reports it).
            timings["model"] = timings["generation"] + timings["regeneration"] + timings["review"]
            return InferenceResult(
                issue=issue,
                ok=formula is not None,
                formula=formula,
                attempts=tuple(history),
                fail_safe=fail_safe,
                from_library=from_library,
                regenerations=max(0, calls - 1),
                timings=timings,
                required=issue.required(self.world),
            )

        # No formula can repair what the site cannot supply or absorb: do not spend model calls.
        blockers = infeasibility(self.world, logistics.plan(self.world, state, issue))
        if blockers:
            return finish(None, fail_safe=self._fail_safe(issue, history, blockers))

        cached = self._from_library(state, issue, banned, history, timings)
        if cached is not None:
            return finish(cached, from_library=True)

        for call in range(1 + self.max_regenerations):
            phase: Phase = "generation" if call == 0 else "regeneration"
            if deadline is not None and time.monotonic() >= deadline:
                reason = "the inference deadline passed" + (" before the first model call" if call == 0 else "")
                return finish(None, fail_safe=self._fail_safe(issue, history, [reason]))
            if progress is not None:
                progress("asking", len(history) + 1, None)
            attempt = self._attempt(state, issue, phase, history, banned, timings, deadline)
            history.append(attempt)
            if progress is not None:
                progress("done", len(history), attempt)
            if attempt.ok and attempt.formula is not None:
                if self.library is not None:
                    self.library.store(self.world.site.name, issue.signature(), attempt.formula, self.source)
                return finish(attempt.formula)
        return finish(None, fail_safe=self._fail_safe(issue, history, list(history[-1].reasons) if history else []))

    # -- steps ----------------------------------------------------------------------
    def _issue(self, state: State, region: str) -> Issue:
        if region not in self.world.region_by_id:
            known = ", ".join(self.alphabet)
            raise InputError(f"region {region!r} is not a region of site {self.world.site.name!r}; known: {known}")
        issue = describe(self.world, state, region)
        if issue is None:
            label = self.world.region(region).label
            raise InputError(f"{label} meets all its thresholds: nothing to repair")
        return issue

    def _prior(self, rejected: Sequence[str], feedback: Sequence[str]) -> list[Attempt]:
        """The Robot Module's rejections as failed attempts: feedback[i] is why rejected[i] failed."""
        prior = []
        for i, formula in enumerate(rejected):
            why = feedback[i] if i < len(feedback) else "rejected downstream (allocation infeasible)"
            prior.append(Attempt(formula=formula, raw="", reasons=(why,), phase="feedback"))
        for why in feedback[len(rejected) :]:
            prior.append(Attempt(formula=None, raw="", reasons=(why,), phase="feedback"))
        return prior

    def _from_library(
        self,
        state: State,
        issue: Issue,
        banned: Mapping[str, Attempt],
        history: list[Attempt],
        timings: dict[str, float],
    ) -> str | None:
        if self.library is None:
            return None
        t = time.perf_counter()
        formula = self.library.lookup(self.world.site.name, issue.signature(), self.source)
        timings["library"] += time.perf_counter() - t
        if formula is None or normalise(formula) in banned:
            return None
        t = time.perf_counter()
        verdict = verify(self.world, state, issue, formula)
        timings["verification"] += time.perf_counter() - t
        # The signature ignores amounts; a cached task can stop fitting (a converter is now
        # needed), and then it is one more negative example for the model.
        history.append(
            Attempt(
                formula=formula,
                raw="",
                reasons=tuple(verdict.reasons),
                counterexample=tuple(verdict.counterexample),
                phase="library",
            )
        )
        return formula if verdict.ok else None

    def _attempt(
        self,
        state: State,
        issue: Issue,
        phase: Phase,
        history: Sequence[Attempt],
        banned: Mapping[str, Attempt],
        timings: dict[str, float],
        deadline: float | None = None,
    ) -> Attempt:
        negatives = tuple(a for a in history if not a.ok)
        kind: PromptKind = "regeneration" if negatives else "generation"
        prompt = self.prompts.render(kind, self.world, state, issue, tuple(history))
        stop = tuple(getattr(self.prompts, "stop", ()) or ())
        request = GenerationRequest(
            self.world, state, issue, prompt, tuple(history), kind, deadline=deadline, stop=stop
        )
        t = time.perf_counter()
        try:
            raw = self.backend.generate(request)
        except (InputError, InferenceError):
            raise
        except Exception as exc:  # a model that times out or answers garbage is a failed attempt, not a crash
            timings[phase] += time.perf_counter() - t
            reason = f"the {self.backend_name} backend failed: {type(exc).__name__}: {exc}"
            return Attempt(formula=None, raw="", reasons=(reason,), phase=phase)
        timings[phase] += time.perf_counter() - t
        raw = raw if isinstance(raw, str) else str(raw)

        t = time.perf_counter()
        formula = extract_formula(raw, self.alphabet)
        if formula is None:
            timings["verification"] += time.perf_counter() - t
            # The reason goes into the next prompt: say what was wrong, never repeat the
            # model's own text (a small model only copies it again); ``raw`` keeps it for the report.
            what = "an empty answer" if not raw.strip() else f"an answer of {len(raw)} characters"
            reason = (
                f"no LTL formula found in {what}; answer with one formula over "
                f"{', '.join(self.alphabet)} only, e.g. F(source & F region)"
            )
            return Attempt(formula=None, raw=raw, reasons=(reason,), phase=phase)
        key = normalise(formula)
        if key in banned:
            timings["verification"] += time.perf_counter() - t
            why = "; ".join(banned[key].reasons)
            return Attempt(formula=formula, raw=raw, reasons=(f"already rejected: {why}",), phase=phase)
        verdict = verify(self.world, state, issue, formula)
        timings["verification"] += time.perf_counter() - t
        if not verdict.ok:
            return Attempt(
                formula=formula,
                raw=raw,
                reasons=tuple(verdict.reasons),
                counterexample=tuple(verdict.counterexample),
                phase=phase,
            )
        if self.model_review:
            return self._review(state, issue, formula, raw, phase, history, timings)
        return Attempt(formula=formula, raw=raw, phase=phase)

    def _review(
        self,
        state: State,
        issue: Issue,
        formula: str,
        raw: str,
        phase: Phase,
        history: Sequence[Attempt],
        timings: dict[str, float],
    ) -> Attempt:
        """The model's own check (P2, with its adversarial "can it be bypassed?" rule)."""
        review = getattr(self.backend, "review", None)
        if review is None:
            return Attempt(formula=formula, raw=raw, phase=phase)
        prompt = self.prompts.render("review", self.world, state, issue, tuple(history), formula)
        request = GenerationRequest(self.world, state, issue, prompt, tuple(history), "review", formula)
        t = time.perf_counter()
        try:
            answer = str(review(request))
        except (InputError, InferenceError):
            raise
        except Exception as exc:  # the formal proof stands; a broken reviewer is noted, not trusted
            answer = f"(review failed: {type(exc).__name__}: {exc})"
        spent = time.perf_counter() - t
        timings["review"] += spent
        timings["verification"] += spent
        accepted, reason = review_verdict(answer)
        if accepted:
            return Attempt(formula=formula, raw=raw, phase=phase, review=answer)
        return Attempt(formula=formula, raw=raw, reasons=(f"the model's review: {reason}",), phase=phase, review=answer)

    def _fail_safe(self, issue: Issue, history: Sequence[Attempt], reasons: Sequence[str]) -> FailSafe:
        standby = self.world.site.standby
        where = self.world.region(standby).label if standby in self.world.region_by_id else "their current positions"
        tried = f"after {len(history)} attempt{'s' if len(history) != 1 else ''}" if history else "before generating"
        last = "; ".join(reasons) if reasons else "no formula passed verification"
        message = (
            f"Inference gave up on {self.world.region(issue.region).label} {tried}: {last}. "
            f"Return the fleet to {where} and request human intervention: {issue.text(self.world)}"
        )
        return FailSafe(standby=standby, message=message, history=tuple(history))
